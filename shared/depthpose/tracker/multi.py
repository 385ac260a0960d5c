"""Several people in front of one camera: ids kept over the frames, a tracker for each of the
nearest (issue "Several people"; the paper tracks one).

Each frame, :func:`depthpose.tracker.people.segment_people` finds the people; each is matched to
the person of the frames before whose place on the floor, carried forward at the speed it had, is
nearest (at most :attr:`MultiParams.match_m` away; the pairs nearest first). A person matched
keeps their id; one not matched is new and gets the next id (ids are never reused); a person not
seen is kept for :attr:`MultiParams.keep_unseen_s` (hidden behind another, or gone for a moment)
and is then lost.  Up to ``max_people`` of those seen are tracked, the nearest first (as the
Kinect SDK tracked 2 of the 6 it saw); a person keeps their tracker while tracked, so that their
pose and their body's shape carry over the frames; the others are reported as detected.
Events: ``appeared``, ``tracked``, ``untracked`` (still seen), ``lost``, in that order per frame.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TypeVar

import numpy as np

from depthpose.body import BodyModel
from depthpose.camera import Intrinsics
from depthpose.tracker.database import PoseDatabase
from depthpose.tracker.floor import Floor, estimate_floor
from depthpose.tracker.people import PeopleParams, Person, person_readings, segment_people
from depthpose.tracker.tracker import PoseEstimate, Tracker, TrackerParams

#: The event kinds, in the order they are reported within a frame.
EVENTS = ("appeared", "tracked", "untracked", "lost")
#: The most people tracked at once (the Kinect SDK: 2 of 6 seen; NiTE: any).
MAX_PEOPLE = 6


@dataclass(frozen=True, slots=True)
class MultiParams:
    """How people are followed over the frames."""

    max_people: int = 2
    #: A person is the same as one of the frame before when their places on the floor (the one
    #: before's carried forward at its speed) lie this close (metres).
    match_m: float = 0.6
    #: A person not seen for this long is lost (seconds): one hidden behind another while they
    #: cross, or stepping out of view for a moment, keeps their id.
    keep_unseen_s: float = 1.5
    people: PeopleParams = PeopleParams()

    def __post_init__(self) -> None:
        if isinstance(self.max_people, bool) or not 1 <= int(self.max_people) <= MAX_PEOPLE:
            raise ValueError(f"`max_people` must be 1-{MAX_PEOPLE}, got {self.max_people!r}")


@dataclass
class _Track:
    id: int
    place: np.ndarray  # (3,) where the person stands (their centroid), camera frame
    velocity: np.ndarray  # (3,) metres per second
    seen_at: float
    tracked: bool = False


@dataclass(frozen=True)
class SeenPerson:
    """One person of a frame as :class:`PeopleTracker` follows them."""

    id: int
    person: Person | None  # None: not seen in this frame (kept: hidden, or away for a moment)
    tracked: bool  # one of the ``max_people`` followed by a tracker
    place: np.ndarray  # (3,) where they stand (their centroid; hidden: where last seen), camera frame

    @property
    def state(self) -> str:
        """``hidden`` (not seen in this frame), ``tracked`` or ``detected`` (seen, not tracked)."""
        return "hidden" if self.person is None else "tracked" if self.tracked else "detected"


@dataclass(frozen=True)
class PeopleFrame:
    """The people of one frame: those seen nearest first, then those hidden; and the events."""

    people: list[SeenPerson]
    events: list[tuple[str, int]] = field(default_factory=list)  # (kind of EVENTS, id)

    @property
    def tracked(self) -> list[SeenPerson]:
        """The people seen and tracked in this frame, nearest first."""
        return [p for p in self.people if p.tracked and p.person is not None]

    def readings_of(self, depth_mm: np.ndarray, seen: SeenPerson) -> np.ndarray:
        """The frame's readings for the tracker of ``seen``: everyone else seen taken away
        (:func:`depthpose.tracker.people.person_readings`)."""
        visible = [p for p in self.people if p.person is not None]
        return person_readings(depth_mm, [p.person for p in visible if p.person is not None], visible.index(seen))


class PeopleTracker:
    """Who is in view, with ids kept over the frames, and who of them is tracked (module
    docstring): the part of :class:`MultiTracker` that the features service runs."""

    def __init__(self, params: MultiParams = MultiParams()) -> None:
        self.params = params
        self._tracks: dict[int, _Track] = {}
        self._next_id = 1
        self._floor: tuple[np.ndarray | None, Floor | None] | None = None  # (its background, the floor)

    def reset(self) -> None:
        """Forget everyone (a new sequence); ids start over."""
        self._tracks.clear()
        self._next_id = 1
        self._floor = None

    def update(
        self, depth_mm: np.ndarray, intrinsics: Intrinsics, background_mm: np.ndarray | None = None, *, t: float
    ) -> PeopleFrame:
        """The people of one frame at time ``t`` (seconds) and their events."""
        floor = self._floor_of(background_mm, depth_mm, intrinsics)
        found = segment_people(
            depth_mm, intrinsics, floor=floor, background_mm=background_mm, params=self.params.people
        )
        events: list[tuple[str, int]] = []
        matched = self._match(found, t)
        seen: list[tuple[_Track, Person]] = []
        for k, person in enumerate(found):
            track = matched.get(k)
            if track is None:
                track = _Track(self._next_id, person.centroid, np.zeros(3), t)
                self._tracks[track.id] = track
                self._next_id += 1
                events.append(("appeared", track.id))
            else:
                dt = t - track.seen_at
                if dt > 0:
                    track.velocity = 0.5 * track.velocity + 0.5 * (person.centroid - track.place) / dt
                track.place, track.seen_at = person.centroid, t
            seen.append((track, person))
        # The nearest seen are tracked; a person hidden for a moment stays tracked.
        wanted = {track.id for track, _ in seen[: self.params.max_people]}
        for track, _ in seen:
            if track.id in wanted and not track.tracked:
                track.tracked = True
                events.append(("tracked", track.id))
            elif track.id not in wanted and track.tracked:
                track.tracked = False
                events.append(("untracked", track.id))
        people = [SeenPerson(track.id, person, track.tracked, track.place) for track, person in seen]
        seen_ids = {track.id for track, _ in seen}
        for track in list(self._tracks.values()):
            if track.id in seen_ids:
                continue
            if t - track.seen_at > self.params.keep_unseen_s:
                del self._tracks[track.id]
                events.append(("lost", track.id))
            else:
                people.append(SeenPerson(track.id, None, track.tracked, track.place))
        events.sort(key=lambda e: EVENTS.index(e[0]))
        return PeopleFrame(people, events)

    def _floor_of(self, background_mm: np.ndarray | None, depth_mm: np.ndarray, intrinsics: Intrinsics) -> Floor | None:
        """The floor, from the background (once per background) or without one from the first
        frame; None when none is in view."""
        if self._floor is not None and self._floor[0] is background_mm:
            return self._floor[1]
        try:
            floor: Floor | None = estimate_floor(depth_mm if background_mm is None else background_mm, intrinsics)
        except ValueError:
            floor = None
        self._floor = (background_mm, floor)
        return floor

    def _match(self, found: list[Person], t: float) -> dict[int, _Track]:
        """Detections matched to the tracks so far: the pairs nearest first, within ``match_m``."""
        tracks = list(self._tracks.values())
        pairs = []
        for k, person in enumerate(found):
            for track in tracks:
                expected = track.place + track.velocity * min(t - track.seen_at, self.params.keep_unseen_s)
                offset = person.centroid - expected
                distance = float(np.hypot(offset[0], offset[2]))  # on the floor (camera X and Z)
                if distance <= self.params.match_m:
                    pairs.append((distance, k, track.id))
        matched: dict[int, _Track] = {}
        used: set[int] = set()
        for _, k, track_id in sorted(pairs):
            if k not in matched and track_id not in used:
                matched[k] = self._tracks[track_id]
                used.add(track_id)
        return matched


@dataclass(frozen=True)
class PersonResult:
    """One person in one frame."""

    id: int
    person: Person | None  # None: not seen in this frame (kept, hidden or away for a moment)
    estimate: PoseEstimate | None  # their pose when tracked and seen


@dataclass(frozen=True)
class MultiFrame:
    """The people of one frame, nearest first (those seen), and what happened."""

    people: list[PersonResult]
    in_view: PeopleFrame  # who is in view, as the PeopleTracker followed them

    @property
    def events(self) -> list[tuple[str, int]]:
        """(kind of EVENTS, id) of the frame, in that order."""
        return self.in_view.events

    @property
    def tracked(self) -> list[PersonResult]:
        return [p for p in self.people if p.estimate is not None]


class MultiTracker:
    """Several people of one camera (module docstring): a :class:`PeopleTracker`, and one
    :class:`Tracker` per tracked person, kept while they are tracked (hidden for a moment too)."""

    def __init__(
        self,
        body: BodyModel,
        database: PoseDatabase | None,
        *,
        params: MultiParams = MultiParams(),
        tracker_params: TrackerParams = TrackerParams(),
        mode: str = "hybrid",
    ) -> None:
        self.body, self.database, self.params = body, database, params
        self.tracker_params, self.mode = tracker_params, mode
        self.people = PeopleTracker(params)
        self._trackers: dict[int, Tracker] = {}

    def reset(self) -> None:
        """Forget everyone (a new sequence); ids start over."""
        self.people.reset()
        self._trackers.clear()

    def track(
        self, depth_mm: np.ndarray, intrinsics: Intrinsics, background_mm: np.ndarray | None = None, *, t: float
    ) -> MultiFrame:
        """The people of one frame at time ``t`` (seconds) and their events."""
        frame = self.people.update(depth_mm, intrinsics, background_mm, t=t)
        follow_trackers(
            self._trackers, frame, lambda: Tracker(self.body, self.database, mode=self.mode, params=self.tracker_params)
        )
        results = []
        for seen in frame.people:
            estimate = None
            if seen.tracked and seen.person is not None:
                readings = frame.readings_of(depth_mm, seen)
                estimate = self._trackers[seen.id].track(readings, intrinsics, background_mm)
            results.append(PersonResult(seen.id, seen.person, estimate))
        return MultiFrame(results, frame)


T = TypeVar("T")


def follow_trackers(state: dict[int, T], frame: PeopleFrame, new: Callable[[], T]) -> None:
    """Per-person state (a tracker, a features extractor, ...) kept in step with ``frame``: made
    for each person tracked, dropped for those no longer tracked or lost."""
    tracked = {p.id for p in frame.people if p.tracked}
    for person_id in [k for k in state if k not in tracked]:
        del state[person_id]
    for person_id in tracked:
        if person_id not in state:
            state[person_id] = new()
