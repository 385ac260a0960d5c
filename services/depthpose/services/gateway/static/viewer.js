// The depthpose live viewer: every camera's skeletons in 3D from the gateway's WebSocket,
// its depth image, per-stage timings and service health. Plain JS and a 2D canvas, no library.
//
// Positions are metres in the camera frame (Kinect SDK axes: +X to the camera's left, +Y up,
// +Z forward); the initial view looks from the camera, so the skeletons appear as in the depth
// image. window.depthposeViewer.stats() reports what was drawn (used by the browser test).
//
// Several people: each WebSocket message is one person's pose (`person`: a tracked person's id,
// 0 without one); the poses of a frame share `camera`, `stream` and `seq`, and each carries the
// frame's `people` (everyone in view: tracked, detected or hidden) and `events`. A camera keeps
// the newest pose of each person and draws every tracked person's skeleton in the colour of
// their id; a skeleton is forgotten once the newest frame no longer lists its person as tracked,
// or when its pose is older than STALE_MS. Detected people (seen, not tracked) are dashed boxes
// 1.7 m tall where they stand; hidden ones (not seen in this frame) faint dotted boxes.
"use strict";

(() => {
  // A person's colour by id (ids are not reused: the palette repeats past its end). The body's
  // left side and its centre are drawn in the colour, its right side in a pale tint of it.
  const PALETTE = [[255, 64, 255], [255, 150, 40], [40, 210, 255], [170, 240, 40], [255, 80, 80],
                   [150, 130, 255], [40, 230, 170]];
  const PALE = 0.5;  // the right side: this much of the way from the colour to white
  // How long a person's pose (and a camera's newest frame) is drawn without a newer one (ms).
  const STALE_MS = 500;
  const EVENTS = { shownMs: 6000, max: 6 };
  // The box of a person seen but not tracked: metres (x: across, z: deep), standing on the floor
  // grid when the grid is about where their feet would be, else centred on their position.
  const OUTLINE = { height: 1.7, width: 0.5, depth: 0.3, feetMinM: 0.4, feetMaxM: 1.4 };
  const EVENT_TEXT = { appeared: "appeared", tracked: "is tracked", untracked: "is no longer tracked",
                       lost: "is lost" };
  const VIEW = { distance: 3.0, focal: 1.25, pitch: 0.12, minPitch: -1.4, maxPitch: 1.4,
                 dragRadiansPerPixel: 0.01, pivotSmoothing: 0.2, gridHalfM: 1.5, gridStepM: 0.5 };
  const POLL_MS = { metrics: 1000, health: 1000, cameras: 2000, depth: 250, reconnect: 1000 };
  const FRAME_BUDGET_MS = 1000 / 30;

  const viewer = { skeleton: null, views: new Map(), posesReceived: 0, connected: false };

  // A gateway with a token: open the viewer as /#token=TOKEN; it is kept for the tab's session
  // and sent with every request (the header for fetch; the query for the <img> and the WebSocket).
  const TOKEN = (() => {
    const found = new URLSearchParams(location.hash.slice(1)).get("token");
    if (found) sessionStorage.setItem("depthpose-token", found);
    return found || sessionStorage.getItem("depthpose-token");
  })();

  function withToken(path) {
    return TOKEN ? `${path}${path.includes("?") ? "&" : "?"}token=${encodeURIComponent(TOKEN)}` : path;
  }

  function side(name) {
    return name.endsWith("Left") ? "left" : name.endsWith("Right") ? "right" : "centre";
  }

  function colours(id) {
    const c = PALETTE[(Math.max(1, id) - 1) % PALETTE.length];
    const full = `rgb(${c.join(",")})`;
    const pale = `rgb(${c.map((v) => Math.round(v + PALE * (255 - v))).join(",")})`;
    return { left: full, right: pale, centre: full };
  }

  function mean(points) {
    return [0, 1, 2].map((i) => points.reduce((sum, p) => sum + p[i], 0) / points.length);
  }

  function fmt(value, digits = 1) {
    return value === null || value === undefined ? "–" : Number(value).toFixed(digits);
  }

  async function getJSON(path) {
    const headers = TOKEN ? { Authorization: `Bearer ${TOKEN}` } : {};
    const response = await fetch(path, { cache: "no-store", headers });
    return { status: response.status, body: await response.json() };
  }

  class CameraView {
    constructor(camera) {
      this.camera = camera;
      const node = document.getElementById("camera-template").content.firstElementChild.cloneNode(true);
      node.dataset.camera = camera;
      node.querySelector(".name").textContent = camera;
      this.node = node;
      this.canvas = node.querySelector("canvas.skeleton");
      this.ctx = this.canvas.getContext("2d");
      this.img = node.querySelector("img.depth");
      this.status = node.querySelector(".status");
      this.facts = node.querySelector("dl.facts");
      this.timings = node.querySelector(".timings");
      this.services = node.querySelector("ul.services");
      this.legend = node.querySelector("ul.people");
      this.eventLog = node.querySelector("ol.events");
      this.pose = null;  // the newest pose message, whoever it is of
      this.poseAt = 0;  // when it came (performance.now() ms)
      this.frameKey = null;  // "stream:seq" of the newest frame
      this.people = [];  // the newest frame's people (nearest first)
      this.skeletons = new Map();  // person id -> { pose, at }: the newest pose of each tracked person
      this.events = [];  // { text, at }, the newest first
      this.shownLegend = "";
      this.shownEvents = "";
      this.drawnSkeletons = [];
      this.drawnOutlines = [];
      this.pivot = null;
      this.floorY = null;
      this.dirty = true;
      this.framesDrawn = 0;
      this.drawnSeq = -1;
      this.jointsDrawn = 0;
      this.depthLoads = 0;
      this.depthBusy = false;
      this.hasDepth = false;
      this.resetView();
      this.bindMouse();
      this.img.addEventListener("load", () => { this.depthBusy = false; this.depthLoads += 1; });
      this.img.addEventListener("error", () => { this.depthBusy = false; });
      document.getElementById("empty")?.remove();
      document.getElementById("cameras").appendChild(node);
    }

    resetView() {
      this.yaw = 0;
      this.pitch = VIEW.pitch;
      this.zoom = 1;
      this.dirty = true;
    }

    bindMouse() {
      let last = null;
      this.canvas.addEventListener("pointerdown", (e) => {
        last = [e.clientX, e.clientY];
        this.canvas.setPointerCapture(e.pointerId);
      });
      this.canvas.addEventListener("pointermove", (e) => {
        if (!last) return;
        this.yaw += (e.clientX - last[0]) * VIEW.dragRadiansPerPixel;
        this.pitch = Math.min(VIEW.maxPitch, Math.max(VIEW.minPitch,
          this.pitch + (e.clientY - last[1]) * VIEW.dragRadiansPerPixel));
        last = [e.clientX, e.clientY];
        this.dirty = true;
      });
      const end = () => { last = null; };
      this.canvas.addEventListener("pointerup", end);
      this.canvas.addEventListener("pointercancel", end);
      this.canvas.addEventListener("wheel", (e) => {
        e.preventDefault();
        this.zoom = Math.min(4, Math.max(0.25, this.zoom * Math.exp(-e.deltaY * 0.001)));
        this.dirty = true;
      }, { passive: false });
      this.canvas.addEventListener("dblclick", () => this.resetView());
    }

    setPose(pose) {
      const now = performance.now();
      this.pose = pose;
      this.poseAt = now;
      const people = pose.people || [];
      const key = `${pose.stream}:${pose.seq}`;
      if (key !== this.frameKey) {  // the first pose of a frame: its people and events (the same in each)
        this.frameKey = key;
        this.people = people;
        // A sender before schema 3 lists no people: its one pose's person is the one tracked.
        const tracked = new Set(people.length ? people.filter((p) => p.state === "tracked").map((p) => p.id)
                                              : pose.has_person ? [pose.person] : []);
        for (const id of this.skeletons.keys()) if (!tracked.has(id)) this.skeletons.delete(id);
        const happened = (pose.events || []).map((e) => ({ text: `person ${e.person} ${EVENT_TEXT[e.kind] || e.kind}`,
                                                           at: now }));
        this.events = [...happened, ...this.events].slice(0, EVENTS.max);  // the newest frame's first, in their order
      }
      if (pose.has_person && pose.joints[0].position) this.skeletons.set(pose.person, { pose, at: now });
      else this.skeletons.delete(pose.person);
      this.follow();
      this.dirty = true;
    }

    // The view turns about the tracked people's hips (without any: where the people in view
    // stand), smoothed; the floor grid is at the lowest foot.
    follow() {
      const poses = [...this.skeletons.values()].map((s) => s.pose);
      const hips = poses.map((p) => p.joints[0].position);
      const centre = hips.length ? mean(hips) : this.people.length ? mean(this.people.map((p) => p.position)) : null;
      if (!centre) return;
      const a = this.pivot ? VIEW.pivotSmoothing : 1;
      this.pivot = this.pivot ? this.pivot.map((v, i) => v + a * (centre[i] - v)) : centre;
      const feet = poses.flatMap((p) => p.joints.filter((j) => j.position && /Foot|Ankle/.test(j.name)))
        .map((j) => j.position[1]);
      if (feet.length) {
        const floor = Math.min(...feet);
        this.floorY = this.floorY === null ? floor : this.floorY + a * (floor - this.floorY);
      }
    }

    // Forget the poses older than STALE_MS (and the people of a frame that old), and the events
    // shown long enough; called every animation frame.
    expire(now) {
      for (const [id, s] of this.skeletons) {
        if (now - s.at > STALE_MS) {
          this.skeletons.delete(id);
          this.dirty = true;
        }
      }
      if (this.people.length && now - this.poseAt > STALE_MS) {
        this.people = [];
        this.dirty = true;
      }
      const shown = this.events.filter((e) => now - e.at <= EVENTS.shownMs);
      if (shown.length !== this.events.length) {
        this.events = shown;
        this.dirty = true;
      }
    }

    // Camera frame -> canvas pixels: turn about the pivot (yaw about the vertical, then pitch),
    // then a perspective projection from VIEW.distance metres away.
    project(p) {
      const c = this.pivot;
      const dx = -(p[0] - c[0]), dy = p[1] - c[1], dz = p[2] - c[2];
      const cy = Math.cos(this.yaw), sy = Math.sin(this.yaw);
      const x = cy * dx + sy * dz, z1 = -sy * dx + cy * dz;
      const cp = Math.cos(this.pitch), sp = Math.sin(this.pitch);
      const y = cp * dy - sp * z1, z = sp * dy + cp * z1;
      const { width: w, height: h } = this.canvas;
      const s = (VIEW.focal * h * this.zoom) / Math.max(0.2, VIEW.distance + z);
      return [w / 2 + s * x, h / 2 - s * y, z];  // z: the depth in the view (for the drawing order)
    }

    drawGrid() {
      if (this.floorY === null) return;
      const ctx = this.ctx, c = this.pivot, half = VIEW.gridHalfM, step = VIEW.gridStepM;
      ctx.strokeStyle = "#2e3338";
      ctx.lineWidth = 1;
      for (let t = -half; t <= half + 1e-9; t += step) {
        for (const [a, b] of [[[c[0] + t, this.floorY, c[2] - half], [c[0] + t, this.floorY, c[2] + half]],
                              [[c[0] - half, this.floorY, c[2] + t], [c[0] + half, this.floorY, c[2] + t]]]) {
          const pa = this.project(a), pb = this.project(b);
          ctx.beginPath(); ctx.moveTo(pa[0], pa[1]); ctx.lineTo(pb[0], pb[1]); ctx.stroke();
        }
      }
    }

    draw() {
      if (!this.dirty) return;
      this.dirty = false;
      const ctx = this.ctx, pose = this.pose;
      ctx.fillStyle = "#000";
      ctx.fillRect(0, 0, this.canvas.width, this.canvas.height);
      this.jointsDrawn = 0;
      this.drawnSkeletons = [];
      this.drawnOutlines = [];
      if (this.pivot && viewer.skeleton) {
        this.drawGrid();
        // Detected people as dashed boxes; hidden ones (not seen this frame, kept a moment by the
        // tracker where last seen) are drawn too, faintly and dotted, so that someone behind
        // another does not vanish from the picture; tracked people are their skeletons.
        for (const person of this.people) {
          if (person.state !== "tracked") this.drawOutline(person);
        }
        const skeletons = [...this.skeletons.values()].map((s) => s.pose)
          .map((p) => ({ pose: p, px: p.joints.map((j) => (j.position ? this.project(j.position) : null)) }))
          .sort((a, b) => (b.px[0] ? b.px[0][2] : 0) - (a.px[0] ? a.px[0][2] : 0));  // the farthest first
        for (const { pose: p, px } of skeletons) this.drawSkeleton(p, px);
      }
      if (!this.drawnSkeletons.length) {
        ctx.fillStyle = "#8a939c";
        ctx.font = "14px sans-serif";
        const text = !pose ? "no pose yet"
          : performance.now() - this.poseAt > STALE_MS ? "no recent pose"
            : this.people.length ? "no one tracked" : "no person in view";
        ctx.fillText(text, 12, 22);
      }
      this.framesDrawn += 1;
      if (pose) {
        this.drawnSeq = pose.seq;
        this.showFacts(pose);
      }
      this.showPeople();
      this.showEvents();
    }

    drawSkeleton(pose, px) {
      const ctx = this.ctx, joints = pose.joints, colour = colours(pose.person);
      ctx.lineCap = "round";
      for (const [parent, child] of viewer.skeleton.bones) {
        if (!px[parent] || !px[child]) continue;
        for (const [width, stroke] of [[7, "#000"], [4, colour[side(joints[child].name)]]]) {
          ctx.strokeStyle = stroke;
          ctx.lineWidth = width;
          ctx.beginPath(); ctx.moveTo(px[parent][0], px[parent][1]); ctx.lineTo(px[child][0], px[child][1]);
          ctx.stroke();
        }
      }
      let drawn = 0;
      joints.forEach((joint, i) => {
        if (!px[i]) return;
        const c = colour[side(joint.name)];
        ctx.beginPath();
        ctx.arc(px[i][0], px[i][1], joint.state === "not_tracked" ? 3 : 6, 0, 2 * Math.PI);
        ctx.fillStyle = joint.state === "tracked" ? c : "#000";
        ctx.fill();
        ctx.lineWidth = 2;
        ctx.strokeStyle = joint.state === "not_tracked" ? "#777" : c;
        ctx.stroke();
        drawn += 1;
      });
      ctx.fillStyle = "#f0c040";
      for (const e of pose.extrema) {
        const p = this.project(e);
        ctx.fillRect(p[0] - 2, p[1] - 2, 4, 4);
      }
      const top = px.filter(Boolean).reduce((a, b) => (b[1] < a[1] ? b : a));  // the highest joint
      this.label(String(pose.person), top[0], top[1] - 14, colour.centre);
      this.jointsDrawn += drawn;
      this.drawnSkeletons.push({ person: pose.person, seq: pose.seq, joints: drawn, colour: colour.centre });
    }

    // A box OUTLINE.height tall standing where the person is, its edges dashed (detected) or
    // dotted and faint (hidden), in the person's colour.
    drawOutline(person) {
      const ctx = this.ctx, [x, y, z] = person.position, colour = colours(person.id);
      const above = this.floorY === null ? null : y - this.floorY;
      const bottom = above !== null && above >= OUTLINE.feetMinM && above <= OUTLINE.feetMaxM
        ? this.floorY : y - OUTLINE.height / 2;
      const hw = OUTLINE.width / 2, hd = OUTLINE.depth / 2;
      const corners = [];
      for (const dy of [bottom, bottom + OUTLINE.height]) {
        for (const [dx, dz] of [[-hw, -hd], [hw, -hd], [hw, hd], [-hw, hd]]) {
          corners.push(this.project([x + dx, dy, z + dz]));
        }
      }
      const edges = [[0, 1], [1, 2], [2, 3], [3, 0], [4, 5], [5, 6], [6, 7], [7, 4], [0, 4], [1, 5], [2, 6], [3, 7]];
      const hidden = person.state === "hidden";
      ctx.save();
      ctx.globalAlpha = hidden ? 0.35 : 1;
      ctx.setLineDash(hidden ? [2, 6] : [8, 6]);
      ctx.lineWidth = 2;
      ctx.strokeStyle = colour.centre;
      for (const [a, b] of edges) {
        ctx.beginPath(); ctx.moveTo(corners[a][0], corners[a][1]); ctx.lineTo(corners[b][0], corners[b][1]);
        ctx.stroke();
      }
      const top = corners.slice(4).reduce((a, b) => (b[1] < a[1] ? b : a));
      const centreX = corners.slice(4).reduce((sum, c) => sum + c[0], 0) / 4;
      this.label(`${person.id} ${person.state}`, centreX, top[1] - 8, colour.centre);
      ctx.restore();
      this.drawnOutlines.push({ person: person.id, state: person.state, colour: colour.centre });
    }

    label(text, x, y, colour) {
      const ctx = this.ctx;
      ctx.font = "bold 13px sans-serif";
      ctx.textAlign = "center";
      ctx.lineWidth = 3;
      ctx.strokeStyle = "#000";
      ctx.setLineDash([]);
      ctx.strokeText(text, x, y);
      ctx.fillStyle = colour;
      ctx.fillText(text, x, y);
      ctx.textAlign = "start";
    }

    showFacts(pose) {
      const tracked = [...this.skeletons.keys()].sort((a, b) => a - b);
      const rows = [["seq", pose.seq],
                    ["tracked", tracked.length ? tracked.map((id) => `person ${id}`).join(", ") : "no one"],
                    ["winner", pose.winner + (pose.local_only ? " (local only)" : "")
                               + (tracked.length > 1 ? ` (person ${pose.person})` : "")],
                    ["latency", `${fmt(pose.latency_ms)} ms`], ["note", pose.note || "–"]];
      this.facts.replaceChildren(...rows.flatMap(([k, v]) => {
        const dt = document.createElement("dt"), dd = document.createElement("dd");
        dt.textContent = k;
        dd.textContent = v;
        return [dt, dd];
      }));
    }

    // The legend: everyone in view (the newest frame's people, and the skeleton of a sender
    // that lists no people), nearest first: a swatch of their colour, their id and state.
    legendEntries() {
      const listed = this.people.map((p) => ({ id: p.id, state: p.state }));
      for (const id of this.skeletons.keys()) {
        if (!listed.some((p) => p.id === id)) listed.push({ id, state: "tracked" });
      }
      return listed.map((p) => ({ ...p, colour: colours(p.id).centre, drawn: this.skeletons.has(p.id) }));
    }

    showPeople() {
      const people = this.legendEntries();
      const key = JSON.stringify(people);
      if (key === this.shownLegend) return;
      this.shownLegend = key;
      this.legend.replaceChildren(...people.map((p) => {
        const li = document.createElement("li");
        li.dataset.person = p.id;
        li.dataset.state = p.state;
        li.className = p.state;
        const swatch = document.createElement("span");
        swatch.className = "swatch";
        swatch.style.borderColor = p.colour;
        if (p.state === "tracked") swatch.style.background = p.colour;
        const text = document.createElement("span");
        text.textContent = `person ${p.id}: ${p.state}${p.state === "tracked" && !p.drawn ? " (no skeleton yet)" : ""}`;
        li.append(swatch, text);
        return li;
      }));
    }

    showEvents() {
      const key = this.events.map((e) => `${e.at} ${e.text}`).join("\n");
      if (key === this.shownEvents) return;
      this.shownEvents = key;
      this.eventLog.replaceChildren(...this.events.map((e) => {
        const li = document.createElement("li");
        li.textContent = e.text;
        return li;
      }));
    }

    refreshDepth() {
      if (!this.hasDepth || this.depthBusy) return;
      this.depthBusy = true;
      this.img.src = withToken(`/api/v1/cameras/${encodeURIComponent(this.camera)}/depth.png?t=${Date.now()}`);
    }

    showMetrics(metrics) {
      const rows = metrics.stages.filter((s) => s.latency_ms)
        .map((s) => [s.service, s.latency_ms, `${fmt(s.fps)} fps, ${s.dropped} dropped, ${s.rejected} rejected`]);
      if (metrics.latency_ms) rows.push(["capture → pose", metrics.latency_ms, `${fmt(metrics.pose_fps)} poses/s`]);
      const scale = Math.max(FRAME_BUDGET_MS, ...rows.map((r) => r[1].p99)) * 1.1;
      this.timings.replaceChildren(...rows.map(([name, l, extra]) => {
        const div = document.createElement("div");
        div.className = "timing";
        div.dataset.stage = name;
        div.innerHTML = `<div class="label"><span></span><span></span></div>
          <div class="track"><div class="fill"></div><div class="p95"></div><div class="p99"></div></div>
          <div class="label"><span class="extra"></span></div>`;
        const [title, numbers] = div.querySelectorAll(".label span");
        title.textContent = name;
        numbers.textContent = `${fmt(l.p50)} / ${fmt(l.p95)} / ${fmt(l.p99)} ms`;
        div.querySelector(".extra").textContent = extra;
        div.querySelector(".fill").style.width = `${(100 * l.p50) / scale}%`;
        div.querySelector(".p95").style.left = `${(100 * l.p95) / scale}%`;
        div.querySelector(".p99").style.left = `${(100 * l.p99) / scale}%`;
        return div;
      }));
      if (!rows.length) this.timings.textContent = "no timings yet";
    }

    showHealth(health) {
      const alive = health ? health.alive : {};
      const names = [...new Set([...Object.keys(alive), ...(health ? health.missing : [])])];
      this.services.replaceChildren(...names.map((name) => {
        const li = document.createElement("li");
        li.className = alive[name] ? "ok" : "";
        li.textContent = alive[name] ? `${name} (${alive[name]})` : `${name}: missing`;
        return li;
      }));
    }
  }

  function view(camera) {
    let found = viewer.views.get(camera);
    if (!found) {
      found = new CameraView(camera);
      viewer.views.set(camera, found);
    }
    return found;
  }

  function connect() {
    const scheme = location.protocol === "https:" ? "wss://" : "ws://";
    const socket = new WebSocket(`${scheme}${location.host}${withToken("/ws/pose")}`);
    const badge = document.getElementById("connection");
    socket.onopen = () => {
      viewer.connected = true;
      badge.textContent = "live";
      badge.className = "badge ok";
    };
    socket.onmessage = (event) => {
      const pose = JSON.parse(event.data);
      viewer.posesReceived += 1;
      view(pose.camera).setPose(pose);
    };
    socket.onclose = () => {
      viewer.connected = false;
      badge.textContent = "disconnected";
      badge.className = "badge down";
      setTimeout(connect, POLL_MS.reconnect);
    };
  }

  async function pollCameras() {
    try {
      const { body } = await getJSON("/api/v1/cameras");
      for (const info of body.cameras) {
        const v = view(info.camera);
        v.hasDepth = info.depth !== null;
        v.status.textContent = info.pose_fps === null ? "" : `${fmt(info.pose_fps)} poses/s`;
      }
    } catch (err) { /* the gateway restarts: try again at the next poll */ }
  }

  async function pollMetrics() {
    try {
      const { body } = await getJSON("/api/v1/metrics");
      for (const camera of body.cameras) viewer.views.get(camera.camera)?.showMetrics(camera);
    } catch (err) { /* as above */ }
  }

  async function pollHealth() {
    const badge = document.getElementById("health");
    try {
      const { body } = await getJSON("/health");
      const word = body.status === "starting" ? "starting" : "unhealthy";
      badge.textContent = body.status === "ok" ? "healthy" : `${word}: ${body.problems.join("; ")}`;
      badge.className = `badge ${body.status === "ok" ? "ok" : "down"}`;
      for (const [camera, v] of viewer.views) v.showHealth(body.cameras.find((c) => c.camera === camera));
    } catch (err) {
      badge.textContent = "gateway unreachable";
      badge.className = "badge down";
    }
  }

  function animate() {
    const now = performance.now();
    for (const v of viewer.views.values()) {
      v.expire(now);
      v.draw();
    }
    requestAnimationFrame(animate);
  }

  async function start() {
    viewer.skeleton = (await getJSON("/api/v1/skeleton")).body;
    connect();
    for (const [poll, ms] of [[pollCameras, POLL_MS.cameras], [pollMetrics, POLL_MS.metrics],
                              [pollHealth, POLL_MS.health]]) {
      poll();
      setInterval(poll, ms);
    }
    setInterval(() => viewer.views.forEach((v) => v.refreshDepth()), POLL_MS.depth);
    requestAnimationFrame(animate);
  }

  window.depthposeViewer = {
    stats() {
      const cameras = {};
      for (const [name, v] of viewer.views) {
        cameras[name] = { seq: v.drawnSeq, jointsDrawn: v.jointsDrawn, framesDrawn: v.framesDrawn,
                          yaw: v.yaw, depthLoads: v.depthLoads, timingBars: v.timings.querySelectorAll(".timing").length,
                          services: v.services.querySelectorAll("li.ok").length,
                          skeletons: v.drawnSkeletons, outlines: v.drawnOutlines, people: v.legendEntries(),
                          events: v.events.map((e) => e.text) };
      }
      return { posesReceived: viewer.posesReceived, connected: viewer.connected, cameras };
    },
  };

  start();
})();
