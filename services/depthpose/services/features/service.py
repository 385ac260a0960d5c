"""The features service: frames in, features out (paper Sect. 2 and 3.2).

Subscribes ``depthpose/<camera>/frame`` (newest frame wins; the dropped ones are counted)
and runs :class:`depthpose.tracker.tracker.FeatureExtractor` on each: preparation, the
viewing direction and the geodesic extrema.  Publishes ``depthpose/<camera>/features``.
The background model a frame names is taken from ``depthpose/<camera>/background`` (the
publication, or a query when it was missed).  A new stream resets the viewing-direction
smoother, as :meth:`Tracker.reset` does.
"""

from __future__ import annotations

import argparse
import logging
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import zenoh

from depthpose import bus
from depthpose.messages import BackgroundMessage, FrameMessage, MessageError, decode, encode
from depthpose.services import KERNELS_FIRST_RUN
from depthpose.services.kernels import compiling, warm_up_features
from depthpose.tracker.preprocess import PrepParams
from depthpose.tracker.tracker import FeatureExtractor
from depthpose.tracker.wire import features_to_message

log = logging.getLogger(__name__)

NAME = "features"
#: How long to wait for the answer when asking capture for a background model (seconds).
BACKGROUND_QUERY_TIMEOUT_S = 2.0
#: A background that capture did not serve when asked is not asked for again for this long
#: (seconds): the frames that name it meanwhile are dropped at once, not each after a query.
BACKGROUND_RETRY_S = 5.0


def default_downsample(width: int) -> int:
    """The preparation's block size for an image width: 2 above 320 pixels, else 1 (as ``depthpose track``)."""
    return 2 if width > 320 else 1


@dataclass(frozen=True)
class FeaturesSettings:
    """Options of the features service."""

    node: bus.NodeSettings = bus.NodeSettings()
    downsample: int | None = None  # None: default_downsample of the frame width

    def __post_init__(self) -> None:
        if self.downsample is not None and self.downsample < 1:
            raise ValueError(f"`downsample` must be >= 1, got {self.downsample}")


class FeaturesNode(bus.ServiceNode):
    service = NAME
    warmup = f"the first frame runs the point-cloud and geodesic-extrema kernels ({KERNELS_FIRST_RUN})"
    busy = staticmethod(compiling)  # a first person's kernels may compile long after the first output

    def __init__(self, session: zenoh.Session, settings: FeaturesSettings) -> None:
        super().__init__(session, settings.node)
        self.downsample = settings.downsample
        self._frames = self.inbox(bus.frame_key(self.camera), "frame", capacity=bus.ORDERED_INBOX)
        self._backgrounds = self.inbox(bus.background_key(self.camera), "background")
        self._features_pub = self.publisher(bus.features_key(self.camera))
        self._extractors: dict[int, FeatureExtractor] = {}
        self._background: BackgroundMessage | None = None
        #: background id -> when (monotonic s) capture last did not serve it (the negative cache)
        self._unserved: dict[int, float] = {}
        self._stream: int | None = None

    def _extractor(self, width: int) -> FeatureExtractor:
        factor = self.downsample or default_downsample(width)
        if factor not in self._extractors:
            self._extractors[factor] = FeatureExtractor(PrepParams(downsample=factor))
        return self._extractors[factor]

    def step(self, timeout: float) -> None:
        frame = self.take_newest(self._frames, FrameMessage, "frame", timeout)
        if frame is None:
            return
        usable, background = self._background_for(frame)
        if not usable:
            return
        extractor = self._extractor(frame.intrinsics.width)
        if frame.stream != self._stream:
            for e in self._extractors.values():
                e.reset()
            self._stream = frame.stream
        t = time.perf_counter()
        features = extractor.extract(frame.depth, frame.intrinsics, background)
        self.timings.add("features", (time.perf_counter() - t) * 1e3)
        self._features_pub.put(
            encode(
                features_to_message(
                    features, camera=self.camera, stream=frame.stream, seq=frame.seq, t_capture_ns=frame.t_capture_ns
                )
            )
        )
        self.counters.add("published")

    def _background_for(self, frame: FrameMessage) -> tuple[bool, np.ndarray | None]:
        """(usable, background depth): the background the frame names (None: it names none);
        not usable when capture does not serve it or it does not fit the frame."""
        if frame.background_id == 0:
            return True, None
        for payload in self._backgrounds.take_all():
            message = self.decode(payload, BackgroundMessage, "background")
            held = self._background
            if message is not None and (held is None or message.background_id != held.background_id):
                self._background = message  # (the same id is the same content: the one held stays, with its floor)
        wanted = frame.background_id
        if self._background is None or self._background.background_id != wanted:
            now = time.monotonic()
            asked = self._unserved.get(wanted)
            if asked is None or now - asked >= BACKGROUND_RETRY_S:
                found = self._query_background(wanted)
                if found is not None:
                    self._background = found
                    self._unserved.pop(wanted, None)
                else:
                    self._unserved = {k: t for k, t in self._unserved.items() if now - t < BACKGROUND_RETRY_S}
                    self._unserved[wanted] = now
                    log.warning(
                        "features[%s]: frame %d needs background %d, which capture does not serve; its frames "
                        "are dropped (asked again in %g s)",
                        self.camera,
                        frame.seq,
                        wanted,
                        BACKGROUND_RETRY_S,
                    )
        if self._background is None or self._background.background_id != wanted:
            self.counters.add("frame_no_background")
            return False, None
        if self._background.depth.shape != frame.depth.shape:
            self.counters.add("frame_rejected")
            self.counters.reject("array")
            log.warning(
                "features[%s]: background %s does not fit frame %s",
                self.camera,
                self._background.depth.shape,
                frame.depth.shape,
            )
            return False, None
        return True, self._background.depth

    def _query_background(self, wanted: int) -> BackgroundMessage | None:
        self.counters.add("background_queries")
        for reply in self.session.get(bus.background_key(self.camera), timeout=BACKGROUND_QUERY_TIMEOUT_S):
            if reply.ok is None:
                continue
            try:
                message = decode(reply.ok.payload.to_bytes(), BackgroundMessage)
            except MessageError as exc:
                log.warning("features[%s]: a background reply was rejected: %s", self.camera, exc)
                continue
            if message.camera == self.camera and message.background_id == wanted:
                return message
        return None


def add_options(parser: argparse.ArgumentParser) -> None:
    bus.add_node_options(parser)
    parser.add_argument(
        "--downsample",
        type=int,
        default=None,
        metavar="K",
        help="work on K x K blocks of pixels (default: 2 for images wider than 320, else 1)",
    )


def settings_from(ns: argparse.Namespace, *, data_dir: Path | None = None) -> FeaturesSettings:
    return FeaturesSettings(node=bus.node_settings(ns), downsample=ns.downsample)


def main(settings: FeaturesSettings) -> int:
    """Run the features service until stopped."""
    return bus.run_node(lambda session: FeaturesNode(session, settings), settings.node.bus, warm_up=warm_up_features)
