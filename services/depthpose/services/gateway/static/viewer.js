// The depthpose live viewer: every camera's skeleton in 3D from the gateway's WebSocket,
// its depth image, per-stage timings and service health. Plain JS and a 2D canvas, no library.
//
// Positions are metres in the camera frame (Kinect SDK axes: +X to the camera's left, +Y up,
// +Z forward); the initial view looks from the camera, so the skeleton appears as in the depth
// image. window.depthposeViewer.stats() reports what was drawn (used by the browser test).
"use strict";

(() => {
  const COLOURS = { left: "rgb(255,64,255)", right: "rgb(64,255,64)", centre: "rgb(255,255,255)" };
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
      this.pose = null;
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
      this.pose = pose;
      const hip = pose.joints[0].position;
      if (pose.has_person && hip) {
        const a = this.pivot ? VIEW.pivotSmoothing : 1;
        this.pivot = this.pivot ? this.pivot.map((v, i) => v + a * (hip[i] - v)) : hip.slice();
        const feet = pose.joints.filter((j) => j.position && /Foot|Ankle/.test(j.name)).map((j) => j.position[1]);
        if (feet.length) {
          const floor = Math.min(...feet);
          this.floorY = this.floorY === null ? floor : this.floorY + a * (floor - this.floorY);
        }
      }
      this.dirty = true;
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
      return [w / 2 + s * x, h / 2 - s * y];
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
      if (pose && this.pivot && viewer.skeleton) {
        this.drawGrid();
        const joints = pose.joints;
        const px = joints.map((j) => (j.position ? this.project(j.position) : null));
        ctx.lineCap = "round";
        for (const [parent, child] of viewer.skeleton.bones) {
          if (!px[parent] || !px[child]) continue;
          for (const [width, colour] of [[7, "#000"], [4, COLOURS[side(joints[child].name)]]]) {
            ctx.strokeStyle = colour;
            ctx.lineWidth = width;
            ctx.beginPath(); ctx.moveTo(px[parent][0], px[parent][1]); ctx.lineTo(px[child][0], px[child][1]);
            ctx.stroke();
          }
        }
        joints.forEach((joint, i) => {
          if (!px[i]) return;
          const colour = COLOURS[side(joint.name)];
          ctx.beginPath();
          ctx.arc(px[i][0], px[i][1], joint.state === "not_tracked" ? 3 : 6, 0, 2 * Math.PI);
          ctx.fillStyle = joint.state === "tracked" ? colour : "#000";
          ctx.fill();
          ctx.lineWidth = 2;
          ctx.strokeStyle = joint.state === "not_tracked" ? "#777" : colour;
          ctx.stroke();
          this.jointsDrawn += 1;
        });
        ctx.fillStyle = "#f0c040";
        for (const e of pose.extrema) {
          const p = this.project(e);
          ctx.fillRect(p[0] - 2, p[1] - 2, 4, 4);
        }
      }
      if (!pose || !pose.has_person) {
        ctx.fillStyle = "#8a939c";
        ctx.font = "14px sans-serif";
        ctx.fillText(pose ? "no person in view" : "no pose yet", 12, 22);
      }
      this.framesDrawn += 1;
      if (pose) {
        this.drawnSeq = pose.seq;
        this.showFacts(pose);
      }
    }

    showFacts(pose) {
      const rows = [["seq", pose.seq], ["person", pose.has_person ? "yes" : "no"],
                    ["winner", pose.winner + (pose.local_only ? " (local only)" : "")],
                    ["latency", `${fmt(pose.latency_ms)} ms`], ["note", pose.note || "–"]];
      this.facts.replaceChildren(...rows.flatMap(([k, v]) => {
        const dt = document.createElement("dt"), dd = document.createElement("dd");
        dt.textContent = k;
        dd.textContent = v;
        return [dt, dd];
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
    for (const v of viewer.views.values()) v.draw();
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
                          services: v.services.querySelectorAll("li.ok").length };
      }
      return { posesReceived: viewer.posesReceived, connected: viewer.connected, cameras };
    },
  };

  start();
})();
