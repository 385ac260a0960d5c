"""The fusion service: the final pose of each tracked person in each frame (paper Sect. 3.1 and 3.4).

Subscribes ``depthpose/<camera>/features`` (newest wins) and
``depthpose/<camera>/hypothesis``; per frame and tracked person it runs
:meth:`depthpose.tracker.tracker.Fusion.fuse` on the person's previous final pose (its own
state, one per person, dropped when they are no longer tracked) and the lookup's database
hypothesis of the same frame and person, and publishes the winner on
``depthpose/<camera>/pose`` (one message per tracked person; one of person 0 without a
tracked person): 20 joints, tracking states, the winner, per-stage timings
and the capture-to-pose latency: the pose's time is taken on capture's clock (this host's plus
the offset :class:`depthpose.bus.ClockOffset` measures), so that the latency does not subtract two
machines' wall clocks.

The hypothesis is waited for up to ``hypothesis_timeout_ms`` while a lookup instance of
this camera is alive (liveliness), not at all otherwise.  Without it the frame goes on
with the local optimisation of the previous pose alone (or, with no previous pose, the
rest pose facing the viewing direction refined against the cloud); the pose says so
(``local_only`` and ``note``).

``--smoothing one-euro`` (default ``off``) smooths the published joint positions with the One Euro
filter (:mod:`depthpose.smoothing`; ``--smoothing-min-cutoff``, ``--smoothing-beta``,
``--smoothing-d-cutoff``) for every client at once. The tracker's own state (the pose carried into
the next frame, the rotations in the message's ``pose`` that the lookup follows) stays raw.
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import time
from dataclasses import dataclass
from pathlib import Path

import zenoh

from depthpose import bus
from depthpose.body import MESHES, BodyModel
from depthpose.messages import (
    NO_PERSON,
    FeaturesMessage,
    HypothesisMessage,
    JointRotations,
    PersonFeatures,
    PoseMessage,
    encode,
)
from depthpose.services import KERNELS_FIRST_RUN
from depthpose.services.kernels import compiling, warm_up_fusion
from depthpose.smoothing import SMOOTHING_METHODS, OneEuroFilter, OneEuroSettings
from depthpose.tracker.localopt import Pose
from depthpose.tracker.tracker import (
    STAGES,
    DatabaseLookup,
    Fusion,
    LocalFit,
    TrackerParams,
    no_person_estimate,
)
from depthpose.tracker.wire import estimate_to_message, person_features_from_wire, pose_from_wire

log = logging.getLogger(__name__)

NAME = "fusion"
#: Hypotheses kept while waiting for the features of their frame.
HYPOTHESIS_BACKLOG = 8
#: While waiting for a hypothesis, how often fusion looks whether the lookup is still alive (s).
ALIVE_CHECK_S = 0.05


@dataclass(frozen=True)
class FusionSettings:
    """Options of the fusion service."""

    node: bus.NodeSettings = bus.NodeSettings()
    mesh: str = "male1591"
    #: How long a frame waits for its database hypothesis while a lookup is alive (ms).  The
    #: lookup takes ~1 ms and runs while fusion works on the previous frame, so it is normally
    #: there already; the wait only covers a lookup slowed by a busy machine.
    hypothesis_timeout_ms: float = 25.0
    data_dir: Path | None = None
    #: Smooth the published joint positions (None: the raw poses, the default).
    smoothing: OneEuroSettings | None = None

    def __post_init__(self) -> None:
        if not self.hypothesis_timeout_ms >= 0:
            raise ValueError(f"`hypothesis_timeout_ms` must be >= 0, got {self.hypothesis_timeout_ms!r}")
        if self.mesh not in MESHES:
            raise ValueError(f"`mesh` must be one of {', '.join(MESHES)}, got {self.mesh!r}")


class FusionNode(bus.ServiceNode):
    service = NAME
    warmup = f"the first frame runs the local optimisation and voting kernels ({KERNELS_FIRST_RUN})"
    busy = staticmethod(compiling)  # a first person's kernels may compile long after the first output

    def __init__(
        self, session: zenoh.Session, settings: FusionSettings, body: BodyModel, params: TrackerParams = TrackerParams()
    ) -> None:
        super().__init__(session, settings.node)
        self.hypothesis_timeout_s = settings.hypothesis_timeout_ms / 1e3
        self.body, self.params, self.smoothing = body, params, settings.smoothing
        self._people: dict[int, _PersonState] = {}  # tracked person id -> their state
        self._rest = DatabaseLookup(body, None, params)  # the start pose without a database
        self._features = self.inbox(bus.features_key(self.camera), "features", capacity=bus.ORDERED_INBOX)
        self._hypotheses = self.inbox(bus.hypothesis_key(self.camera), "hypothesis", capacity=HYPOTHESIS_BACKLOG)
        self._lookups = bus.AliveSet(self, "lookup", self.camera)
        self._capture_clock = bus.ClockOffset(self, "capture")  # capture may run on another host
        self._pose_pub = self.publisher(bus.pose_key(self.camera))
        self._stream: int | None = None
        self._pending: dict[int, HypothesisMessage] = {}  # seq -> hypotheses of the current stream
        self._next_seq = 0  # hypotheses of earlier frames are stale

    def step(self, timeout: float) -> None:
        message = self.take_newest(self._features, FeaturesMessage, "features", timeout)
        if message is None:
            for early in self._hypotheses.take_all():  # validated and counted while idle too
                self._keep(early, self._next_seq)
            return
        if message.stream != self._stream:
            self._stream = message.stream
            self._capture_clock.refresh()  # a new capture, maybe elsewhere
            self._pending.clear()
            self._people.clear()
        self._next_seq = message.seq + 1
        tracked = {p.person for p in message.tracked}
        self._people = {k: v for k, v in self._people.items() if k in tracked}  # no longer tracked: forgotten
        # The local hypotheses need no database pose: fitted while the lookup works (Sect. 3.1).
        local: dict[int, LocalFit] = {}
        for seen in message.tracked:
            state = self._people.get(seen.person)
            if seen.has_person and state is not None and state.previous is not None:
                local[seen.person] = state.fusion.fit_local(person_features_from_wire(seen), state.previous)
        hypotheses: dict[int, JointRotations] = {}
        lookup_ms = wait_ms = 0.0
        missing = ""
        if message.has_person:
            t = time.perf_counter()
            hypothesis, missing = self._hypothesis_for(message)
            wait_ms = (time.perf_counter() - t) * 1e3
            if hypothesis is not None:
                hypotheses = {h.person: h.pose for h in hypothesis.hypotheses}
                lookup_ms = hypothesis.lookup_ms
        for person in message.tracked or (None,):
            prefit = None if person is None else local.get(person.person)
            self._publish(message, person, hypotheses, missing, prefit, lookup_ms=lookup_ms, wait_ms=wait_ms)

    def _publish(
        self,
        message: FeaturesMessage,
        person: PersonFeatures | None,
        hypotheses: dict[int, JointRotations],
        missing: str,
        prefit: LocalFit | None,
        *,
        lookup_ms: float,
        wait_ms: float,
    ) -> None:
        """The pose of one tracked person (None: no one tracked) in this frame, published
        (``prefit``: their local hypothesis, fitted already, with their features)."""
        local_only = False
        person_id = NO_PERSON if person is None else person.person
        if person is None or not person.has_person:
            carry = None
            estimate = no_person_estimate(None if person is None else person_features_from_wire(person))
            state = None if person is None else self._people.get(person_id)
            if state is not None:  # their readings held no body this frame: the next starts afresh
                state.previous = None
                state.fusion.no_person()
        else:
            state = self._people.get(person_id)
            if state is None:  # a person newly tracked
                state = self._people[person_id] = _PersonState(self.body, self.params, self.smoothing)
            features = person_features_from_wire(person) if prefit is None else prefit.features
            database_pose, note = None, ""
            if person_id in hypotheses:
                database_pose = pose_from_wire(hypotheses[person_id])
            else:
                local_only = True
                note = missing or f"no database hypothesis for person {person_id}"
                self.counters.add("local_only")
                if state.previous is None:
                    database_pose = self._rest.hypothesis(features, None)
                    note += "; initialised from the rest pose"
            estimate, carry = state.fusion.fuse(features, state.previous, database_pose, note=note, local=prefit)
            state.previous = carry
        timings = {stage: estimate.timings_ms.get(stage, 0.0) for stage in STAGES}
        timings["lookup"] = lookup_ms
        timings["total"] = sum(timings.values())
        timings["hypothesis_wait"] = wait_ms
        t_pose_ns = time.time_ns() + self._capture_clock.offset_ns  # on capture's clock, as t_capture_ns
        pose = estimate_to_message(
            message,
            estimate,
            person=person_id,
            carried=carry is not None,
            local_only=local_only,
            t_pose_ns=t_pose_ns,
            timings_ms=timings,
        )
        state = self._people.get(person_id)
        if state is not None and state.smoother is not None:
            pose = smoothed(pose, state.smoother)
        self._pose_pub.put(encode(pose))
        self.counters.add("published")
        self.timings.add("latency", pose.latency_ms)
        self.timings.add("fusion", estimate.timings_ms.get("local_opt", 0.0) + estimate.timings_ms.get("voting", 0.0))

    def _hypothesis_for(self, message: FeaturesMessage) -> tuple[HypothesisMessage | None, str]:
        """The lookup's hypothesis of this frame, or None and why it is missing.

        Waits up to the timeout while a lookup instance is alive: a lookup that goes away
        during the wait ends it (checked every :data:`ALIVE_CHECK_S`).
        """
        deadline = time.monotonic() + self.hypothesis_timeout_s
        while True:
            for payload in self._hypotheses.take_all():
                self._keep(payload, message.seq)
            found = self._pending.pop(message.seq, None)
            if found is not None:
                return found, ""
            alive = bool(self._lookups)
            remaining = deadline - time.monotonic()
            if not alive or remaining <= 0:
                break
            waited = self._hypotheses.take(min(remaining, ALIVE_CHECK_S))
            if waited is not None:
                self._keep(waited, message.seq)
        for seq in [s for s in self._pending if s < message.seq]:
            del self._pending[seq]
            self.counters.add("hypothesis_stale")
        if not alive:
            return None, f"no database hypothesis: no lookup service for {self.camera}"
        self.counters.add("hypothesis_late")
        return None, f"no database hypothesis within {self.hypothesis_timeout_s * 1e3:.0f} ms"

    def _keep(self, payload: bytes, seq: int) -> None:
        hypothesis = self.decode(payload, HypothesisMessage, "hypothesis")
        if hypothesis is None or hypothesis.stream != self._stream:
            return
        if hypothesis.seq < seq:
            self.counters.add("hypothesis_stale")
            return
        self._pending[hypothesis.seq] = hypothesis
        while len(self._pending) > HYPOTHESIS_BACKLOG:
            del self._pending[min(self._pending)]


class _PersonState:
    """What fusion carries from frame to frame for one tracked person."""

    def __init__(self, body: BodyModel, params: TrackerParams, smoothing: OneEuroSettings | None) -> None:
        self.fusion = Fusion(body, params)
        self.previous: Pose | None = None
        self.smoother = None if smoothing is None else OneEuroFilter(smoothing)


def smoothed(pose: PoseMessage, smoother: OneEuroFilter) -> PoseMessage:
    """``pose`` with its joint positions through ``smoother`` (on the capture time); a pose
    without a person resets it and goes out as it is."""
    if not pose.has_person:
        smoother.reset()
        return pose
    return dataclasses.replace(pose, joints=smoother(pose.joints, pose.t_capture_ns / 1e9))


def add_options(parser: argparse.ArgumentParser) -> None:
    bus.add_node_options(parser)
    d = FusionSettings()
    e = OneEuroSettings()
    parser.add_argument("--mesh", default=d.mesh, choices=MESHES, help=f"tracking body model (default {d.mesh})")
    parser.add_argument(
        "--hypothesis-timeout-ms",
        type=float,
        default=d.hypothesis_timeout_ms,
        metavar="MS",
        help="wait this long for the database hypothesis while a lookup is alive "
        f"(default {d.hypothesis_timeout_ms:g})",
    )
    parser.add_argument(
        "--smoothing",
        choices=SMOOTHING_METHODS,
        default="off",
        help="smooth the published joint positions: off (default, the raw poses) or one-euro",
    )
    parser.add_argument(
        "--smoothing-min-cutoff", type=float, default=e.min_cutoff, metavar="HZ", help="One Euro: the cutoff at rest"
    )
    parser.add_argument(
        "--smoothing-beta", type=float, default=e.beta, metavar="BETA", help="One Euro: cutoff rise per m/s of speed"
    )
    parser.add_argument(
        "--smoothing-d-cutoff", type=float, default=e.d_cutoff, metavar="HZ", help="One Euro: cutoff of the speed"
    )


def settings_from(ns: argparse.Namespace, *, data_dir: Path | None = None) -> FusionSettings:
    smoothing = None
    if ns.smoothing == "one-euro":
        smoothing = OneEuroSettings(
            min_cutoff=ns.smoothing_min_cutoff, beta=ns.smoothing_beta, d_cutoff=ns.smoothing_d_cutoff
        )
    return FusionSettings(
        node=bus.node_settings(ns),
        mesh=ns.mesh,
        hypothesis_timeout_ms=ns.hypothesis_timeout_ms,
        data_dir=data_dir,
        smoothing=smoothing,
    )


def main(settings: FusionSettings) -> int:
    """Run the fusion service until stopped."""
    from depthpose.body import load_body_model

    body = load_body_model(settings.data_dir, settings.mesh)
    return bus.run_node(
        lambda session: FusionNode(session, settings, body), settings.node.bus, warm_up=lambda: warm_up_fusion(body)
    )
