"""The features service: frames in, features out (paper Sect. 2 and 3.2), for each person.

Subscribes ``depthpose/<camera>/frame`` (newest frame wins; the dropped ones are counted),
finds the people in each (:class:`depthpose.tracker.multi.PeopleTracker`: ids kept over the
frames, the ``max_people`` nearest tracked) and runs a
:class:`depthpose.tracker.tracker.FeatureExtractor` of each tracked person on their readings:
preparation, the viewing direction and the geodesic extrema.  Publishes one
``depthpose/<camera>/features`` message per frame with the people and each tracked one's features.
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
from depthpose.messages import BackgroundMessage, FeaturesMessage, FrameMessage, MessageError, decode, encode
from depthpose.services import KERNELS_FIRST_RUN
from depthpose.services.kernels import compiling, warm_up_features
from depthpose.tracker.multi import MAX_PEOPLE, MultiParams, PeopleTracker, follow_trackers
from depthpose.tracker.preprocess import PrepParams
from depthpose.tracker.tracker import FeatureExtractor
from depthpose.tracker.wire import people_to_wire, person_features_to_wire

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
    #: How many of the people in view are tracked, the nearest first (the others are detected).
    max_people: int = MultiParams().max_people

    def __post_init__(self) -> None:
        if self.downsample is not None and self.downsample < 1:
            raise ValueError(f"`downsample` must be >= 1, got {self.downsample}")
        MultiParams(max_people=self.max_people)  # checks it


class FeaturesNode(bus.ServiceNode):
    service = NAME
    warmup = f"the first frame runs the point-cloud and geodesic-extrema kernels ({KERNELS_FIRST_RUN})"
    busy = staticmethod(compiling)  # a first person's kernels may compile long after the first output

    def __init__(self, session: zenoh.Session, settings: FeaturesSettings) -> None:
        super().__init__(session, settings.node)
        self.downsample = settings.downsample
        self.people = PeopleTracker(MultiParams(max_people=settings.max_people))
        self._frames = self.inbox(bus.frame_key(self.camera), "frame", capacity=bus.ORDERED_INBOX)
        self._backgrounds = self.inbox(bus.background_key(self.camera), "background")
        self._features_pub = self.publisher(bus.features_key(self.camera))
        self._extractors: dict[int, FeatureExtractor] = {}  # person id -> their extractor
        self._background: BackgroundMessage | None = None
        #: background id -> when (monotonic s) capture last did not serve it (the negative cache)
        self._unserved: dict[int, float] = {}
        self._stream: int | None = None

    def step(self, timeout: float) -> None:
        frame = self.take_newest(self._frames, FrameMessage, "frame", timeout)
        if frame is None:
            return
        usable, background = self._background_for(frame)
        if not usable:
            return
        if frame.stream != self._stream:
            self.people.reset()
            self._extractors.clear()
            self._stream = frame.stream
        factor = self.downsample or default_downsample(frame.intrinsics.width)
        prep = PrepParams(downsample=factor)
        prep.check_image(frame.depth.shape)  # at once, not when a person first comes into view
        t = time.perf_counter()
        in_view = self.people.update(frame.depth, frame.intrinsics, background, t=frame.t_capture_ns / 1e9)
        segment_ms = (time.perf_counter() - t) * 1e3
        follow_trackers(self._extractors, in_view, lambda: FeatureExtractor(prep))
        tracked = []
        for seen in in_view.tracked:
            readings = in_view.readings_of(frame.depth, seen)
            features = self._extractors[seen.id].extract(readings, frame.intrinsics, background)
            tracked.append(person_features_to_wire(seen.id, features))
        self.timings.add("features", (time.perf_counter() - t) * 1e3)
        self.timings.add("segment", segment_ms)
        people, events = people_to_wire(in_view)
        message = FeaturesMessage(
            camera=self.camera,
            stream=frame.stream,
            seq=frame.seq,
            t_capture_ns=frame.t_capture_ns,
            tracked=tuple(tracked),
            people=people,
            events=events,
            timings_ms={"segment": segment_ms},
        )
        self._features_pub.put(encode(message))
        self.counters.add("published")
        self.counters.add("people_seen", sum(p.state != "hidden" for p in people))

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
    parser.add_argument(
        "--max-people",
        type=int,
        default=MultiParams().max_people,
        metavar="N",
        help=f"track the N nearest people in view, 1-{MAX_PEOPLE} (default {MultiParams().max_people}); "
        "the others are listed as detected",
    )


def settings_from(ns: argparse.Namespace, *, data_dir: Path | None = None) -> FeaturesSettings:
    return FeaturesSettings(node=bus.node_settings(ns), downsample=ns.downsample, max_people=ns.max_people)


def main(settings: FeaturesSettings) -> int:
    """Run the features service until stopped."""
    return bus.run_node(lambda session: FeaturesNode(session, settings), settings.node.bus, warm_up=warm_up_features)
