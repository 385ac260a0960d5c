"""The lookup service: the database hypothesis of each tracked person (paper Sect. 3.3).

Holds the pose database and runs :class:`depthpose.tracker.tracker.DatabaseLookup` on each
tracked person's features of ``depthpose/<camera>/features`` (newest wins), publishing the
chosen database poses on ``depthpose/<camera>/hypothesis``.  It follows each person's final
poses on ``depthpose/<camera>/pose``: the pose fusion carried out of the previous frame feeds the
permutation rule and the temporal term, as in the in-process tracker.  A pose older than
``follow_max_age`` frames, or of another stream, is not followed (the lookup then works as
on a first frame).
"""

from __future__ import annotations

import argparse
import logging
import time
from dataclasses import dataclass
from pathlib import Path

import zenoh

from depthpose import bus
from depthpose.body import MESHES, BodyModel
from depthpose.messages import (
    MAX_TRACKED_PEOPLE,
    NO_PERSON,
    FeaturesMessage,
    HypothesisMessage,
    PersonFeatures,
    PersonHypothesis,
    PoseMessage,
    encode,
)
from depthpose.services import KERNELS_FIRST_RUN
from depthpose.services.kernels import compiling, warm_up_lookup
from depthpose.tracker.database import PoseDatabase
from depthpose.tracker.localopt import Pose
from depthpose.tracker.tracker import DatabaseLookup, TrackerParams
from depthpose.tracker.wire import person_features_from_wire, pose_from_wire, pose_to_wire

log = logging.getLogger(__name__)

NAME = "lookup"


@dataclass(frozen=True)
class LookupSettings:
    """Options of the lookup service."""

    node: bus.NodeSettings = bus.NodeSettings()
    db: Path | None = None  # None: the default database (built on first use)
    mesh: str = "male1591"  # the tracking body model
    #: The previous final pose is followed when it is at most this many frames older than the
    #: frame looked up (1: only the frame just before, as in process; the pipeline runs a frame
    #: or two ahead of fusion when frames come fast).
    follow_max_age: int = 3
    data_dir: Path | None = None

    def __post_init__(self) -> None:
        if self.follow_max_age < 1:
            raise ValueError(f"`follow_max_age` must be >= 1, got {self.follow_max_age}")
        if self.mesh not in MESHES:
            raise ValueError(f"`mesh` must be one of {', '.join(MESHES)}, got {self.mesh!r}")


class LookupNode(bus.ServiceNode):
    service = NAME
    outputs = ("published", "no_person")  # features without a person are answered by nothing
    warmup = f"the first person runs the database lookup kernels ({KERNELS_FIRST_RUN})"
    busy = staticmethod(compiling)  # a first person's kernels may compile long after the first output

    def __init__(
        self,
        session: zenoh.Session,
        settings: LookupSettings,
        body: BodyModel,
        database: PoseDatabase,
        params: TrackerParams = TrackerParams(),
    ) -> None:
        super().__init__(session, settings.node)
        self.follow_max_age = settings.follow_max_age
        self.lookup = DatabaseLookup(body, database, params)
        self._features = self.inbox(bus.features_key(self.camera), "features", capacity=bus.ORDERED_INBOX)
        # The final pose of a frame comes after this node's hypothesis of it: no output is owed.
        # One per tracked person a frame: room for a frame's poses, so none is lost to another's.
        self._poses = self.inbox(bus.pose_key(self.camera), "pose", capacity=2 * MAX_TRACKED_PEOPLE, watched=False)
        self._hypothesis_pub = self.publisher(bus.hypothesis_key(self.camera))
        self._last_poses: dict[int, PoseMessage] = {}  # person id -> their newest final pose

    def step(self, timeout: float) -> None:
        message = self.take_newest(self._features, FeaturesMessage, "features", timeout)
        self._follow()
        if message is None:
            return
        if not message.has_person:
            self.counters.add("no_person")
            return
        listed = {p.id for p in message.people}
        self._last_poses = {k: v for k, v in self._last_poses.items() if k in listed}  # the lost are gone
        t = time.perf_counter()
        hypotheses = tuple(self._hypothesis(message, person) for person in message.tracked if person.has_person)
        lookup_ms = (time.perf_counter() - t) * 1e3
        self.timings.add("lookup", lookup_ms)
        self._hypothesis_pub.put(
            encode(
                HypothesisMessage(
                    camera=self.camera,
                    stream=message.stream,
                    seq=message.seq,
                    t_capture_ns=message.t_capture_ns,
                    hypotheses=hypotheses,
                    lookup_ms=lookup_ms,
                )
            )
        )
        self.counters.add("published")

    def _hypothesis(self, message: FeaturesMessage, person: PersonFeatures) -> PersonHypothesis:
        """The database hypothesis of one tracked person, following their previous final pose."""
        previous, previous_seq = self._previous_for(message, person.person)
        last = self._last_poses.get(person.person)
        bone_scales = None if last is None else last.bone_scales
        features = person_features_from_wire(person)
        if previous is not None and features.to_camera is not None:
            previous = previous.turned(features.to_camera.T)  # the published pose into the level frame
        pose = self.lookup.hypothesis(features, previous, bone_scales)
        return PersonHypothesis(person=person.person, pose=pose_to_wire(pose), previous_seq=previous_seq)

    def _follow(self) -> None:
        """Keep each person's newest final pose received."""
        for payload in self._poses.take_all():
            pose = self.decode(payload, PoseMessage, "pose")
            if pose is not None and pose.person != NO_PERSON:
                self._last_poses[pose.person] = pose

    def _previous_for(self, message: FeaturesMessage, person: int) -> tuple[Pose | None, int]:
        """The person's carried pose of a recent earlier frame of the same stream, and its seq (-1: none)."""
        last = self._last_poses.get(person)
        if (
            last is None
            or last.stream != message.stream
            or not message.seq - self.follow_max_age <= last.seq < message.seq
        ):
            if last is not None and last.stream == message.stream:
                self.counters.add("previous_too_old")
            return None, -1
        if last.carried_pose is None:
            return None, -1
        return pose_from_wire(last.carried_pose), last.seq


def add_options(parser: argparse.ArgumentParser) -> None:
    bus.add_node_options(parser)
    d = LookupSettings()
    parser.add_argument(
        "--db",
        type=Path,
        default=None,
        metavar="DB",
        help="pose database (default: the default database, built on first use)",
    )
    parser.add_argument("--mesh", default=d.mesh, choices=MESHES, help=f"tracking body model (default {d.mesh})")
    parser.add_argument(
        "--follow-max-age",
        type=int,
        default=d.follow_max_age,
        metavar="N",
        help=f"follow a final pose at most N frames old (default {d.follow_max_age})",
    )


def settings_from(ns: argparse.Namespace, *, data_dir: Path | None = None) -> LookupSettings:
    return LookupSettings(
        node=bus.node_settings(ns), db=ns.db, mesh=ns.mesh, follow_max_age=ns.follow_max_age, data_dir=data_dir
    )


def load_database(path: Path | None, body: BodyModel, data_dir: Path | None) -> PoseDatabase:
    """The database at ``path``, or the default one of ``body`` (built and cached when missing)."""
    from depthpose.tracker.database_build import load_or_build_default_database

    if path is not None:
        return PoseDatabase.load(path)
    return load_or_build_default_database(body, data_dir=data_dir)


def main(settings: LookupSettings) -> int:
    """Run the lookup service until stopped."""
    from depthpose.body import load_body_model

    body = load_body_model(settings.data_dir, settings.mesh)
    database = load_database(settings.db, body, settings.data_dir)
    log.info("lookup[%s]: %d database poses", settings.node.camera, len(database))
    return bus.run_node(
        lambda session: LookupNode(session, settings, body, database),
        settings.node.bus,
        warm_up=lambda: warm_up_lookup(body, database),
    )
