"""Running the tracker over a recording, and the joint-error measures (paper Sect. 4)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from depthpose.recording import Recording
from depthpose.skeleton import JOINT_NAMES
from depthpose.tracker.multi import MultiFrame, MultiTracker
from depthpose.tracker.tracker import STAGES, PoseEstimate, Tracker, no_person_estimate


def joint_errors(estimated: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """(..., 20) Euclidean distance of every estimated joint to the true one (metres).

    NaN where either is unknown (no person found, a joint without ground truth).
    """
    estimated = np.asarray(estimated, dtype=np.float64)
    truth = np.asarray(truth, dtype=np.float64)
    if estimated.shape != truth.shape or estimated.shape[-2:] != (len(JOINT_NAMES), 3):
        raise ValueError(f"joints must be (..., 20, 3) of equal shape, got {estimated.shape} and {truth.shape}")
    return np.linalg.norm(estimated - truth, axis=-1)


@dataclass(frozen=True)
class TrackRun:
    """The tracker's estimates for every frame of a recording."""

    estimates: list[PoseEstimate]
    errors: np.ndarray | None  # (T, 20) metres, NaN where no pose; None without ground truth

    @property
    def frame_errors(self) -> np.ndarray:
        """(T,) mean joint error per frame, metres (NaN where no pose)."""
        if self.errors is None:
            raise ValueError("the recording has no ground truth")
        with np.errstate(all="ignore"):
            return np.nanmean(self.errors, axis=1) if self.errors.size else np.zeros(0)

    def stage_medians_ms(self, skip: int = 1) -> dict[str, float]:
        """Median time per stage over the frames (the first ``skip`` frames left out)."""
        rows = self.estimates[skip:] or self.estimates
        return {stage: float(np.median([e.timings_ms[stage] for e in rows])) for stage in STAGES + ("total",)}

    def winner_shares(self) -> dict[str, float]:
        """Share of the frames won by each hypothesis ("none": no person found)."""
        names = [e.winner for e in self.estimates]
        return {w: names.count(w) / len(names) for w in sorted(set(names))}


def track_recording(
    tracker: Tracker, recording: Recording, *, progress: Callable[[int], object] | None = None
) -> TrackRun:
    """Track every frame of ``recording`` in order (the tracker is reset first)."""
    tracker.reset()
    estimates = []
    for frame in recording:
        estimates.append(tracker.track(frame.depth, recording.intrinsics, recording.background))
        if progress is not None:
            progress(frame.index + 1)
    errors = None
    if recording.joints is not None:
        errors = joint_errors(np.stack([e.joints for e in estimates]), recording.joints)
    return TrackRun(estimates=estimates, errors=errors)


def track_people(
    multi: MultiTracker, recording: Recording, *, progress: Callable[[int], object] | None = None
) -> tuple[TrackRun, list[MultiFrame]]:
    """Every frame of ``recording`` through ``multi`` (reset first), as the services follow several
    people: the run of the nearest tracked person of each frame (errors against the recording's
    ``joints`` when it holds one person) and every frame's people."""
    multi.reset()
    frames, estimates = [], []
    for frame in recording:
        found = multi.track(frame.depth, recording.intrinsics, recording.background, t=float(frame.timestamp))
        frames.append(found)
        tracked = found.tracked
        estimates.append(
            tracked[0].estimate if tracked and tracked[0].estimate is not None else no_person_estimate(None)
        )
        if progress is not None:
            progress(frame.index + 1)
    errors = None
    if recording.joints is not None and recording.people_joints is None:
        errors = joint_errors(np.stack([e.joints for e in estimates]), recording.joints)
    return TrackRun(estimates=estimates, errors=errors), frames
