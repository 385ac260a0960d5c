"""Pose distance and greedy truncated sampling of poses (paper Sect. 2).

The pose database keeps a subset of the normalised mocap poses whose poses are pairwise at
least ``threshold`` apart and cover every input pose within ``threshold``
(:func:`greedy_sample`); pose distance (:func:`pose_distance`) is the average Euclidean
distance of corresponding joints.  :func:`nearest_by_pose_distance` measures how well a
database covers held-out poses.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray

from depthpose._jit import njit
from depthpose.skeleton import N_JOINTS
from depthpose.tracker.normalise import check_joints


def pose_distance(a: NDArray, b: NDArray) -> NDArray[np.float64]:
    """Average Euclidean distance of corresponding joints (paper Sect. 2), metres.

    Parameters
    ----------
    a, b : (..., 20, 3) float
        Broadcastable batches of joint positions.

    Returns
    -------
    distance : (...) float64
    """
    diff = np.asarray(a, dtype=np.float64) - np.asarray(b, dtype=np.float64)
    return np.sqrt(np.sum(diff * diff, axis=-1)).mean(axis=-1)


@njit(cache=True)
def _sample_steps(poses, min_dist, selected, n_selected, nxt, threshold, max_steps):
    """Add up to ``max_steps`` poses to the selection, farthest first.

    Adds ``nxt``, updates every pose's distance to the selection, picks the farthest pose
    as the next one; stops early when that distance is below ``threshold``.
    Returns (n_selected, next index, its distance, done).
    """
    n, n_joints = poses.shape[0], poses.shape[1]
    best_dist = np.inf
    for _ in range(max_steps):
        selected[n_selected] = nxt
        n_selected += 1
        best_dist = -1.0
        best = -1
        for i in range(n):
            acc = 0.0
            for j in range(n_joints):
                dx = poses[i, j, 0] - poses[nxt, j, 0]
                dy = poses[i, j, 1] - poses[nxt, j, 1]
                dz = poses[i, j, 2] - poses[nxt, j, 2]
                acc += np.sqrt(dx * dx + dy * dy + dz * dz)
            d = acc / n_joints
            if d < min_dist[i]:
                min_dist[i] = d
            if min_dist[i] > best_dist:
                best_dist = min_dist[i]
                best = i
        nxt = best
        if best_dist < threshold:
            return n_selected, nxt, best_dist, True
    return n_selected, nxt, best_dist, False


def greedy_sample(
    joints: NDArray,
    *,
    threshold: float,
    start: int = 0,
    progress: Callable[[int, float], None] | None = None,
    chunk: int = 64,
) -> NDArray[np.int64]:
    """Greedy truncated farthest-point sampling of poses (paper Sect. 2).

    Starting from pose ``start``, repeatedly add the pose whose distance to the selected set
    (minimum :func:`pose_distance` to a selected pose) is largest; stop as soon as that
    distance falls below ``threshold``. Afterwards every input pose is within ``threshold``
    of a selected pose and the selected poses are pairwise at least ``threshold`` apart.

    Parameters
    ----------
    joints : (n, 20, 3) float
        Normalised joint positions.
    threshold : float
        Truncation distance, metres (> 0).
    start : int
        The first selected pose.
    progress : callable, optional
        Called as ``progress(n_selected, distance)`` every ``chunk`` additions and at the end;
        ``distance`` is the current largest distance of any pose to the selection.
    chunk : int
        Additions per call of the compiled kernel (between progress reports).

    Returns
    -------
    indices : (m,) int64
        The selected poses in the order they were added.
    """
    poses = np.ascontiguousarray(check_joints(joints, "joints"), dtype=np.float32)
    if poses.ndim != 3 or len(poses) == 0:
        raise ValueError(f"`joints` must be (n, {N_JOINTS}, 3) with n > 0, got {poses.shape}")
    if not threshold > 0.0:
        raise ValueError(f"`threshold` must be > 0 metres, got {threshold!r}")
    if not 0 <= start < len(poses):
        raise ValueError(f"`start` must be in [0, {len(poses)}), got {start}")
    if chunk < 1:
        raise ValueError(f"`chunk` must be >= 1, got {chunk}")
    min_dist = np.full(len(poses), np.inf)
    selected = np.empty(len(poses), dtype=np.int64)
    n_selected, nxt, done = 0, int(start), False
    while not done:
        n_selected, nxt, dist, done = _sample_steps(poses, min_dist, selected, n_selected, nxt, float(threshold), chunk)
        if progress is not None:
            progress(int(n_selected), float(dist))
    return selected[:n_selected].copy()


@njit(cache=True)
def _nearest_by_pose_distance(poses, queries, out_dist, out_index):
    """For each query the nearest pose by mean joint distance (early exit on partial sums)."""
    n, n_joints = poses.shape[0], poses.shape[1]
    for q in range(queries.shape[0]):
        best = np.inf
        best_i = -1
        for i in range(n):
            limit = best * n_joints
            acc = 0.0
            for j in range(n_joints):
                dx = poses[i, j, 0] - queries[q, j, 0]
                dy = poses[i, j, 1] - queries[q, j, 1]
                dz = poses[i, j, 2] - queries[q, j, 2]
                acc += np.sqrt(dx * dx + dy * dy + dz * dz)
                if acc >= limit:
                    break
            if acc < limit:
                best = acc / n_joints
                best_i = i
        out_dist[q] = best
        out_index[q] = best_i


def nearest_by_pose_distance(poses: NDArray, queries: NDArray) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
    """The nearest pose (by :func:`pose_distance`, all 20 joints) of every query, by exhaustive search.

    Not the lookup's search, which is by end-effector features:
    :func:`depthpose.tracker.lookup.nearest_poses`.

    The database's coverage error: for held-out normalised poses, how far the nearest
    database pose is (Sect. 2, used to choose the sampling threshold).

    Parameters
    ----------
    poses : (n, 20, 3) float
        Normalised joints, e.g. ``PoseDatabase.joints``.
    queries : (m, 20, 3) float
        Normalised joints.

    Returns
    -------
    distance : (m,) float64
        Mean joint distance to the nearest pose, metres.
    index : (m,) int64
        Its row in ``poses``.
    """
    poses = np.ascontiguousarray(check_joints(poses, "poses"), dtype=np.float32)
    queries = np.ascontiguousarray(check_joints(queries, "queries"), dtype=np.float32)
    if poses.ndim != 3 or len(poses) == 0 or queries.ndim != 3:
        raise ValueError(
            f"`poses` must be (n > 0, {N_JOINTS}, 3) and `queries` (m, {N_JOINTS}, 3), "
            f"got {poses.shape}, {queries.shape}"
        )
    dist = np.empty(len(queries))
    index = np.empty(len(queries), dtype=np.int64)
    _nearest_by_pose_distance(poses, queries, dist, index)
    return dist, index


def greedy_sample_reference(joints: NDArray, *, threshold: float, start: int = 0) -> NDArray[np.int64]:
    """Slow, obviously right :func:`greedy_sample` (numpy, one pass over all poses per addition)."""
    joints = np.asarray(joints, dtype=np.float32)
    min_dist = np.full(len(joints), np.inf)
    selected = [int(start)]
    while True:
        min_dist = np.minimum(min_dist, pose_distance(joints, joints[selected[-1]]))
        far = int(np.argmax(min_dist))
        if min_dist[far] < threshold:
            return np.array(selected, dtype=np.int64)
        selected.append(far)
