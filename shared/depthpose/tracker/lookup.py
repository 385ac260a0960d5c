"""Database lookup from unlabelled geodesic extrema (paper Sect. 3.3).

The five first geodesic extrema of a frame are end-effector candidates without labels: which
one is the head, which the left hand? The lookup tries a small set ``S`` of labellings
(permutations), queries the pose database for the ``K`` nearest poses of each (in feature
space) and picks, among the ``K * |S|`` candidates, the pose with the smallest

    cost = feature distance + lambda * pose distance to the previous pose,

where the feature distance is the mean distance of the five labelled extrema to the
candidate's five end effectors (metres, the paper's "average end effector distance") and the
pose distance the mean distance of the 20 joints (metres), lambda = 0.5 (paper).

Strategy for ``S`` (paper eq. 1 and the text after it):

- with a previous frame, ``S`` holds every permutation that keeps each extremum within
  ``radius_m`` (0.5 m) of the previous frame's end effector it is labelled as;
- ``S`` is *augmented* when the extrema jump, by the 12 permutations that take the two lowest
  extrema (smallest Y) as the feet (both orders), the other three as hands and head in any
  order. A jump is an extremum with no previous end effector within ``radius_m``, which is
  exactly when ``S`` is empty (every labelling must place that extremum somewhere). A stricter
  trigger was measured and dropped: also augmenting when fewer than 4 of the 5 extrema stay
  within 0.25 m of their previous end effectors (in 5 % of the frames instead of 0.5 %) made
  the lookup worse on the held-out clips (mean pose error 8.16 vs 8.05 cm, 95th percentile
  16.8 vs 14.7 cm; true end effectors + 3 cm noise, database at 3 cm), the extra labellings
  only giving wrong poses a chance.
- without a previous frame (first frame, after a loss) the feet rule alone gives ``S``
  (``LookupParams.without_previous = "feet"``, 12 labellings). Measured on 368 held-out
  poses (every 20th frame of :data:`depthpose.tracker.database.EVALUATION_CLIPS`, true end
  effectors + 2 or 5 cm noise, database at 2 cm): trying all 120 labellings (``"all"``)
  chose the same poses every time, at twice the time (median 1.3 vs 0.7 ms). ``"all"``
  remains for motions where a hand goes below a foot.
"""

from __future__ import annotations

import itertools
import weakref
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from depthpose._jit import njit
from depthpose.skeleton import END_EFFECTORS, N_JOINTS
from depthpose.tracker.database import PoseDatabase
from depthpose.tracker.sampling import pose_distance

N_EXTREMA = len(END_EFFECTORS)

#: (120, 5): every labelling; ``ALL_PERMUTATIONS[p, k]`` is the extremum taken as end effector k
#: (order of :data:`depthpose.skeleton.END_EFFECTORS`: left hand, right hand, left foot,
#: right foot, head).
ALL_PERMUTATIONS: NDArray[np.intp] = np.array(list(itertools.permutations(range(N_EXTREMA))),
                                              dtype=np.intp)
_FEET = (2, 3)       # positions of the feet in END_EFFECTORS


def _feet_rule_table() -> NDArray[np.bool_]:
    """(5, 5, 120) bool: ``table[a, b]`` marks the permutations with extrema a, b as the feet."""
    table = np.zeros((N_EXTREMA, N_EXTREMA, len(ALL_PERMUTATIONS)), dtype=bool)
    feet = ALL_PERMUTATIONS[:, list(_FEET)]
    for a, b in itertools.permutations(range(N_EXTREMA), 2):
        table[a, b] = ((feet[:, 0] == a) & (feet[:, 1] == b)) | ((feet[:, 0] == b) & (feet[:, 1] == a))
    return table


_FEET_RULE = _feet_rule_table()


@dataclass(frozen=True, slots=True)
class LookupParams:
    """Parameters of :func:`lookup` (paper Sect. 3.3)."""

    k: int = 10                     # nearest neighbours per permutation (K)
    radius_m: float = 0.5           # paper eq. 1: an extremum stays this close to its previous end effector
    temporal_weight: float = 0.5    # lambda: weight of the pose distance to the previous pose
    without_previous: str = "feet"  # labellings without a previous frame: "feet" (12) or "all" (120)

    def __post_init__(self) -> None:
        if self.k < 1:
            raise ValueError(f"`k` must be >= 1, got {self.k}")
        if not self.radius_m > 0:
            raise ValueError(f"`radius_m` must be > 0 metres, got {self.radius_m}")
        if self.temporal_weight < 0:
            raise ValueError(f"`temporal_weight` must be >= 0, got {self.temporal_weight}")
        if self.without_previous not in ("all", "feet"):
            raise ValueError(f"`without_previous` must be 'all' or 'feet', got {self.without_previous!r}")


@dataclass(frozen=True, slots=True)
class LookupResult:
    """The chosen database pose (paper Sect. 3.3, the hypothesis before refinement).

    Attributes
    ----------
    index : int
        Row of the pose in the database.
    joints : (20, 3) float32
        Its normalised joints (root at the origin).
    rotations : (20, 3, 3) float32
        Its rotations (normalised root orientation first).
    permutation : (5,) intp
        ``permutation[k]`` is the extremum labelled as end effector k.
    end_effectors : (5, 3) float
        The extrema in end-effector order (``extrema[permutation]``).
    feature_distance : float
        Mean distance of those to the pose's end effectors, metres.
    pose_distance : float
        Mean joint distance to the previous pose, metres (NaN without one).
    cost : float
        ``feature_distance + temporal_weight * pose_distance`` (the feature distance alone
        without a previous pose).
    n_permutations : int
        ``|S|``.
    n_candidates : int
        Candidates scored: at most ``K * |S|`` (``K`` capped at the database size); fewer
        when labellings far from the data were pruned (see :func:`lookup`).
    augmented : bool
        Whether the feet rule added permutations (a jump, or no previous frame).
    """

    index: int
    joints: NDArray[np.float32]
    rotations: NDArray[np.float32]
    permutation: NDArray[np.intp]
    end_effectors: NDArray[np.float64]
    feature_distance: float
    pose_distance: float
    cost: float
    n_permutations: int
    n_candidates: int
    augmented: bool


def candidate_permutations(extrema: NDArray, prev_end_effectors: NDArray | None, *,
                           params: LookupParams = LookupParams()) -> tuple[NDArray[np.intp], bool]:
    """The permutation set ``S`` of the lookup (paper Sect. 3.3, eq. 1 and augmentation).

    Parameters
    ----------
    extrema : (5, 3) float
        The first five geodesic extrema (normalised frame, relative to the root).
    prev_end_effectors : (5, 3) float or None
        The previous frame's end effectors in :data:`depthpose.skeleton.END_EFFECTORS`
        order, same frame; None on the first frame or after a loss.
    params : LookupParams

    Returns
    -------
    permutations : (m, 5) intp
        Rows of :data:`ALL_PERMUTATIONS`, in that order; ``m >= 1``.
    augmented : bool
        Whether the feet rule gave the set (on a jump; without a previous frame unless
        ``params.without_previous == "all"``).
    """
    extrema = _check_points(extrema, "extrema")
    if prev_end_effectors is None:
        if params.without_previous == "all":
            return ALL_PERMUTATIONS, False
        return ALL_PERMUTATIONS[_feet_rule_mask(extrema)], True
    prev = _check_points(prev_end_effectors, "prev_end_effectors")
    dist = np.linalg.norm(extrema[:, None, :] - prev[None, :, :], axis=-1)     # (extremum, end effector)
    assigned = dist[ALL_PERMUTATIONS, np.arange(N_EXTREMA)]                    # (120, 5)
    keep = np.all(assigned < params.radius_m, axis=1)
    if keep.any():
        return ALL_PERMUTATIONS[keep], False
    return ALL_PERMUTATIONS[_feet_rule_mask(extrema)], True


def lookup(db: PoseDatabase, extrema: NDArray, prev_end_effectors: NDArray | None,
           prev_joints: NDArray | None, *, params: LookupParams = LookupParams()) -> LookupResult:
    """Choose the database pose that explains the geodesic extrema (paper Sect. 3.3).

    Parameters
    ----------
    db : PoseDatabase
    extrema : (5, 3) float
        The first five geodesic extrema, in the database's normalised frame (facing -Z)
        relative to the root estimate.
    prev_end_effectors : (5, 3) float or None
        The previous frame's end effectors (same frame), None on the first frame or after
        a loss; decides the permutation set (:func:`candidate_permutations`).
    prev_joints : (20, 3) float or None
        The previous pose's normalised joints; None drops the temporal term.
    params : LookupParams

    Returns
    -------
    LookupResult

    Notes
    -----
    Strategy: most labellings are far from every database pose. So the labelling nearest to
    a reference (the previous end effectors, else the database's mean end effectors) is
    queried first; its best candidate cost ``c`` bounds the others: a candidate at 15-D
    distance ``D`` has a feature distance of at least ``D / 5`` (``sqrt(sum d_k^2) <= sum
    d_k``), so the other labellings are queried within ``D < 5 c`` only. The result is the
    same as scoring all ``K * |S|`` candidates; the pruned ones cannot win.  The queries are
    exhaustive scans (:func:`nearest_poses`): a kd-tree in 15-D answers a query far from
    the data slowly (~0.3 ms for the first labelling, ~1 ms per frame in all).

    References
    ----------
    Baak et al., "A Data-Driven Approach for Real-Time Full Body Pose Reconstruction from a
    Depth Camera", ICCV 2011, Sect. 3.3.
    """
    extrema = _check_points(extrema, "extrema")
    if prev_joints is not None:
        prev_joints = np.ascontiguousarray(prev_joints, dtype=np.float64)
        if prev_joints.shape != (N_JOINTS, 3) or not np.all(np.isfinite(prev_joints)):
            raise ValueError(f"`prev_joints` must be finite ({N_JOINTS}, 3), got {prev_joints.shape}")
    perms, augmented = candidate_permutations(extrema, prev_end_effectors, params=params)
    reference = (db.mean_end_effectors if prev_end_effectors is None
                 else np.asarray(prev_end_effectors, dtype=np.float64))
    labelled = extrema[perms]                                                   # (m, 5, 3)
    first = int(np.argmin(np.linalg.norm(labelled - reference, axis=-1).sum(axis=-1)))
    order = np.arange(len(perms))
    order[[0, first]] = first, 0                                               # best guess first
    labelled = np.ascontiguousarray(labelled[order])
    queries = labelled.reshape(len(perms), 3 * N_EXTREMA)
    k = min(params.k, len(db))
    idx = np.empty((len(perms), k), dtype=np.int64)
    idx[:1] = nearest_poses(db, queries[:1], k=k)[1]
    feat, pose, cost = score_candidates(db, idx[:1], labelled[:1], prev_joints,
                                        temporal_weight=params.temporal_weight)
    if len(perms) > 1:
        bound = _PRUNE_FACTOR * float(cost.min()) * (1.0 + 1e-9) + 1e-12
        idx[1:] = nearest_poses(db, queries[1:], k=k, distance_upper_bound=bound)[1]
        feat, pose, cost = score_candidates(db, idx, labelled, prev_joints,
                                            temporal_weight=params.temporal_weight)
    p, j = np.unravel_index(int(np.argmin(cost)), cost.shape)
    index = int(idx[p, j])
    return LookupResult(index=index, joints=db.joints[index], rotations=db.rotations[index],
                        permutation=perms[order[p]].copy(), end_effectors=labelled[p],
                        feature_distance=float(feat[p, j]), pose_distance=float(pose[p, j]),
                        cost=float(cost[p, j]), n_permutations=len(perms),
                        n_candidates=int(np.count_nonzero(idx < len(db))), augmented=bool(augmented))


#: A candidate at 15-D distance D from a query has a mean end-effector distance >= D / 5.
_PRUNE_FACTOR = float(N_EXTREMA)
_NO_JOINTS = np.zeros((N_JOINTS, 3))


def nearest_poses(db: PoseDatabase, queries: NDArray, *, k: int,
                  distance_upper_bound: float = np.inf) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
    """The ``k`` database poses nearest to each query in feature space (paper Sect. 3.3).

    An exhaustive scan, answering as ``db.tree.query(queries, k=k,
    distance_upper_bound=...)`` does (up to the order of equal distances).

    Parameters
    ----------
    db : PoseDatabase
    queries : (m, 15) float
        Labelled extrema, flattened like ``db.features``.
    k : int
        Neighbours per query, ``1 <= k <= len(db)``.
    distance_upper_bound : float
        Only poses nearer than this (15-D Euclidean distance, metres) count.

    Returns
    -------
    distances : (m, k) float64
        Ascending; inf past the poses within the bound.
    indices : (m, k) int64
        Database rows; ``len(db)`` past the poses within the bound.

    Notes
    -----
    Strategy: the squared distances of all rows to a query, by columns of the features
    (vectorised, in blocks that stay in the first-level cache), then one pass keeping the
    ``k`` smallest in a max-heap: ~25 us per query at 7.8k poses, where ``db.tree`` took
    0.1-0.3 ms for a query far from the data (most labellings are).
    """
    queries = np.ascontiguousarray(queries, dtype=np.float64)
    if queries.ndim != 2 or queries.shape[1] != db.features.shape[1]:
        raise ValueError(f"`queries` must be (m, {db.features.shape[1]}), got {queries.shape}")
    if not 1 <= k <= len(db):
        raise ValueError(f"`k` must be in [1, {len(db)}], got {k}")
    if not distance_upper_bound > 0:
        raise ValueError(f"`distance_upper_bound` must be > 0, got {distance_upper_bound!r}")
    d2 = np.empty((len(queries), k))
    idx = np.empty((len(queries), k), dtype=np.int64)
    _nearest_poses(_feature_columns(db), queries, float(distance_upper_bound) ** 2, d2, idx)
    return np.sqrt(d2), idx


_COLUMNS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def _feature_columns(db: PoseDatabase) -> NDArray[np.float32]:
    """(15, n) float32: ``db.features`` by columns, made once per database."""
    columns = _COLUMNS.get(db)
    if columns is None:
        columns = _COLUMNS[db] = np.ascontiguousarray(db.features.T)
    return columns


_BLOCK = 512   # rows whose partial distances stay in the first-level cache (4 kB)


@njit(cache=True)
def _nearest_poses(columns, queries, bound2, d2, idx):
    """Fills ``d2`` (m, k) and ``idx`` (m, k): per query, the k nearest columns of ``columns``
    (dim, n) strictly within ``bound2`` (squared), ascending; (inf, n) past them."""
    dim, n = columns.shape
    m, k = d2.shape
    d2[:] = np.inf
    idx[:] = n
    partial = np.empty(_BLOCK)
    for p in range(m):
        size = 0
        limit = bound2                  # a row must come nearer than this: the heap's top when full
        for lo in range(0, n, _BLOCK):
            width = min(_BLOCK, n - lo)
            partial[:] = 0.0
            for a in range(dim):
                qa = queries[p, a]
                column = columns[a, lo:lo + width]
                for j in range(width):      # indices from 0: the loop vectorises
                    diff = column[j] - qa
                    partial[j] += diff * diff
            for j in range(width):
                s = partial[j]
                if s >= limit:
                    continue
                i = lo + j
                if size < k:
                    _heap_push(d2[p], idx[p], size, s, i)
                    size += 1
                    if size == k:
                        limit = d2[p, 0]
                else:
                    _heap_replace_top(d2[p], idx[p], k, s, i)
                    limit = d2[p, 0]
        order = np.argsort(d2[p, :size], kind="mergesort")     # heap -> ascending
        d2[p, :size] = d2[p, :size][order]
        idx[p, :size] = idx[p, :size][order]


@njit(cache=True, inline="always")
def _heap_push(keys, values, size, key, value):
    """Push onto the max-heap ``keys[:size]`` (values alongside)."""
    c = size
    while c > 0:
        parent = (c - 1) // 2
        if keys[parent] >= key:
            break
        keys[c], values[c] = keys[parent], values[parent]
        c = parent
    keys[c], values[c] = key, value


@njit(cache=True, inline="always")
def _heap_replace_top(keys, values, size, key, value):
    """Replace the top (largest) of the max-heap ``keys[:size]`` by ``key`` and sift it down."""
    c = 0
    while True:
        child = 2 * c + 1
        if child >= size:
            break
        if child + 1 < size and keys[child + 1] > keys[child]:
            child += 1
        if keys[child] <= key:
            break
        keys[c], values[c] = keys[child], values[child]
        c = child
    keys[c], values[c] = key, value


def score_candidates(db: PoseDatabase, idx: NDArray, labelled: NDArray, prev_joints: NDArray | None,
                     *, temporal_weight: float) -> tuple[NDArray[np.float64], NDArray[np.float64],
                                                         NDArray[np.float64]]:
    """Feature distance, pose distance and cost of lookup candidates (paper Sect. 3.3).

    Parameters
    ----------
    db : PoseDatabase
    idx : (m, k) int
        Candidate rows of the database per labelling; ``len(db)`` marks a pruned candidate.
    labelled : (m, 5, 3) float
        The labelled extrema of each labelling.
    prev_joints : (20, 3) float or None
        The previous pose (None: no temporal term).
    temporal_weight : float
        lambda.

    Returns
    -------
    feature_distance, pose_distance, cost : (m, k) float64
        Mean end-effector distance, mean joint distance to ``prev_joints`` (NaN without it),
        and ``feature_distance + temporal_weight * pose_distance``; inf for pruned candidates.
    """
    idx = np.ascontiguousarray(idx, dtype=np.int64)
    labelled = np.ascontiguousarray(labelled, dtype=np.float64)
    if idx.ndim != 2 or labelled.shape != (len(idx), N_EXTREMA, 3):
        raise ValueError(f"`idx` must be (m, k) and `labelled` (m, {N_EXTREMA}, 3), "
                         f"got {idx.shape}, {labelled.shape}")
    use_prev = prev_joints is not None
    prev = np.ascontiguousarray(prev_joints, dtype=np.float64) if use_prev else _NO_JOINTS
    feat, pose, cost = (np.empty(idx.shape) for _ in range(3))
    _score_candidates(db.features, db.joints, idx, labelled, prev, use_prev, float(temporal_weight),
                      feat, pose, cost)
    return feat, pose, cost


@njit(cache=True)
def _score_candidates(features, joints, idx, labelled, prev, use_prev, weight, feat, pose, cost):
    n, n_joints = joints.shape[0], joints.shape[1]
    for p in range(idx.shape[0]):
        for c in range(idx.shape[1]):
            i = idx[p, c]
            if i < 0 or i >= n:
                feat[p, c] = np.inf
                pose[p, c] = np.nan
                cost[p, c] = np.inf
                continue
            f = 0.0
            for e in range(labelled.shape[1]):
                dx = features[i, 3 * e] - labelled[p, e, 0]
                dy = features[i, 3 * e + 1] - labelled[p, e, 1]
                dz = features[i, 3 * e + 2] - labelled[p, e, 2]
                f += np.sqrt(dx * dx + dy * dy + dz * dz)
            f /= labelled.shape[1]
            feat[p, c] = f
            if use_prev:
                d = 0.0
                for j in range(n_joints):
                    dx = joints[i, j, 0] - prev[j, 0]
                    dy = joints[i, j, 1] - prev[j, 1]
                    dz = joints[i, j, 2] - prev[j, 2]
                    d += np.sqrt(dx * dx + dy * dy + dz * dz)
                pose[p, c] = d / n_joints
                cost[p, c] = f + weight * pose[p, c]
            else:
                pose[p, c] = np.nan
                cost[p, c] = f


def score_candidates_reference(db: PoseDatabase, idx: NDArray, labelled: NDArray,
                               prev_joints: NDArray | None, *, temporal_weight: float
                               ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Slow, obviously right :func:`score_candidates` (numpy)."""
    idx = np.asarray(idx)
    valid = idx < len(db)
    safe = np.where(valid, idx, 0)
    cand = db.features[safe].reshape(idx.shape + (N_EXTREMA, 3)).astype(np.float64)
    feat = np.linalg.norm(cand - np.asarray(labelled)[:, None], axis=-1).mean(axis=-1)
    if prev_joints is None:
        pose = np.full_like(feat, np.nan)
        cost = feat.copy()
    else:
        pose = pose_distance(db.joints[safe], prev_joints)
        cost = feat + temporal_weight * pose
    feat[~valid], pose[~valid], cost[~valid] = np.inf, np.nan, np.inf
    return feat, pose, cost


def _feet_rule_mask(extrema: NDArray[np.float64]) -> NDArray[np.bool_]:
    """(120,) bool: the permutations taking the two lowest extrema (smallest Y) as the feet."""
    a, b = np.argsort(extrema[:, 1], kind="stable")[:2]
    return _FEET_RULE[a, b]


def _check_points(points: NDArray, name: str) -> NDArray[np.float64]:
    points = np.asarray(points, dtype=np.float64)
    if points.shape != (N_EXTREMA, 3) or not np.all(np.isfinite(points)):
        raise ValueError(f"`{name}` must be finite ({N_EXTREMA}, 3), got {points.shape}")
    return points
