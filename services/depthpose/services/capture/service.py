"""The capture service: depth frames from a source onto ``depthpose/<camera>/frame``.

The source is a SPEC (``--source``: a recording, the simulator, a RealSense or Azure Kinect
camera or recording, a plug-in; ``docs/cameras.md``), opened by :mod:`depthpose.sources.spec`
and read on a thread of its own (:class:`depthpose.sources.reader.FrameReader`), so that a
camera that blocks never blocks the service: when the source has delivered no frame for
``--stall-timeout`` seconds (default 2) while capture waits for one, capture reports itself
unhealthy (``problems`` in its metrics, which the gateway's ``/health`` shows, and the
``stalls`` counter) and healthy again with the next frame.  A source that fails while
running (a camera unplugged) ends the service with exit code 1 and one line (the supervisor
of ``depthpose up`` starts it again).

Each frame carries the camera id, the stream id (new at every start), a sequence number,
the capture time, the intrinsics and the uint16 depth.  The source's background model is
published once on ``depthpose/<camera>/background`` and served there on request
(queryable); frames name it by ``background_id``.

Pacing (``--pace``): ``realtime`` publishes each frame at its due time (the recording's
timestamps or ``--fps``); stages that cannot keep up drop stale frames.  ``max`` goes as
fast as the pipeline processes every frame: the next frame goes out when the poses of the
previous one have come back (one per person it tracks; one frame in flight), or after
``--pose-timeout`` (counted).
That is the data flow of the in-process tracker, frame by frame, for comparisons with it.
(More frames in flight would not help: sent together they reach the features stage
together, and its newest-wins input drops all but one.)
"""

from __future__ import annotations

import argparse
import logging
import os
import time
from dataclasses import dataclass, field
from pathlib import Path

import zenoh

from depthpose import bus
from depthpose.camera import CAMERA_PRESETS
from depthpose.messages import (
    MAX_TRACKED_PEOPLE,
    NO_PERSON,
    BackgroundMessage,
    FrameMessage,
    PoseMessage,
    background_content_id,
    encode,
)
from depthpose.sources.base import FrameSource, SourceError, SourceFrame
from depthpose.sources.collect import load_background
from depthpose.sources.reader import FrameReader
from depthpose.sources.spec import (
    SYNTAX,
    SimulatorOptions,
    SourceOptions,
    open_source,
    parse_plugin_options,
    parse_spec,
)

log = logging.getLogger(__name__)

NAME = "capture"
PACES: tuple[str, ...] = ("realtime", "max")
#: Services capture can wait for before its first frame (their liveliness tokens).
PIPELINE: tuple[str, ...] = ("features", "lookup", "fusion")
#: A realtime frame this late (seconds) restarts the schedule instead of a burst to catch up.
MAX_LATENESS_S = 0.1
#: No frame from the source for this long (seconds) while capture waits for one: unhealthy.
STALL_TIMEOUT_S = 2.0


@dataclass(frozen=True)
class CaptureSettings:
    """Options of the capture service (flags of the same names)."""

    node: bus.NodeSettings = bus.NodeSettings()
    source: str | None = None  # a SPEC (docs/cameras.md); default: the simulator's --motion
    background: Path | None = None  # a background file (the empty scene) instead of the source's
    motion: str = "02_05"  # simulator: CMU clip name or motion file
    camera: str = "sr4000"  # simulator: camera preset (and its sensor model)
    actor: str = "male1591"  # simulator: the actor's mesh
    seconds: float | None = None  # simulator: only the clip's first seconds
    seed: int = 0  # simulator: sensor noise seed
    recording: Path | None = None  # a recording file instead of the simulator
    plugin: str | None = None  # MODULE:FACTORY of a real camera instead
    plugin_options: dict[str, str] = field(default_factory=dict)
    fps: float | None = None  # simulator default 30; recording default: its timestamps
    pace: str = "realtime"
    loop: bool = True
    pose_timeout_s: float = 5.0  # max: go on without the previous frame's pose after this
    wait_for: tuple[str, ...] = ()  # services whose tokens must be present before the first frame
    wait_timeout_s: float = 120.0
    stall_timeout_s: float = STALL_TIMEOUT_S
    data_dir: Path | None = None

    def __post_init__(self) -> None:
        if self.pace not in PACES:
            raise ValueError(f"`pace` must be one of {', '.join(PACES)}, got {self.pace!r}")
        given = [name for name in ("source", "recording", "plugin") if getattr(self, name) is not None]
        if len(given) > 1:
            raise ValueError(f"give one source, not {' and '.join('--' + name for name in given)}")
        if self.source is not None:
            parse_spec(self.source)
        if not self.stall_timeout_s > 0:
            raise ValueError(f"`stall_timeout_s` must be > 0, got {self.stall_timeout_s!r}")
        if self.camera not in CAMERA_PRESETS:
            raise ValueError(f"`camera` must be one of {', '.join(CAMERA_PRESETS)}, got {self.camera!r}")
        unknown = set(self.wait_for) - set(PIPELINE)
        if unknown:
            raise ValueError(f"`wait_for` takes {', '.join(PIPELINE)}, got {', '.join(sorted(unknown))}")

    @property
    def spec(self) -> str:
        """The SPEC of the source: ``source``, or the one ``recording``, ``plugin`` or the simulator name."""
        if self.source is not None:
            return self.source
        if self.recording is not None:
            return f"recording:{self.recording}"
        if self.plugin is not None:
            return f"plugin:{self.plugin}"
        return f"sim:{self.motion}"

    def make_source(self) -> FrameSource:
        """The source, opened (with the background file's empty scene, if given); SourceError if not."""
        source = open_source(
            self.spec,
            SourceOptions(
                fps=self.fps,
                loop=self.loop,
                simulator=SimulatorOptions(camera=self.camera, actor=self.actor, seconds=self.seconds, seed=self.seed),
                plugin_options=self.plugin_options,
                data_dir=self.data_dir,
            ),
        )
        if self.background is not None:
            try:
                source.background = load_background(self.background, source.intrinsics)
            except SourceError:
                source.close()
                raise
        return source


class CaptureNode(bus.ServiceNode):
    """Publishes the frames of a source (see the module docstring for the pacing)."""

    service = NAME
    warmup = "its first frame from the source"
    watchdog = False  # it watches its source instead (--stall-timeout: `problems`)

    def __init__(self, session: zenoh.Session, settings: CaptureSettings, source: FrameSource) -> None:
        super().__init__(session, settings.node)
        self.options = settings
        self.source = source
        self.stream = int.from_bytes(os.urandom(4), "little") | 1
        self.seq = 0
        self._reader = FrameReader(source)
        self._waiting_since: float | None = None  # monotonic time capture began to wait for the source
        self._stalled = False
        self.exit_code = 0
        self._frame_pub = self.publisher(bus.frame_key(self.camera))
        self._background = None
        if source.background is not None:
            self._background = BackgroundMessage(
                camera=self.camera,
                background_id=background_content_id(source.background),
                intrinsics=source.intrinsics,
                depth=source.background,
            )
            self._background_payload = encode(self._background)
            self._background_pub = self.publisher(bus.background_key(self.camera))
            self.declare(session.declare_queryable(bus.background_key(self.camera), self._serve_background))
        poses = 2 * MAX_TRACKED_PEOPLE  # room for a frame's poses, one per tracked person
        self._poses = self.inbox(bus.pose_key(self.camera), "pose", capacity=poses) if settings.pace == "max" else None
        self._awaiting: tuple[int, float] | None = None  # max: (seq, deadline) of the frame in flight
        self._returned: set[int] = set()  # max: the persons whose pose of the frame in flight came back
        self._start: float | None = None  # monotonic time of the stream's start
        self._next: SourceFrame | None = None  # the frame waiting for its due time

    def _serve_background(self, query: zenoh.Query) -> None:
        query.reply(bus.background_key(self.camera), self._background_payload)

    def run(self) -> int:
        if self.options.wait_for and not self._wait_for_pipeline():
            return 1
        if self._background is not None:
            self._background_pub.put(self._background_payload)
        self._reader.start()
        super().run()
        return self.exit_code

    def problems(self) -> list[str]:
        if self._stalled and self._waiting_since is not None:
            return [f"no frame from the source for {time.monotonic() - self._waiting_since:.1f} s"]
        return []

    def _next_frame(self, timeout: float) -> SourceFrame | None:
        """The source's next frame (None: none yet, or the source ended: then the node stops)."""
        if self._waiting_since is None:
            self._waiting_since = time.monotonic()
        frame = self._reader.take(timeout)
        if frame is not None:
            if self._stalled:
                log.warning(
                    "capture[%s]: frames again after %.1f s", self.camera, time.monotonic() - self._waiting_since
                )
                self._stalled = False
                self.publish_metrics_soon()
            self._waiting_since = None
            return frame
        if self._reader.finished:
            if self._reader.error is not None:
                log.error("capture[%s]: the source failed: %s", self.camera, self._reader.error)
                self.exit_code = 1
            else:
                log.info("capture[%s]: the source ended after %d frames", self.camera, self.seq)
            self.stop()
        elif not self._stalled and time.monotonic() - self._waiting_since > self.options.stall_timeout_s:
            self._stalled = True
            self.counters.add("stalls")
            log.warning(
                "capture[%s]: no frame from the source for %.1f s; unhealthy until frames come",
                self.camera,
                self.options.stall_timeout_s,
            )
            self.publish_metrics_soon()
        return None

    def _wait_for_pipeline(self) -> bool:
        """Wait until every service of ``wait_for`` has a live instance for this camera."""
        deadline = time.monotonic() + self.options.wait_timeout_s
        for service in self.options.wait_for:
            alive = bus.AliveSet(self, service, self.camera)
            while not alive.wait(self.step_timeout_s):
                if self.stopping:
                    return False
                if time.monotonic() > deadline:
                    log.error(
                        "capture[%s]: no %s service after %.0f s; giving up",
                        self.camera,
                        service,
                        self.options.wait_timeout_s,
                    )
                    return False
        return True

    def step(self, timeout: float) -> None:
        if self._awaiting is not None and not self._pose_returned(timeout):
            return
        if self._next is None:
            self._next = self._next_frame(timeout)
            if self._next is None:
                return
            if self._start is None:
                self._start = time.monotonic()
        frame = self._next
        if self.options.pace == "realtime" and frame.due_s is not None:
            wait = self._start + frame.due_s - time.monotonic()
            if wait > 0:
                time.sleep(min(wait, timeout))  # pacing the stream, not synchronisation
                if wait > timeout:
                    return
            elif wait < -MAX_LATENESS_S:
                self.counters.add("late")
                self._start = time.monotonic() - frame.due_s
        message = FrameMessage(
            camera=self.camera,
            stream=self.stream,
            seq=self.seq,
            t_capture_ns=frame.t_capture_ns or time.time_ns(),
            intrinsics=self.source.intrinsics,
            depth=frame.depth,
            background_id=0 if self._background is None else self._background.background_id,
        )
        self._frame_pub.put(encode(message))
        self._next = None
        self.counters.add("published")
        if self._poses is not None:
            self._awaiting = (self.seq, time.monotonic() + self.options.pose_timeout_s)
        self.seq += 1

    def _pose_returned(self, timeout: float) -> bool:
        """Whether the poses of the frame in flight came back, one of each person it tracks (or
        their time is up)."""
        assert self._awaiting is not None and self._poses is not None  # a frame is in flight
        seq, deadline = self._awaiting
        payload = self._poses.take(min(timeout, max(0.0, deadline - time.monotonic())))
        if payload is not None:
            pose = self.decode(payload, PoseMessage, "pose")
            if pose is not None and pose.stream == self.stream and pose.seq >= seq:
                self._returned = set() if pose.seq > seq else self._returned | {pose.person}
                tracked = {p.id for p in pose.people if p.state == "tracked"}
                if pose.seq > seq or pose.person == NO_PERSON or tracked <= self._returned:
                    self._awaiting, self._returned = None, set()
                    return True
        if time.monotonic() >= deadline:
            self._returned = set()
            log.warning(
                "capture[%s]: no pose for frame %d within %.1f s; going on",
                self.camera,
                seq,
                self.options.pose_timeout_s,
            )
            self.counters.add("pose_timeouts")
            self._awaiting = None
            return True
        return False

    def close(self) -> None:
        super().close()
        self._reader.stop()
        self.source.close()


def add_options(parser: argparse.ArgumentParser) -> None:
    bus.add_node_options(parser)
    d = CaptureSettings()
    src = parser.add_argument_group("the source")
    src.add_argument(
        "--source",
        default=None,
        metavar="SPEC",
        help=f"where the frames come from: {SYNTAX} (docs/cameras.md; default: the simulator, --motion)",
    )
    src.add_argument(
        "--background",
        type=Path,
        default=None,
        metavar="FILE",
        help="the empty scene from a background file (depthpose record --background) instead of the source's",
    )
    src.add_argument(
        "--stall-timeout",
        type=float,
        default=d.stall_timeout_s,
        metavar="S",
        help=f"unhealthy after S seconds without a frame from the source (default {d.stall_timeout_s:g})",
    )
    src.add_argument(
        "--recording", type=Path, default=None, metavar="REC.npz", help="stream a recording file (as --source REC.npz)"
    )
    src.add_argument(
        "--plugin",
        default=None,
        metavar="MODULE:FACTORY",
        help="a plug-in camera: FACTORY(options) returns a source (as --source plugin:MODULE:FACTORY)",
    )
    src.add_argument(
        "--plugin-option", nargs="+", default=[], metavar="KEY=VALUE", help="options passed to the plug-in factory"
    )
    sim = parser.add_argument_group("simulator (the default source)")
    sim.add_argument(
        "--motion", default=d.motion, metavar="CLIP", help=f"CMU clip name or .amc/.bvh file (default {d.motion})"
    )
    sim.add_argument(
        "--camera",
        default=d.camera,
        choices=sorted(CAMERA_PRESETS),
        help=f"camera preset and sensor model (default {d.camera})",
    )
    sim.add_argument("--actor", default=d.actor, help=f"the actor's mesh (default {d.actor})")
    sim.add_argument("--seconds", type=float, default=None, metavar="S", help="only the clip's first S seconds")
    sim.add_argument("--seed", type=int, default=d.seed, help="sensor noise seed (default 0)")
    pace = parser.add_argument_group("pacing")
    pace.add_argument(
        "--fps",
        type=float,
        default=None,
        help="frame rate (default: 30 for the simulator, a recording's own timestamps; a camera its own)",
    )
    pace.add_argument(
        "--pace",
        choices=PACES,
        default=d.pace,
        help="realtime (default), or max: as fast as every frame is processed (the next "
        "frame when the previous one's pose is back)",
    )
    pace.add_argument(
        "--loop",
        action=argparse.BooleanOptionalAction,
        default=d.loop,
        help="a recording or the simulator: start again after the last frame (default on)",
    )
    pace.add_argument(
        "--pose-timeout",
        type=float,
        default=d.pose_timeout_s,
        metavar="S",
        help=f"max: go on without the pose after S seconds (default {d.pose_timeout_s:g})",
    )
    pace.add_argument(
        "--wait-for",
        nargs="+",
        choices=PIPELINE,
        default=[],
        metavar="SERVICE",
        help=f"before the first frame, wait for these services ({', '.join(PIPELINE)})",
    )
    pace.add_argument(
        "--wait-timeout",
        type=float,
        default=d.wait_timeout_s,
        metavar="S",
        help=f"give up waiting after S seconds (default {d.wait_timeout_s:g})",
    )


def settings_from(ns: argparse.Namespace, *, data_dir: Path | None = None) -> CaptureSettings:
    options = parse_plugin_options(ns.plugin_option)
    return CaptureSettings(
        node=bus.node_settings(ns),
        source=ns.source,
        background=ns.background,
        stall_timeout_s=ns.stall_timeout,
        motion=ns.motion,
        camera=ns.camera,
        actor=ns.actor,
        seconds=ns.seconds,
        seed=ns.seed,
        recording=ns.recording,
        plugin=ns.plugin,
        plugin_options=options,
        fps=ns.fps,
        pace=ns.pace,
        loop=ns.loop,
        pose_timeout_s=ns.pose_timeout,
        wait_for=tuple(ns.wait_for),
        wait_timeout_s=ns.wait_timeout,
        data_dir=data_dir,
    )


def main(settings: CaptureSettings) -> int:
    """Run the capture service until stopped or, without looping, until the source ends."""
    if not bus.await_promotion():  # a standby opens its source (a camera: one process at a time) once promoted
        return 0
    source = settings.make_source()
    return bus.run_node(lambda session: CaptureNode(session, settings, source), settings.node.bus)
