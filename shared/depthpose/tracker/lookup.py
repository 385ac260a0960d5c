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

import functools
import itertools
import weakref
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from depthpose._jit import njit
from depthpose.skeleton import END_EFFECTORS, JOINT_INDEX, JOINT_NAMES, N_JOINTS, PARENTS
from depthpose.tracker.database import PoseDatabase
from depthpose.tracker.sampling import pose_distance

N_EXTREMA = len(END_EFFECTORS)

#: (120, 5): every labelling; ``ALL_PERMUTATIONS[p, k]`` is the extremum taken as end effector k
#: (order of :data:`depthpose.skeleton.END_EFFECTORS`: left hand, right hand, left foot,
#: right foot, head).
ALL_PERMUTATIONS: NDArray[np.intp] = np.array(list(itertools.permutations(range(N_EXTREMA))), dtype=np.intp)
_FEET = (2, 3)  # positions of the feet in END_EFFECTORS
#: The end effectors a labelling may leave unseen when in view: the hands (a hand against the
#: body).  The head is an extremum in 99 % of real frames, and a foot cut off by the image
#: is out of view (see :func:`candidate_labellings`).
_MAY_BE_UNSEEN = np.array([name != "Head" for name in END_EFFECTORS])
_PARENTS = PARENTS  # a global array for the kernels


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

    k: int = 10  # nearest neighbours per permutation (K)
    radius_m: float = 0.5  # paper eq. 1: an extremum stays this close to its previous end effector
    temporal_weight: float = 0.5  # lambda: weight of the pose distance to the previous pose
    without_previous: str = "feet"  # labellings without a previous frame: "feet" (12) or "all" (120)
    #: End effectors that a labelling may leave unseen (no extremum: a hand against the body);
    #: 0 is the paper's lookup, every end effector labelled.
    max_unseen: int = 2
    #: What an unseen end effector adds to the feature distance's sum (metres).
    unseen_distance_m: float = 0.10
    #: Weight of the extrema coverage (:func:`extrema_coverage`) in a candidate's cost; 0: off.
    coverage_weight: float = 1.0
    #: An extremum a labelling leaves unlabelled must lie on the body the candidate describes:
    #: how far it is beyond COVERAGE_RADIUS_M from the candidate's nearest bone, times this,
    #: adds to the sum of distances (0: off).
    dropped_weight: float = 1.0

    def __post_init__(self) -> None:
        if self.k < 1:
            raise ValueError(f"`k` must be >= 1, got {self.k}")
        if not self.radius_m > 0:
            raise ValueError(f"`radius_m` must be > 0 metres, got {self.radius_m}")
        if self.temporal_weight < 0:
            raise ValueError(f"`temporal_weight` must be >= 0, got {self.temporal_weight}")
        if not 0 <= self.max_unseen <= N_EXTREMA - 1:
            raise ValueError(f"`max_unseen` must be in [0, {N_EXTREMA - 1}], got {self.max_unseen}")
        if self.without_previous not in ("all", "feet"):
            raise ValueError(f"`without_previous` must be 'all' or 'feet', got {self.without_previous!r}")


#: The paper's lookup: every end effector labelled, the cost of eq. 1 alone.
PAPER_LOOKUP = LookupParams(max_unseen=0, coverage_weight=0.0, dropped_weight=0.0)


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


def candidate_permutations(
    extrema: NDArray, prev_end_effectors: NDArray | None, *, params: LookupParams = LookupParams()
) -> tuple[NDArray[np.intp], bool]:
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
    dist = np.linalg.norm(extrema[:, None, :] - prev[None, :, :], axis=-1)  # (extremum, end effector)
    assigned = dist[ALL_PERMUTATIONS, np.arange(N_EXTREMA)]  # (120, 5)
    keep = np.all(assigned < params.radius_m, axis=1)
    if keep.any():
        return ALL_PERMUTATIONS[keep], False
    return ALL_PERMUTATIONS[_feet_rule_mask(extrema)], True


#: The label of an end effector that no extremum stands for (see :func:`candidate_labellings`).
UNSEEN = -1


def _partial_labellings(max_unseen: int) -> NDArray[np.intp]:
    """(m, 5): every labelling leaving 1 to ``max_unseen`` end effectors :data:`UNSEEN`,
    the others taking distinct extrema."""
    rows = []
    for n_unseen in range(1, max_unseen + 1):
        for unseen in itertools.combinations(range(N_EXTREMA), n_unseen):
            seen = [e for e in range(N_EXTREMA) if e not in unseen]
            for chosen in itertools.permutations(range(N_EXTREMA), len(seen)):
                row = [UNSEEN] * N_EXTREMA
                for e, i in zip(seen, chosen):
                    row[e] = i
                rows.append(row)
    return np.array(rows, dtype=np.intp).reshape(-1, N_EXTREMA)


_PARTIAL = {m: _partial_labellings(m) for m in range(1, N_EXTREMA)}


def candidate_labellings(
    extrema: NDArray,
    prev_end_effectors: NDArray | None,
    *,
    params: LookupParams = LookupParams(),
    out_of_view: NDArray | None = None,
) -> tuple[NDArray[np.intp], bool]:
    """The labelling set of the lookup: the paper's ``S`` and the labellings that leave some
    end effectors unseen.

    A hand held against the body is no geodesic extremum (real Kinect frames of people with
    their arms at their sides: the left hand among the first five extrema in 14 % of the
    frames), and an extremum then stands for no end effector (a knee, a shoulder).  So
    besides the paper's permutations (:func:`candidate_permutations`), a labelling may leave
    up to ``params.max_unseen`` hands :data:`UNSEEN` and their extrema unused.  Its
    seen end effectors obey the same rule as the paper's: within ``radius_m`` of the previous
    end effector, or, without a previous frame, the feet rule (a seen foot is one of the two
    lowest extrema).  End effectors ``out_of_view`` (beyond an image edge that cuts the body:
    the feet of a close upper body) are unseen in every labelling, and the paper's
    permutations, which label all five, are then left out.

    Returns
    -------
    labels : (m, 5) intp
        ``labels[p, k]`` is the extremum labelled as end effector k, or :data:`UNSEEN`; the
        paper's permutations first.
    augmented : bool
        As :func:`candidate_permutations`.
    """
    out = np.zeros(N_EXTREMA, dtype=bool) if out_of_view is None else np.asarray(out_of_view, dtype=bool)
    perms, augmented = candidate_permutations(extrema, prev_end_effectors, params=params)
    if not out.any() and params.max_unseen == 0:
        return perms, augmented
    partial, seen, safe, allowed = _allowed_partial_labellings(params.max_unseen, tuple(bool(o) for o in out))

    def feet_rule() -> NDArray[np.bool_]:
        a, b = np.argsort(np.asarray(extrema)[:, 1], kind="stable")[:2]
        feet = safe[:, list(_FEET)]
        return allowed & np.all(~seen[:, list(_FEET)] | (feet == a) | (feet == b), axis=1)

    if prev_end_effectors is None:
        ok = feet_rule()
    else:
        prev = np.asarray(prev_end_effectors, dtype=np.float64)
        dist = np.linalg.norm(np.asarray(extrema)[:, None, :] - prev[None, :, :], axis=-1)
        ok = allowed & np.all(~seen | (dist[safe, np.arange(N_EXTREMA)] < params.radius_m), axis=1)
        if out.any() and not ok.any():
            ok, augmented = feet_rule(), True  # a jump: as without a previous frame
    if out.any():
        return partial[ok], augmented or prev_end_effectors is None
    return np.concatenate([perms, partial[ok]]), augmented


@functools.lru_cache(maxsize=64)
def _allowed_partial_labellings(
    max_unseen: int, out_of_view: tuple[bool, ...]
) -> tuple[NDArray[np.intp], NDArray[np.bool_], NDArray[np.intp], NDArray[np.bool_]]:
    """The partial labellings that :func:`candidate_labellings` may take whatever the extrema:
    (labellings, their seen end effectors, their extrema with 0 for the unseen, whether each
    leaves the end effectors ``out_of_view`` unseen, at most ``max_unseen`` others, and the
    head seen), made once per view."""
    out = np.array(out_of_view, dtype=bool)
    partial = _PARTIAL[min(max_unseen + int(out.sum()), N_EXTREMA - 1)]
    seen = partial >= 0
    allowed = (
        ~np.any(seen & out, axis=1)
        & (np.sum(~seen & ~out, axis=1) <= max_unseen)
        & ~np.any(~seen & ~out & ~_MAY_BE_UNSEEN, axis=1)
    )
    tables = (partial, seen, np.where(seen, partial, 0), allowed)
    for table in tables:
        table.setflags(write=False)  # shared by every call
    return tables


def lookup(
    db: PoseDatabase,
    extrema: NDArray,
    prev_end_effectors: NDArray | None,
    prev_joints: NDArray | None,
    *,
    params: LookupParams = LookupParams(),
    all_extrema: NDArray | None = None,
    out_of_view: NDArray | None = None,
) -> LookupResult:
    """Choose the database pose that explains the geodesic extrema (paper Sect. 3.3).

    Parameters
    ----------
    db : PoseDatabase
    extrema : (5, 3) float
        The first five geodesic extrema, in the database's normalised frame (facing -Z)
        relative to the root estimate.
    prev_end_effectors : (5, 3) float or None
        The previous frame's end effectors (same frame), None on the first frame or after
        a loss; decides the labelling set (:func:`candidate_labellings`).
    prev_joints : (20, 3) float or None
        The previous pose's normalised joints; None drops the temporal term.
    params : LookupParams
    all_extrema : (n, 3) float, optional
        All geodesic extrema of the frame (the vote's 20), same frame: the coverage term
        (:func:`extrema_coverage`) of the cost.
    out_of_view : (5,) bool, optional
        End effectors the camera cannot see (see :func:`candidate_labellings`); they cost
        nothing for being unseen.

    Returns
    -------
    LookupResult

    Notes
    -----
    The cost of a candidate is ``feature distance + lambda * pose distance + coverage_weight
    * coverage``, where the feature distance is the mean over the five end effectors of the
    distance to its extremum, ``unseen_distance_m`` for an unseen one (0 if out of view).

    Strategy: most labellings are far from every database pose. So the labelling nearest to
    a reference (the previous end effectors, else the database's mean end effectors) is
    queried first; its best candidate cost ``c`` bounds the others: a candidate at distance
    ``D`` over its labelling's seen end effectors has a feature distance of at least ``(D +
    n_unseen * unseen_distance_m) / 5`` (``sqrt(sum d_k^2) <= sum d_k``), so the other
    labellings are queried within that bound only. The result is the same as scoring all
    candidates; the pruned ones cannot win.  The queries are exhaustive scans
    (:func:`nearest_poses`): a kd-tree in 15-D answers a query far from the data slowly
    (~0.3 ms for the first labelling, ~1 ms per frame in all).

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
    coverage_points = _NO_POINTS
    if all_extrema is not None and params.coverage_weight > 0:
        coverage_points = np.ascontiguousarray(all_extrema, dtype=np.float64).reshape(-1, 3)
    labels, augmented = candidate_labellings(extrema, prev_end_effectors, params=params, out_of_view=out_of_view)
    if not len(labels):
        raise ValueError("no labelling of the extrema leaves the end effectors out of view unseen")
    seen = labels >= 0
    reference = (
        db.mean_end_effectors if prev_end_effectors is None else np.asarray(prev_end_effectors, dtype=np.float64)
    )
    labelled = np.where(seen[..., None], extrema[np.where(seen, labels, 0)], reference)  # (m, 5, 3)
    expected = np.zeros(N_EXTREMA, dtype=bool) if out_of_view is None else np.asarray(out_of_view, dtype=bool)
    n_unseen = np.sum(~seen & ~expected, axis=1)  # unseen but could have been seen
    full = np.all(seen | expected, axis=1)
    first = int(np.argmin(np.where(full, np.linalg.norm(labelled - reference, axis=-1).sum(axis=-1), np.inf)))
    order = np.arange(len(labels))
    order[[0, first]] = first, 0  # best guess first
    labelled, seen, n_unseen = (np.ascontiguousarray(x[order]) for x in (labelled, seen, n_unseen))
    unseen_cost = np.ascontiguousarray(np.where(seen | expected, 0.0, params.unseen_distance_m))
    k = min(params.k, len(db))

    used = np.zeros((len(labels), N_EXTREMA), dtype=bool)
    for column in range(N_EXTREMA):
        chosen = labels[order, column]
        used[chosen >= 0, chosen[chosen >= 0]] = True

    def score(rows: slice) -> tuple[NDArray, NDArray, NDArray]:
        return score_candidates(
            db,
            idx[rows],
            labelled[rows],
            prev_joints,
            temporal_weight=params.temporal_weight,
            seen=seen[rows],
            unseen_cost=unseen_cost[rows],
            coverage_points=coverage_points,
            coverage_weight=params.coverage_weight,
            extrema=extrema,
            dropped=~used[rows],
            dropped_weight=params.dropped_weight,
        )

    idx = np.full((len(labels), k), len(db), dtype=np.int64)
    table = _distance_table(db, extrema)
    ordered_labels = np.ascontiguousarray(labels[order])
    idx[:1] = _nearest_labellings(db, table, ordered_labels[:1], k, np.full(1, np.inf))
    feat, pose, cost = score(slice(0, 1))
    if len(labels) > 1:
        # A candidate at masked distance D costs at least (D + n_unseen * u) / 5.
        bound = _PRUNE_FACTOR * float(cost.min()) * (1.0 + 1e-9) + 1e-12 - n_unseen[1:] * params.unseen_distance_m
        live = np.flatnonzero(bound > 0) + 1
        if len(live):
            idx[live] = _nearest_labellings(db, table, ordered_labels[live], k, bound[live - 1])
        feat, pose, cost = score(slice(None))
    p, j = np.unravel_index(int(np.argmin(cost)), cost.shape)
    index = int(idx[p, j])
    return LookupResult(
        index=index,
        joints=db.joints[index],
        rotations=db.rotations[index],
        permutation=labels[order[p]].copy(),
        end_effectors=labelled[p],
        feature_distance=float(feat[p, j]),
        pose_distance=float(pose[p, j]),
        cost=float(cost[p, j]),
        n_permutations=len(labels),
        n_candidates=int(np.count_nonzero(idx < len(db))),
        augmented=bool(augmented),
    )


#: A candidate at 15-D distance D from a query has a mean end-effector distance >= D / 5.
_PRUNE_FACTOR = float(N_EXTREMA)
_NO_JOINTS = np.zeros((N_JOINTS, 3))
_NO_POINTS = np.zeros((0, 3))


def nearest_poses(
    db: PoseDatabase,
    queries: NDArray,
    *,
    k: int,
    mask: NDArray | None = None,
    distance_upper_bound: float | NDArray = np.inf,
) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
    """The ``k`` database poses nearest to each query in feature space (paper Sect. 3.3).

    An exhaustive scan, answering as ``db.tree.query(queries, k=k,
    distance_upper_bound=...)`` does (up to the order of equal distances) when no mask is given.

    Parameters
    ----------
    db : PoseDatabase
    queries : (m, 15) float
        Labelled extrema, flattened like ``db.features``.
    k : int
        Neighbours per query, ``1 <= k <= len(db)``.
    mask : (m, 15) float, optional
        Per query, 1 for the coordinates that count, 0 for those of unseen end effectors
        (default: all count).
    distance_upper_bound : float or (m,) float
        Only poses nearer than this (Euclidean distance over the counted coordinates,
        metres) count; one bound for all queries or one each.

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
    bound = np.broadcast_to(np.asarray(distance_upper_bound, dtype=np.float64), (len(queries),))
    if not np.all(bound > 0):
        raise ValueError(f"`distance_upper_bound` must be > 0, got {distance_upper_bound!r}")
    mask = (
        np.ones(queries.shape)
        if mask is None
        else np.ascontiguousarray(np.broadcast_to(mask, queries.shape), dtype=np.float64)
    )
    d2 = np.empty((len(queries), k))
    idx = np.empty((len(queries), k), dtype=np.int64)
    _nearest_poses(_feature_columns(db), queries, mask, np.ascontiguousarray(bound**2), d2, idx)
    return np.sqrt(d2), idx


def _distance_table(db: PoseDatabase, extrema: NDArray) -> NDArray[np.float32]:
    """(5, 5, n) float32: squared distance of extremum e to end effector k of every pose,
    computed once per frame: a labelling's distance to a pose is then a sum of five rows."""
    columns = _feature_columns(db)
    table = np.empty((N_EXTREMA, N_EXTREMA, columns.shape[1]), dtype=np.float32)
    _fill_distance_table(columns, np.ascontiguousarray(extrema, dtype=np.float32), table)
    return table


@njit(cache=True)
def _fill_distance_table(columns, extrema, table):
    n = columns.shape[1]
    for e in range(table.shape[0]):
        ex, ey, ez = extrema[e, 0], extrema[e, 1], extrema[e, 2]
        for k in range(table.shape[1]):
            cx, cy, cz = columns[3 * k], columns[3 * k + 1], columns[3 * k + 2]
            out = table[e, k]
            for i in range(n):
                dx, dy, dz = cx[i] - ex, cy[i] - ey, cz[i] - ez
                out[i] = dx * dx + dy * dy + dz * dz


def _nearest_labellings(db: PoseDatabase, table: NDArray, labels: NDArray, k: int, bound: NDArray) -> NDArray:
    """(m, k) the database rows nearest to each labelling over its seen end effectors (as
    :func:`nearest_poses` with the labelling's mask), strictly within ``bound`` (metres);
    ``len(db)`` past them."""
    d2 = np.empty((len(labels), k))
    idx = np.empty((len(labels), k), dtype=np.int64)
    _nearest_by_table(
        table,
        np.ascontiguousarray(labels, dtype=np.int64),
        np.ascontiguousarray(np.asarray(bound, dtype=np.float64) ** 2),
        d2,
        idx,
    )
    return idx


@njit(cache=True)
def _nearest_by_table(table, labels, bound2, d2, idx):
    """For each labelling p: the k rows with the smallest sum over its seen end effectors e of
    ``table[labels[p, e], e]``, strictly within ``bound2[p]``, ascending; (inf, n) past them.

    Block by block of rows, every labelling in turn: the block's part of the table stays in
    the cache while all labellings read it."""
    n = table.shape[2]
    m = d2.shape[0]
    d2[:] = np.inf
    idx[:] = n
    partial = np.empty(_BLOCK)
    size = np.zeros(m, dtype=np.int64)
    limit = bound2.copy()
    for lo in range(0, n, _BLOCK):
        width = min(_BLOCK, n - lo)
        for p in range(m):
            partial[:width] = 0.0
            for e in range(labels.shape[1]):
                q = labels[p, e]
                if q < 0:
                    continue
                row = table[q, e, lo : lo + width]
                for j in range(width):
                    partial[j] += row[j]
            size[p], limit[p] = _keep_smallest(partial, width, lo, d2[p], idx[p], size[p], limit[p])
    for p in range(m):
        _sort_heap(d2[p], idx[p], size[p])


_COLUMNS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def _feature_columns(db: PoseDatabase) -> NDArray[np.float32]:
    """(15, n) float32: ``db.features`` by columns, made once per database."""
    columns = _COLUMNS.get(db)
    if columns is None:
        columns = _COLUMNS[db] = np.ascontiguousarray(db.features.T)
    return columns


_BLOCK = 512  # rows whose partial distances stay in the first-level cache (4 kB)


@njit(cache=True)
def _nearest_poses(columns, queries, mask, bound2, d2, idx):
    """Fills ``d2`` (m, k) and ``idx`` (m, k): per query, the k nearest columns of ``columns``
    (dim, n) over the coordinates of nonzero ``mask``, strictly within ``bound2[p]``
    (squared), ascending; (inf, n) past them."""
    dim, n = columns.shape
    m = d2.shape[0]
    d2[:] = np.inf
    idx[:] = n
    partial = np.empty(_BLOCK)
    for p in range(m):
        size = 0
        limit = bound2[p]  # a row must come nearer than this: the heap's top when full
        for lo in range(0, n, _BLOCK):
            width = min(_BLOCK, n - lo)
            partial[:] = 0.0
            for a in range(dim):
                if mask[p, a] == 0.0:
                    continue
                qa = queries[p, a]
                column = columns[a, lo : lo + width]
                for j in range(width):  # indices from 0: the loop vectorises
                    diff = column[j] - qa
                    partial[j] += diff * diff
            size, limit = _keep_smallest(partial, width, lo, d2[p], idx[p], size, limit)
        _sort_heap(d2[p], idx[p], size)


@njit(cache=True, inline="always")
def _keep_smallest(partial, width, lo, keys, values, size, limit):
    """Offer rows ``lo + j`` with keys ``partial[j]`` (j < width) to the max-heap
    ``keys[:size]`` of capacity ``len(keys)``, strictly below ``limit``; returns the new size
    and limit (the heap's top once it is full)."""
    k = keys.shape[0]
    for j in range(width):
        s = partial[j]
        if s >= limit:
            continue
        if size < k:
            _heap_push(keys, values, size, s, lo + j)
            size += 1
            if size == k:
                limit = keys[0]
        else:
            _heap_replace_top(keys, values, k, s, lo + j)
            limit = keys[0]
    return size, limit


@njit(cache=True, inline="always")
def _sort_heap(keys, values, size):
    """The heap ``keys[:size]`` (values alongside) in ascending order."""
    order = np.argsort(keys[:size], kind="mergesort")
    keys[:size] = keys[:size][order]
    values[:size] = values[:size][order]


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


#: The coverage term (:func:`extrema_coverage`): an extremum lies on the body's surface, about
#: this far from the nearest bone (metres); a larger distance counts, up to the truncation.
COVERAGE_RADIUS_M = 0.06
COVERAGE_TRUNCATE_M = 0.30


def score_candidates(
    db: PoseDatabase,
    idx: NDArray,
    labelled: NDArray,
    prev_joints: NDArray | None,
    *,
    temporal_weight: float,
    seen: NDArray | None = None,
    unseen_cost: NDArray | None = None,
    coverage_points: NDArray = _NO_POINTS,
    coverage_weight: float = 0.0,
    extrema: NDArray | None = None,
    dropped: NDArray | None = None,
    dropped_weight: float = 0.0,
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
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
    seen : (m, 5) bool, optional
        Which end effectors each labelling labels (default all).
    unseen_cost : (m, 5) float, optional
        What an unseen end effector adds to the sum of distances (default 0).
    coverage_points, coverage_weight : (n, 3) float and float
        Extrema whose :func:`extrema_coverage` by the candidate, times the weight, adds to
        the cost (default: none).
    extrema, dropped, dropped_weight : (5, 3) float, (m, 5) bool and float
        The labelled extrema and, per labelling, those it leaves unlabelled: each adds its
        distance beyond :data:`COVERAGE_RADIUS_M` from the candidate's bones, times the
        weight, to the sum of distances (default: none).

    Returns
    -------
    feature_distance, pose_distance, cost : (m, k) float64
        Mean end-effector distance, mean joint distance to ``prev_joints`` (NaN without it),
        and ``feature_distance + temporal_weight * pose_distance + coverage_weight *
        coverage``; inf for pruned candidates and for those that cannot win (the cost before
        the coverage term already no lower than the best total).
    """
    idx = np.ascontiguousarray(idx, dtype=np.int64)
    labelled = np.ascontiguousarray(labelled, dtype=np.float64)
    if idx.ndim != 2 or labelled.shape != (len(idx), N_EXTREMA, 3):
        raise ValueError(f"`idx` must be (m, k) and `labelled` (m, {N_EXTREMA}, 3), got {idx.shape}, {labelled.shape}")
    seen = np.ones((len(idx), N_EXTREMA), dtype=np.bool_) if seen is None else np.ascontiguousarray(seen)
    unseen_cost = (
        np.zeros((len(idx), N_EXTREMA)) if unseen_cost is None else np.ascontiguousarray(unseen_cost, dtype=np.float64)
    )
    use_prev = prev_joints is not None
    prev = np.ascontiguousarray(prev_joints, dtype=np.float64) if use_prev else _NO_JOINTS
    feat, pose, cost = (np.empty(idx.shape) for _ in range(3))
    if extrema is None or dropped is None or dropped_weight <= 0:
        extrema, dropped, dropped_weight = np.zeros((N_EXTREMA, 3)), np.zeros(seen.shape, dtype=np.bool_), 0.0
    _score_candidates(
        db.features,
        db.joints,
        idx,
        labelled,
        seen,
        unseen_cost,
        prev,
        use_prev,
        float(temporal_weight),
        np.ascontiguousarray(coverage_points, dtype=np.float64),
        float(coverage_weight),
        np.ascontiguousarray(extrema, dtype=np.float64),
        np.ascontiguousarray(dropped),
        float(dropped_weight),
        feat,
        pose,
        cost,
    )
    return feat, pose, cost


@njit(cache=True)
def _score_candidates(
    features,
    joints,
    idx,
    labelled,
    seen,
    unseen_cost,
    prev,
    use_prev,
    weight,
    coverage_points,
    coverage_weight,
    extrema,
    dropped,
    dropped_weight,
    feat,
    pose,
    cost,
):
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
                if not seen[p, e]:
                    if unseen_cost[p, e] > 0.0:
                        # An end effector that is no extremum lies against the body; one
                        # away from it should have been one.
                        away = _distance_to_body(joints[i], _EFFECTOR_JOINT[e], _OWN_CHAIN[e]) > UNSEEN_NEAR_BODY_M
                        f += unseen_cost[p, e] * (UNSEEN_AWAY_FACTOR if away else 1.0)
                    continue
                dx = features[i, 3 * e] - labelled[p, e, 0]
                dy = features[i, 3 * e + 1] - labelled[p, e, 1]
                dz = features[i, 3 * e + 2] - labelled[p, e, 2]
                f += np.sqrt(dx * dx + dy * dy + dz * dz)
            if dropped_weight > 0.0:
                for q in range(dropped.shape[1]):
                    if dropped[p, q]:
                        f += dropped_weight * min(
                            max(_bone_distance(joints[i], extrema[q]) - COVERAGE_RADIUS_M, 0.0), COVERAGE_TRUNCATE_M
                        )
            f /= labelled.shape[1]
            feat[p, c] = f
            total = f
            if use_prev:
                d = 0.0
                for j in range(n_joints):
                    dx = joints[i, j, 0] - prev[j, 0]
                    dy = joints[i, j, 1] - prev[j, 1]
                    dz = joints[i, j, 2] - prev[j, 2]
                    d += np.sqrt(dx * dx + dy * dy + dz * dz)
                pose[p, c] = d / n_joints
                total += weight * pose[p, c]
            else:
                pose[p, c] = np.nan
            cost[p, c] = total
    # The coverage term only adds, and costs the most: in order of the cost so far, it is
    # added until that alone reaches the best total (the candidates left cannot win).
    if coverage_weight > 0.0 and coverage_points.shape[0] > 0:
        flat = cost.ravel()
        best = np.inf
        for m in np.argsort(flat):
            if not flat[m] < best:
                flat[m] = np.inf
                continue
            flat[m] += coverage_weight * _coverage(joints[idx.ravel()[m]], coverage_points)
            best = min(best, flat[m])


#: An unseen end effector farther than this from every bone but its own limb's is away from
#: the body (metres): it should have been an extremum, and costs UNSEEN_AWAY_FACTOR times more.
UNSEEN_NEAR_BODY_M = 0.15
UNSEEN_AWAY_FACTOR = 4.0


def _own_chains() -> tuple[NDArray[np.intp], NDArray[np.bool_]]:
    """Per end effector, its joint and (20,) the joints whose bones are its own limb's."""
    joint = np.array([JOINT_INDEX[n] for n in END_EFFECTORS], dtype=np.intp)
    own = np.zeros((N_EXTREMA, N_JOINTS), dtype=np.bool_)
    for e, j in enumerate(joint):
        side = "Left" if JOINT_NAMES[j].endswith("Left") else "Right" if JOINT_NAMES[j].endswith("Right") else ""
        limb = (
            ("Shoulder", "Elbow", "Wrist", "Hand")
            if "Hand" in JOINT_NAMES[j]
            else ("Hip", "Knee", "Ankle", "Foot")
            if "Foot" in JOINT_NAMES[j]
            else ()
        )
        for part in limb:
            own[e, JOINT_INDEX[part + side]] = True
        if not side:  # the head: its neck
            own[e, JOINT_INDEX["Head"]] = True
    return joint, own


_EFFECTOR_JOINT, _OWN_CHAIN = _own_chains()


@njit(cache=True)
def _distance_to_body(joints, effector, own):
    """Distance from joint ``effector`` to the nearest bone not marked in ``own``."""
    px, py, pz = joints[effector, 0], joints[effector, 1], joints[effector, 2]
    best = np.inf
    for c in range(1, joints.shape[0]):
        if own[c]:
            continue
        p = _PARENTS[c]
        ax, ay, az = joints[p, 0], joints[p, 1], joints[p, 2]
        abx, aby, abz = joints[c, 0] - ax, joints[c, 1] - ay, joints[c, 2] - az
        apx, apy, apz = px - ax, py - ay, pz - az
        length2 = abx * abx + aby * aby + abz * abz
        t = 0.0 if length2 <= 0.0 else min(max((apx * abx + apy * aby + apz * abz) / length2, 0.0), 1.0)
        d2 = (apx - t * abx) ** 2 + (apy - t * aby) ** 2 + (apz - t * abz) ** 2
        best = min(best, d2)
    return np.sqrt(best)


@njit(cache=True)
def _bone_distance(joints, point):
    """Distance from ``point`` to the nearest bone segment of ``joints``."""
    qx, qy, qz = point[0], point[1], point[2]
    best = np.inf
    for c in range(1, joints.shape[0]):
        p = _PARENTS[c]
        ax, ay, az = joints[p, 0], joints[p, 1], joints[p, 2]
        abx, aby, abz = joints[c, 0] - ax, joints[c, 1] - ay, joints[c, 2] - az
        apx, apy, apz = qx - ax, qy - ay, qz - az
        length2 = abx * abx + aby * aby + abz * abz
        t = 0.0 if length2 <= 0.0 else min(max((apx * abx + apy * aby + apz * abz) / length2, 0.0), 1.0)
        dx, dy, dz = apx - t * abx, apy - t * aby, apz - t * abz
        best = min(best, dx * dx + dy * dy + dz * dz)
    return np.sqrt(best)


@njit(cache=True)
def _coverage(joints, points):
    """Mean over ``points`` of how far each lies beyond :data:`COVERAGE_RADIUS_M` of the
    nearest bone of ``joints`` (truncated at :data:`COVERAGE_TRUNCATE_M`)."""
    total = 0.0
    for q in range(points.shape[0]):
        total += min(max(_bone_distance(joints, points[q]) - COVERAGE_RADIUS_M, 0.0), COVERAGE_TRUNCATE_M)
    return total / points.shape[0]


def extrema_coverage(joints: NDArray, points: NDArray) -> float:
    """How well a pose's bones reach the geodesic extrema (the lookup's coverage term).

    The mean over ``points`` of ``min(max(d - r, 0), t)``, ``d`` the distance to the nearest
    bone segment of ``joints``, ``r`` = :data:`COVERAGE_RADIUS_M` (an extremum lies on the
    surface), ``t`` = :data:`COVERAGE_TRUNCATE_M`: the skeletal form of the vote's
    cloud -> mesh distance (paper Sect. 3.4), cheap enough for every lookup candidate.  A
    pose that folds a hanging arm onto the belly leaves the extremum at the hand unreached.

    Parameters
    ----------
    joints : (20, 3) float
    points : (n, 3) float, n >= 1
    """
    joints = np.ascontiguousarray(joints, dtype=np.float64)
    points = np.ascontiguousarray(points, dtype=np.float64)
    if joints.shape != (N_JOINTS, 3) or points.ndim != 2 or points.shape[1] != 3 or len(points) == 0:
        raise ValueError(
            f"`joints` must be ({N_JOINTS}, 3) and `points` (n >= 1, 3), got {joints.shape}, {points.shape}"
        )
    return float(_coverage(joints, points))


def score_candidates_reference(
    db: PoseDatabase, idx: NDArray, labelled: NDArray, prev_joints: NDArray | None, *, temporal_weight: float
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
