"""The viewer page in a real headless Chromium (Debian's ``chromium``), driven over the Chrome
DevTools Protocol: the skeleton is drawn and moves with the live poses, the view turns with
the mouse, the depth picture, timing bars and service health show; a screenshot is saved.

Several people: the frames of a camera with two tracked people and one detected are drawn as two
skeletons, each in its person's colour, and a dashed box; the legend lists the three, the events
show; a person no longer listed loses their skeleton, and a camera whose poses stop is emptied.

Without ``chromium`` on the PATH the test skips, except on CI (``CI`` set), where it fails.
Set ``DEPTHPOSE_SCREENSHOT_DIR`` to keep the screenshots (``viewer.png``, ``viewer-two-people.png``) there too.
"""

from __future__ import annotations

import base64
import dataclasses
import itertools
import json
import os
import shutil
import subprocess
import threading
import time
import types
from pathlib import Path

import cv2
import numpy as np
import pytest
from gateway_harness import (
    Gateway,
    Publishers,
    metrics_message,
    person_frame,
    pose_message,
    start_network_and_gateway,
    stop,
)
from service_harness import START_TIMEOUT_S, wait_until
from websockets.sync.client import connect as ws_connect

from depthpose import bus
from depthpose.messages import PersonEvent, PersonInView

CHROMIUM = shutil.which("chromium")
if CHROMIUM is None and not os.environ.get("CI"):
    pytest.skip("no chromium on the PATH (apt-get install chromium)", allow_module_level=True)

#: The flags of a hermetic headless browser: no GPU, no network of its own, a fresh profile.
CHROMIUM_FLAGS = (
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--disable-dev-shm-usage",
    "--remote-debugging-port=0",
)
#: The page's viewport (CSS pixels).
WIDTH, HEIGHT = 1180, 720
CAMERA = "view"
#: The live stream the page sees: poses at POSE_HZ, depth frames and metrics less often.
POSE_HZ, FRAME_EVERY, METRICS_EVERY = 20.0, 4, 10
#: How long the page may take to show something after it appears (seconds).
PAGE_S = 30.0

#: Canvas pixels of person 1's left (magenta) and right (pale magenta) bone colours, and a checksum of all.
CANVAS_PIXELS_JS = """(() => {
  const c = document.querySelector('section[data-camera="%s"] canvas.skeleton');
  const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;
  let left = 0, right = 0, sum = 0;
  for (let i = 0; i < d.length; i += 4) {
    const r = d[i], g = d[i + 1], b = d[i + 2];
    if (r > 200 && g < 100 && b > 200) left++;
    else if (r > 200 && g > 130 && g < 190 && b > 200) right++;
    sum = (Math.imul(sum, 31) + r * 3 + g * 5 + b * 7) >>> 0;
  }
  const box = c.getBoundingClientRect();
  return {left, right, sum, x: box.left + box.width / 2, y: box.top + box.height / 2};
})()""".replace("%s", CAMERA)


class DevTools:
    """A minimal Chrome DevTools Protocol client over the page target's WebSocket."""

    def __init__(self, websocket) -> None:
        self._ws = websocket
        self._ids = itertools.count(1)

    def call(self, method: str, **params):
        call_id = next(self._ids)
        self._ws.send(json.dumps({"id": call_id, "method": method, "params": params}))
        while True:  # events come in between: skip them
            reply = json.loads(self._ws.recv(timeout=PAGE_S))
            if reply.get("id") == call_id:
                if "error" in reply:
                    raise AssertionError(f"{method}: {reply['error']}")
                return reply["result"]

    def evaluate(self, expression: str):
        result = self.call("Runtime.evaluate", expression=expression, returnByValue=True)
        if "exceptionDetails" in result:
            raise AssertionError(f"{expression[:60]}...: {result['exceptionDetails']}")
        return result["result"].get("value")


def start_chromium(profile: Path, log: Path) -> tuple[subprocess.Popen, str]:
    """Chromium with a fresh profile, and the DevTools WebSocket URL of its blank page."""
    import httpx

    with open(log, "wb") as out:
        process = subprocess.Popen(
            [CHROMIUM, *CHROMIUM_FLAGS, f"--user-data-dir={profile}", "about:blank"],
            stdin=subprocess.DEVNULL,
            stdout=out,
            stderr=subprocess.STDOUT,
        )
    port_file = profile / "DevToolsActivePort"

    def page_target():
        if process.poll() is not None:
            raise AssertionError(f"chromium exited with {process.returncode}: {log.read_text()[-2000:]}")
        if not port_file.is_file() or not port_file.read_text().strip():
            return None
        port = int(port_file.read_text().split()[0])
        pages = [t for t in httpx.get(f"http://127.0.0.1:{port}/json/list").json() if t["type"] == "page"]
        return pages[0]["webSocketDebuggerUrl"] if pages else None

    try:
        return process, wait_until(page_target, START_TIMEOUT_S, "chromium's DevTools", poll_s=0.1)
    except BaseException:
        stop_chromium(process)
        raise


def stop_chromium(process: subprocess.Popen) -> None:
    process.terminate()
    try:
        process.wait(timeout=10)
    except subprocess.TimeoutExpired:
        process.kill()
        process.wait()


class LiveStream(threading.Thread):
    """Publishes the waving figure's poses (and depth frames, metrics) until stopped."""

    def __init__(self, publishers) -> None:
        super().__init__(name="live-stream", daemon=True)
        self.publishers = publishers
        self.stopped = threading.Event()

    def run(self) -> None:
        start = time.monotonic()
        for seq in itertools.count():
            if self.stopped.wait(max(0.0, start + seq / POSE_HZ - time.monotonic())):  # the stream's pace
                return
            self.publishers.pose(pose_message(CAMERA, seq))
            if seq % FRAME_EVERY == 0:
                self.publishers.frame(person_frame(CAMERA, seq))
            if seq % METRICS_EVERY == 0:
                for service in ("capture", "features", "lookup", "fusion"):
                    self.publishers.metrics(
                        metrics_message(
                            CAMERA, service, f"{CAMERA}.test.{service}", published=seq, uptime_s=1.0 + seq / POSE_HZ
                        )
                    )


@pytest.fixture(scope="module")
def live(tmp_path_factory):
    parts = start_network_and_gateway(tmp_path_factory.mktemp("viewer-logs"), camera=CAMERA)
    processes, network, gateway, publishers, tokens = parts
    for service in ("capture", "features", "lookup", "fusion"):
        tokens.up(service, CAMERA)
    stream = LiveStream(publishers)
    stream.start()
    try:
        yield types.SimpleNamespace(gateway=gateway, processes=processes, network=network)
    finally:
        stream.stopped.set()
        stream.join(timeout=10)
        stop(*parts)


def test_the_viewer_draws_the_live_skeleton_and_turns_with_the_mouse(live, tmp_path):
    process, url = start_chromium(tmp_path / "profile", tmp_path / "chromium.log")
    try:
        with ws_connect(url, max_size=None, open_timeout=PAGE_S) as websocket:
            check_the_page(DevTools(websocket), live.gateway, tmp_path)
    finally:
        stop_chromium(process)


def test_the_viewer_sends_the_token_of_its_address(live, tmp_path):
    token_file = tmp_path / "token"
    token_file.write_text("viewer-token\n")
    gateway = Gateway(live.processes, live.network, "--token-file", str(token_file), camera=CAMERA, name="gw-token")
    process, url = start_chromium(tmp_path / "profile", tmp_path / "chromium.log")
    try:
        with ws_connect(url, max_size=None, open_timeout=PAGE_S) as websocket:
            devtools = DevTools(websocket)
            devtools.call("Page.enable")
            devtools.call("Page.navigate", url=f"{gateway.base_url}/#token=viewer-token")

            def live_with_depth():
                found = viewer_stats(devtools)
                camera = found and found["cameras"].get(CAMERA)
                return camera and found["connected"] and camera["jointsDrawn"] == 20 and camera["depthLoads"] > 0

            wait_until(live_with_depth, PAGE_S, "the viewer of a gateway with a token: poses and depth")
        metrics = gateway.get("/api/v1/metrics", headers={"Authorization": "Bearer viewer-token"}).json()
        assert metrics["gateway"]["rejected"].get("unauthorised", 0) == 0  # every request had it
    finally:
        stop_chromium(process)
        gateway.close()
        live.processes.stop("gw-token")


def viewer_stats(devtools: DevTools) -> dict | None:
    """What the page drew (``window.depthposeViewer.stats()``), None before it runs."""
    value = devtools.evaluate("window.depthposeViewer ? JSON.stringify(window.depthposeViewer.stats()) : ''")
    return json.loads(value) if value else None


def check_the_page(devtools: DevTools, gateway, tmp_path: Path) -> None:
    devtools.call("Emulation.setDeviceMetricsOverride", width=WIDTH, height=HEIGHT, deviceScaleFactor=1, mobile=False)
    devtools.call("Page.enable")
    devtools.call("Page.navigate", url=f"{gateway.base_url}/")

    def stats():
        return viewer_stats(devtools)

    def everything_shown():
        found = stats()
        camera = found and found["cameras"].get(CAMERA)
        return (
            found
            if (
                camera
                and found["connected"]
                and camera["jointsDrawn"] == 20
                and camera["depthLoads"] > 0
                and camera["timingBars"] == 4
                and camera["services"] == 4
            )
            else None
        )

    first = wait_until(everything_shown, PAGE_S, "the skeleton, depth picture, timing bars and health", poll_s=0.2)
    before = devtools.evaluate(CANVAS_PIXELS_JS)
    assert before["left"] > 200 and before["right"] > 200  # both sides' bones are drawn

    # Updating: later poses are drawn and the waving arm changes the picture.
    def moved():
        now = devtools.evaluate(CANVAS_PIXELS_JS)
        seq = stats()["cameras"][CAMERA]["seq"]
        return now if seq > first["cameras"][CAMERA]["seq"] + 5 and now["sum"] != before["sum"] else None

    wait_until(moved, PAGE_S, "later poses drawn", poll_s=0.2)
    assert stats()["posesReceived"] > first["posesReceived"]

    # Turning: a drag of 120 px turns the view 1.2 rad about the vertical.
    x, y = before["x"], before["y"]
    devtools.call("Input.dispatchMouseEvent", type="mousePressed", x=x, y=y, button="left", clickCount=1)
    for step in range(1, 7):
        devtools.call("Input.dispatchMouseEvent", type="mouseMoved", x=x + 20 * step, y=y, button="left", buttons=1)
    devtools.call("Input.dispatchMouseEvent", type="mouseReleased", x=x + 120, y=y, button="left", clickCount=1)
    assert stats()["cameras"][CAMERA]["yaw"] == pytest.approx(1.2)
    turned = devtools.evaluate(CANVAS_PIXELS_JS)
    assert turned["left"] > 100 and turned["right"] > 100

    shot = base64.b64decode(devtools.call("Page.captureScreenshot", format="png")["data"])
    path = tmp_path / "viewer.png"
    path.write_bytes(shot)
    if os.environ.get("DEPTHPOSE_SCREENSHOT_DIR"):
        keep = Path(os.environ["DEPTHPOSE_SCREENSHOT_DIR"])
        keep.mkdir(parents=True, exist_ok=True)
        shutil.copy(path, keep / "viewer.png")
    picture = cv2.imdecode(np.frombuffer(shot, np.uint8), cv2.IMREAD_COLOR)[:, :, ::-1]
    assert picture.shape == (HEIGHT, WIDTH, 3)
    magenta = (picture[:, :, 0] > 200) & (picture[:, :, 1] < 100) & (picture[:, :, 2] > 200)
    assert magenta.sum() > 100  # the skeleton is in the screenshot


# ----------------------------------------------------------------------------- several people

CROWD = "crowd"
#: The two tracked people stand this far to either side of the middle (metres: 0.8 m apart).
APART_M = 0.4
#: Where the detected person 3 stands (their centroid, camera frame): behind, to the camera's right.
DETECTED_AT = (-1.3, -0.05, 4.0)
#: How near (the sum of |R|, |G|, |B| differences) a canvas pixel is to a person's colour to count as it.
COLOUR_TOLERANCE = 30
#: The canvas pixels of the camera near each of the colours given (``[[r, g, b], ...]``).
COLOUR_PIXELS_JS = """((camera, colours) => {
  const c = document.querySelector(`section[data-camera="${camera}"] canvas.skeleton`);
  const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;
  const counts = colours.map(() => 0);
  for (let i = 0; i < d.length; i += 4) {
    colours.forEach(([r, g, b], k) => {
      if (Math.abs(d[i] - r) + Math.abs(d[i + 1] - g) + Math.abs(d[i + 2] - b) <= TOLERANCE) counts[k]++;
    });
  }
  return counts;
})""".replace("TOLERANCE", str(COLOUR_TOLERANCE))


class CrowdStream(threading.Thread):
    """Publishes the frames of camera CROWD at POSE_HZ, each a pose message per tracked person:
    ``people = "two"``: persons 1 and 2 tracked APART_M to either side, 3 detected at DETECTED_AT;
    ``"one"``: person 2 gone (lost); ``"nobody"``: person 1 gone too, person 3 hidden; ``None``:
    nothing (the camera's poses stop)."""

    def __init__(self, publishers: Publishers) -> None:
        super().__init__(name="crowd-stream", daemon=True)
        self.publishers = publishers
        self.people: str | None = "two"
        self.stopped = threading.Event()

    def frame(self, seq: int, shown: str | None, people: str) -> list:
        one = PersonInView(1, "tracked", (APART_M, 0.25, 2.5))
        two = PersonInView(2, "tracked", (-APART_M, 0.25, 2.5))
        three = PersonInView(3, "detected", DETECTED_AT)
        if people == "two":
            listed, offsets = (one, two, three), {1: APART_M, 2: -APART_M}
            events = (
                *(PersonEvent("appeared", i) for i in (1, 2, 3)),
                PersonEvent("tracked", 1),
                PersonEvent("tracked", 2),
            )
        elif people == "one":
            listed, offsets, events = (one, three), {1: APART_M}, (PersonEvent("lost", 2),)
        else:  # no one tracked: a pose of no person, and person 3 hidden where last seen
            listed, offsets, events = (dataclasses.replace(three, state="hidden"),), {}, (PersonEvent("lost", 1),)
        first = shown != people  # a frame's events are those of its first frame of this kind
        messages = [
            pose_message(CROWD, seq, person=person, people=listed, offset_m=offset)
            for person, offset in offsets.items()
        ] or [pose_message(CROWD, seq, has_person=False, people=listed)]
        return [dataclasses.replace(m, events=events if first else ()) for m in messages]

    def run(self) -> None:
        start, shown = time.monotonic(), None
        for seq in itertools.count():
            if self.stopped.wait(max(0.0, start + seq / POSE_HZ - time.monotonic())):
                return
            people = self.people
            if people is None:
                continue
            for message in self.frame(seq, shown, people):
                self.publishers.pose(message)
            shown = people


def in_section(camera: str, selector: str = "") -> str:
    """A JS string of the CSS selector of ``selector`` in the camera's section (the section itself without)."""
    return json.dumps(f'section[data-camera="{camera}"] {selector}'.strip())


def rgb(text: str) -> list[int]:
    """``"rgb(1,2,3)"`` -> ``[1, 2, 3]``."""
    return [int(v) for v in text[text.index("(") + 1 : text.index(")")].split(",")]


def test_the_viewer_draws_each_person_in_their_colour_and_the_detected_as_outlines(live, tmp_path):
    """Two tracked people, two skeletons in two colours, and person 3 (detected) a dashed box;
    the legend lists all three and the events show. When the frames no longer list person 2,
    their skeleton goes; when no one is tracked, person 1's goes too and person 3 (hidden) is a
    faint outline; when the poses stop, the outline goes (older than the viewer's 0.5 s)."""
    publishers = Publishers(live.network.session)
    stream = CrowdStream(publishers)
    process, url = start_chromium(tmp_path / "profile", tmp_path / "chromium.log")
    try:
        with ws_connect(url, max_size=None, open_timeout=PAGE_S) as websocket:
            devtools = DevTools(websocket)
            devtools.call(
                "Emulation.setDeviceMetricsOverride", width=WIDTH, height=HEIGHT, deviceScaleFactor=1, mobile=False
            )
            devtools.call("Page.enable")
            devtools.call("Page.navigate", url=f"{live.gateway.base_url}/")
            wait_until(lambda: (viewer_stats(devtools) or {}).get("connected"), PAGE_S, "the viewer's WebSocket")
            publishers.wait_matched(bus.pose_key(CROWD))
            stream.start()  # after the page listens: it sees the first frame's events
            check_several_people(devtools, stream, tmp_path)
    finally:
        stream.stopped.set()
        if stream.is_alive():
            stream.join(timeout=10)
        publishers.close()
        stop_chromium(process)


def check_several_people(devtools: DevTools, stream: CrowdStream, tmp_path: Path) -> None:
    def crowd():
        found = viewer_stats(devtools)
        return found and found["cameras"].get(CROWD)

    def drawn(camera):
        skeletons = sorted(s["person"] for s in camera["skeletons"])
        outlines = [(o["person"], o["state"]) for o in camera["outlines"]]
        return skeletons, outlines

    def everyone():
        camera = crowd()
        return camera if camera and drawn(camera) == ([1, 2], [(3, "detected")]) else None

    camera = wait_until(everyone, PAGE_S, "two skeletons and an outline", poll_s=0.1)
    colour = {s["person"]: s["colour"] for s in camera["skeletons"]}
    colour[3] = camera["outlines"][0]["colour"]
    assert len(set(colour.values())) == 3  # each person in their own colour
    assert [(p["id"], p["state"], p["colour"]) for p in camera["people"]] == [
        (1, "tracked", colour[1]),
        (2, "tracked", colour[2]),
        (3, "detected", colour[3]),
    ]
    assert camera["jointsDrawn"] == 40
    assert {"person 1 appeared", "person 3 appeared", "person 2 is tracked"} <= set(camera["events"])
    legend = devtools.evaluate(
        f"[...document.querySelectorAll({in_section(CROWD, 'ul.people li')})].map((li) => li.textContent).join('|')"
    )
    assert legend == "person 1: tracked|person 2: tracked|person 3: detected"
    events = devtools.evaluate(f"document.querySelector({in_section(CROWD, 'ol.events')}).textContent")
    assert "person 3 appeared" in events

    def pixels():
        return dict(
            zip(
                (1, 2, 3),
                devtools.evaluate(
                    f"{COLOUR_PIXELS_JS}({json.dumps(CROWD)}, {json.dumps([rgb(colour[i]) for i in (1, 2, 3)])})"
                ),
            )
        )

    both = pixels()
    assert both[1] > 300 and both[2] > 300  # two skeletons
    assert both[3] > 100  # the dashed box

    shot = screenshot_of(devtools, CROWD)
    path = tmp_path / "viewer-two-people.png"
    path.write_bytes(shot)
    shutil.copy(path, "/tmp/viewer-two-people.png")
    if os.environ.get("DEPTHPOSE_SCREENSHOT_DIR"):
        keep = Path(os.environ["DEPTHPOSE_SCREENSHOT_DIR"])
        keep.mkdir(parents=True, exist_ok=True)
        shutil.copy(path, keep / path.name)
    picture = cv2.imdecode(np.frombuffer(shot, np.uint8), cv2.IMREAD_COLOR)[:, :, ::-1].astype(int)
    for person in (1, 2, 3):
        near = np.abs(picture - rgb(colour[person])).sum(axis=2) <= COLOUR_TOLERANCE
        assert near.sum() > 100, person  # in the screenshot too

    # Person 2 leaves: the frames list persons 1 (tracked) and 3 (detected) only.
    stream.people = "one"

    def person_2_gone():
        camera = crowd()
        return camera if camera and drawn(camera) == ([1], [(3, "detected")]) else None

    camera = wait_until(person_2_gone, PAGE_S, "person 2's skeleton forgotten", poll_s=0.1)
    assert [p["id"] for p in camera["people"]] == [1, 3]
    assert "person 2 is lost" in camera["events"]
    one = pixels()
    assert one[1] > 300 and one[3] > 100
    assert one[2] == 0  # nothing of person 2's colour is left

    # No one tracked (poses of no person), person 3 hidden: no skeleton, a faint outline.
    stream.people = "nobody"

    def nobody_tracked():
        camera = crowd()
        return camera if camera and drawn(camera) == ([], [(3, "hidden")]) else None

    camera = wait_until(nobody_tracked, PAGE_S, "no skeleton, person 3 hidden", poll_s=0.1)
    assert [(p["id"], p["state"]) for p in camera["people"]] == [(3, "hidden")] and camera["jointsDrawn"] == 0
    assert "person 1 is lost" in camera["events"]
    assert pixels()[1] == 0

    # The poses stop: the people of the last frame are forgotten too (older than the viewer's 0.5 s).
    stream.people = None
    wait_until(lambda: crowd()["people"] == [], PAGE_S, "the people of a camera whose poses stopped forgotten")
    assert drawn(crowd()) == ([], [])


def screenshot_of(devtools: DevTools, camera: str) -> bytes:
    """A PNG of the camera's section of the page (scrolled into view, once its place on the page
    stays the same for a moment: the other sections grow as their timings and legends come)."""
    where = (
        f"(() => {{ const s = document.querySelector({in_section(camera)});"
        " s.scrollIntoView(); const r = s.getBoundingClientRect();"
        " return {x: r.left + scrollX, y: r.top + scrollY, width: r.width, height: r.height}; })()"
    )
    boxes = [devtools.evaluate(where)]

    def settled():
        time.sleep(0.2)
        boxes.append(devtools.evaluate(where))
        return boxes[-1] == boxes[-2]

    wait_until(settled, PAGE_S, f"the section of {camera} in its place")
    clip = {**boxes[-1], "scale": 1}
    return base64.b64decode(devtools.call("Page.captureScreenshot", format="png", clip=clip)["data"])
