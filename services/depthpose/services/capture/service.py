"""The capture service: depth frames from a source onto ``depthpose/<camera>/frame``.

Each frame carries the camera id, the stream id (new at every start), a sequence number,
the capture time, the intrinsics and the uint16 depth.  The source's background model is
published once on ``depthpose/<camera>/background`` and served there on request
(queryable); frames name it by ``background_id``.

Pacing (``--pace``): ``realtime`` publishes each frame at its due time (the recording's
timestamps or ``--fps``); stages that cannot keep up drop stale frames.  ``max`` goes as
fast as the pipeline processes every frame: the next frame goes out when the pose of the
previous one has come back (one frame in flight), or after ``--pose-timeout`` (counted).
That is the data flow of the in-process tracker, frame by frame, for comparisons with it.
(More frames in flight would not help: sent together they reach the features stage
together, and its newest-wins input drops all but one.)
"""

from __future__ import annotations

import argparse
import logging
import os
import time
import zlib
from dataclasses import dataclass, field
from pathlib import Path

import zenoh

from depthpose import bus
from depthpose.camera import CAMERA_PRESETS
from depthpose.messages import BackgroundMessage, FrameMessage, PoseMessage, encode
from depthpose.services.capture.sources import (
    FrameSource,
    RecordingSource,
    SourceFrame,
    plugin_source,
    simulated_source,
)

log = logging.getLogger(__name__)

NAME = "capture"
PACES: tuple[str, ...] = ("realtime", "max")
#: Services capture can wait for before its first frame (their liveliness tokens).
PIPELINE: tuple[str, ...] = ("features", "lookup", "fusion")
#: A realtime frame this late (seconds) restarts the schedule instead of a burst to catch up.
MAX_LATENESS_S = 0.1


@dataclass(frozen=True)
class CaptureSettings:
    """Options of the capture service (flags of the same names)."""

    node: bus.NodeSettings = bus.NodeSettings()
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
    data_dir: Path | None = None

    def __post_init__(self) -> None:
        if self.pace not in PACES:
            raise ValueError(f"`pace` must be one of {', '.join(PACES)}, got {self.pace!r}")
        if self.recording is not None and self.plugin is not None:
            raise ValueError("give a recording or a plug-in, not both")
        if self.camera not in CAMERA_PRESETS:
            raise ValueError(f"`camera` must be one of {', '.join(CAMERA_PRESETS)}, got {self.camera!r}")
        unknown = set(self.wait_for) - set(PIPELINE)
        if unknown:
            raise ValueError(f"`wait_for` takes {', '.join(PIPELINE)}, got {', '.join(sorted(unknown))}")

    def make_source(self) -> FrameSource:
        if self.plugin is not None:
            return plugin_source(self.plugin, self.plugin_options)
        if self.recording is not None:
            return RecordingSource.from_file(self.recording, fps=self.fps, loop=self.loop)
        return simulated_source(
            self.motion,
            camera=self.camera,
            actor=self.actor,
            fps=self.fps or 30.0,
            seconds=self.seconds,
            seed=self.seed,
            loop=self.loop,
            data_dir=self.data_dir,
        )


def background_id(background) -> int:
    """A non-zero id of a background frame's content (CRC-32 of shape and bytes)."""
    return zlib.crc32(repr(background.shape).encode() + background.tobytes()) or 1


class CaptureNode(bus.ServiceNode):
    """Publishes the frames of a source (see the module docstring for the pacing)."""

    service = NAME

    def __init__(self, session: zenoh.Session, settings: CaptureSettings, source: FrameSource) -> None:
        super().__init__(session, settings.node)
        self.options = settings
        self.source = source
        self.stream = int.from_bytes(os.urandom(4), "little") | 1
        self.seq = 0
        self._frames = iter(source.frames())
        self._frame_pub = self.publisher(bus.frame_key(self.camera))
        self._background = None
        if source.background is not None:
            self._background = BackgroundMessage(
                camera=self.camera,
                background_id=background_id(source.background),
                intrinsics=source.intrinsics,
                depth=source.background,
            )
            self._background_payload = encode(self._background)
            self._background_pub = self.publisher(bus.background_key(self.camera))
            self.declare(session.declare_queryable(bus.background_key(self.camera), self._serve_background))
        self._poses = self.inbox(bus.pose_key(self.camera), "pose") if settings.pace == "max" else None
        self._awaiting: tuple[int, float] | None = None  # max: (seq, deadline) of the frame in flight
        self._start: float | None = None  # monotonic time of the stream's start
        self._next: SourceFrame | None = None  # the frame waiting for its due time

    def _serve_background(self, query: zenoh.Query) -> None:
        query.reply(bus.background_key(self.camera), self._background_payload)

    def run(self) -> int:
        if self.options.wait_for and not self._wait_for_pipeline():
            return 1
        if self._background is not None:
            self._background_pub.put(self._background_payload)
        return super().run()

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
            self._next = next(self._frames, None)
            if self._next is None:
                log.info("capture[%s]: the source ended after %d frames", self.camera, self.seq)
                self.stop()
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
        """Whether the pose of the frame in flight came back (or its time is up)."""
        assert self._awaiting is not None and self._poses is not None  # a frame is in flight
        seq, deadline = self._awaiting
        payload = self._poses.take(min(timeout, max(0.0, deadline - time.monotonic())))
        if payload is not None:
            pose = self.decode(payload, PoseMessage, "pose")
            if pose is not None and pose.stream == self.stream and pose.seq >= seq:
                self._awaiting = None
                return True
        if time.monotonic() >= deadline:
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
        self.source.close()


def add_options(parser: argparse.ArgumentParser) -> None:
    bus.add_node_options(parser)
    d = CaptureSettings()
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
    src = parser.add_argument_group("other sources")
    src.add_argument(
        "--recording", type=Path, default=None, metavar="REC.npz", help="stream a recording file instead of simulating"
    )
    src.add_argument(
        "--plugin",
        default=None,
        metavar="MODULE:FACTORY",
        help="a real camera: FACTORY(options) returns a FrameSource (see sources.py)",
    )
    src.add_argument(
        "--plugin-option", nargs="+", default=[], metavar="KEY=VALUE", help="options passed to the plug-in factory"
    )
    pace = parser.add_argument_group("pacing")
    pace.add_argument(
        "--fps",
        type=float,
        default=None,
        help="frame rate (default: 30 for the simulator, a recording's own timestamps)",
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
        help="start again after the last frame (default on)",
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
    options = {}
    for item in ns.plugin_option:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise ValueError(f"`--plugin-option` takes KEY=VALUE, got {item!r}")
        options[key] = value
    return CaptureSettings(
        node=bus.node_settings(ns),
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
    source = settings.make_source()
    return bus.run_node(lambda session: CaptureNode(session, settings, source), settings.node.bus)
