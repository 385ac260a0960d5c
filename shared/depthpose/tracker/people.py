"""People in a depth frame: the readings split into connected surfaces, and those shaped like a
standing person kept (issue "Several people": segmentation; the paper tracks one).

1. The floor's readings go (within :attr:`PeopleParams.floor_band_m` of the floor plane,
   :mod:`depthpose.tracker.floor`), and with a background frame the readings it explains.
2. The rest is labelled into 4-connected regions of the image, two neighbouring pixels joined
   when their depths differ by less than :attr:`PeopleParams.jump_m` (times the depth, over
   2 m: a step grows with the distance): people standing apart, or one in front of another, are
   separate regions even where they touch in the image.
3. Regions of one person cut apart (an arm held away from the body, a person partly hidden by
   another in front) are joined when their places on the floor lie within
   :attr:`PeopleParams.merge_m` of each other.
4. A region wider than one person stands (people touching at the same depth, a person against a
   table) is split in two or three by k-means over the places of its readings on the floor,
   when the parts are people no wider than :attr:`PeopleParams.max_single_width_m` and the
   rest too low to be anyone (furniture), and the region's top dips where the parts meet (a
   head each); a person with the arms spread stays whole (the cut would run through the head).
5. A region is a person when it is shaped like one: standing on the floor (its lowest reading
   near it, when the floor is known), 0.9-2.3 m tall (0.45 m when the image's bottom or top edge
   cuts it: an upper body close to the camera), at most 2 m wide (arms spread), 5 cm to
   1.3 m deep (round, not flat), with enough readings for its distance.  Walls, doors, desks and
   chairs are not.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np

from depthpose._jit import njit
from depthpose.camera import Intrinsics
from depthpose.recording import Recording
from depthpose.tracker.floor import Floor, estimate_floor

#: Regions of fewer readings are noise (flying pixels, speckle), left out before joining: fewer
#: than this many, or than this share of what a whole person at their distance shows (an arm
#: held away from the body shows more).
MIN_FRAGMENT_POINTS = 30
FRAGMENT_SHARE = 0.02
#: A region within this many rows of the image's bottom or top edge is cut by it.
CUT_ROWS = 2


@dataclass(frozen=True, slots=True)
class PeopleParams:
    """What a person is (see the module docstring; metres)."""

    floor_band_m: float = 0.08
    background_m: float = 0.10
    jump_m: float = 0.10
    min_height_m: float = 0.9
    #: The shortest a person cut by the image's bottom or top edge may look (an upper body).
    min_cut_height_m: float = 0.45
    max_height_m: float = 2.3
    max_width_m: float = 2.0
    #: A region wider than this may be people touching: split when every part is a person and
    #: the region's top dips by ``split_dip_m`` where they meet (a head each, not one head).
    max_single_width_m: float = 0.75
    split_dip_m: float = 0.15
    #: A person lunging (a punch forward, a foot back) is 1.0-1.1 m deep; a body is never 1.3 m.
    max_depth_m: float = 1.3
    #: A body is round: the readings of a person span at least this in depth (a door, a panel
    #: or a wall seen face-on span the sensor's noise).
    min_depth_m: float = 0.05
    #: The lowest reading of a person within this of the floor (when the floor is known).
    max_lift_m: float = 0.5
    #: At least this many readings at 1 m (fewer with the square of the distance).
    min_points_at_1m: int = 20_000
    merge_m: float = 0.35
    #: Segment on every k-th pixel of each row and column so that the image is at most this wide
    #: (the cost falls with k squared: 27 ms at 640x480 whole, 6 ms sampled to 320 wide).  The
    #: masks are the sampled ones grown back to the full image.  Not narrower: at 160 pixels a
    #: person 4 m away, half hidden by another, is too few pixels to be found (the crossing of
    #: tests/tracker/test_multi.py: 195 mm against 149 at 320).
    max_width_px: int = 320

    def __post_init__(self) -> None:
        if isinstance(self.max_width_px, bool) or int(self.max_width_px) < 16:
            raise ValueError(f"`max_width_px` must be >= 16, got {self.max_width_px!r}")


@dataclass(frozen=True)
class Person:
    """A person found in a frame: their pixels and where they stand."""

    mask: np.ndarray  # (H, W) bool
    n_points: int
    centroid: np.ndarray  # (3,) float64, camera frame, metres
    height_m: float  # extent along the up direction
    width_m: float  # horizontal extent across the view
    depth_m: float  # extent along the view


def segment_people(
    depth_mm: np.ndarray,
    intrinsics: Intrinsics,
    *,
    floor: Floor | None = None,
    background_mm: np.ndarray | None = None,
    params: PeopleParams = PeopleParams(),
) -> list[Person]:
    """The people in a depth frame (uint16 mm, 0 = no reading), nearest first (module docstring).

    The frame is sampled down to :attr:`PeopleParams.max_width_px` (every k-th pixel) for the
    work; the people's masks and point counts are those of the whole frame."""
    depth_mm = np.asarray(depth_mm)
    if depth_mm.shape != intrinsics.shape or depth_mm.dtype != np.uint16:
        raise ValueError(
            f"`depth_mm` must be {intrinsics.shape} uint16 millimetres, got {depth_mm.shape} {depth_mm.dtype}"
        )
    step = -(-intrinsics.width // params.max_width_px)
    if step == 1:
        return _segment(depth_mm, intrinsics, floor, background_mm, params)
    sampled = Intrinsics(
        intrinsics.fx / step,
        intrinsics.fy / step,
        intrinsics.cx / step,
        intrinsics.cy / step,
        -(-intrinsics.width // step),
        -(-intrinsics.height // step),
    )
    background = None if background_mm is None else np.asarray(background_mm)[::step, ::step]
    people = _segment(depth_mm[::step, ::step], sampled, floor, background, params)
    height, width = intrinsics.shape

    def grown(a: np.ndarray) -> np.ndarray:
        return np.repeat(np.repeat(a, step, axis=0), step, axis=1)[:height, :width]

    # A sampled pixel stands for its block: the block's readings at its depth (no step between).
    sampled_z = grown(depth_mm[::step, ::step]).astype(np.float64)
    near = np.abs(depth_mm - sampled_z) < 1000.0 * params.jump_m * np.maximum(1.0, sampled_z / 2000.0)
    near &= depth_mm > 0
    out = []
    for p in people:
        mask = grown(p.mask) & near
        out.append(replace(p, mask=mask, n_points=int(mask.sum())))
    return out


def _segment(
    depth_mm: np.ndarray,
    intrinsics: Intrinsics,
    floor: Floor | None,
    background_mm: np.ndarray | None,
    params: PeopleParams,
) -> list[Person]:
    """:func:`segment_people` at the resolution given."""
    z = depth_mm.astype(np.float64) / 1000.0
    points = intrinsics.backproject(z).astype(np.float64)
    keep = depth_mm > 0
    up = np.array([0.0, 1.0, 0.0]) if floor is None else floor.normal
    height = points @ up + (0.0 if floor is None else floor.height_m)
    if floor is not None:
        keep &= height > params.floor_band_m
    if background_mm is not None:
        background = np.asarray(background_mm, dtype=np.float64) / 1000.0
        keep &= (background == 0) | (z < background - params.background_m)
    labels, n = _label(np.where(keep, z, 0.0), params.jump_m)
    sizes = np.bincount(labels.ravel(), minlength=n + 1)
    mean_z = np.bincount(labels.ravel(), weights=z.ravel(), minlength=n + 1) / np.maximum(sizes, 1)
    per_m2 = params.min_points_at_1m * (intrinsics.fx * intrinsics.fy) / (525.0 * 525.0)
    expected = per_m2 / np.maximum(mean_z, 0.5) ** 2  # a whole person's readings at that distance
    fragments = [
        label for label in range(1, n + 1) if sizes[label] >= max(MIN_FRAGMENT_POINTS, FRAGMENT_SHARE * expected[label])
    ]
    people = _merged([_describe(labels == label, points, height) for label in fragments], up, params)
    split = [part for p in people for part in _split(p, points, height, up, floor, params)]
    shaped = [
        p
        for p in split
        if p.n_points >= per_m2 / max(float(p.centroid[2]), 0.5) ** 2
        and _person_shaped(p, points, height, floor, params)
    ]
    return sorted(shaped, key=lambda p: float(np.linalg.norm(p.centroid)))


def _describe(mask: np.ndarray, points: np.ndarray, height: np.ndarray) -> Person:
    p = points[mask]
    h = height[mask]
    return Person(
        mask=mask,
        n_points=int(mask.sum()),
        centroid=p.mean(axis=0),
        height_m=float(np.percentile(h, 99.5) - np.percentile(h, 0.5)),
        width_m=float(np.percentile(p[:, 0], 99) - np.percentile(p[:, 0], 1)),
        depth_m=float(np.percentile(p[:, 2], 99) - np.percentile(p[:, 2], 1)),
    )


def _merged(people: list[Person], up: np.ndarray, params: PeopleParams) -> list[Person]:
    """Regions whose places on the floor lie within ``merge_m`` of each other joined (one person
    cut apart; transitively)."""
    if len(people) < 2:
        return people
    centres = np.array([p.centroid for p in people])
    flat = centres - np.outer(centres @ up, up)
    near = np.linalg.norm(flat[:, None] - flat[None], axis=-1) < params.merge_m
    group = list(range(len(people)))

    def root(k: int) -> int:
        while group[k] != k:
            group[k] = group[group[k]]
            k = group[k]
        return k

    for a, b in zip(*np.nonzero(np.triu(near, 1))):
        group[root(int(a))] = root(int(b))
    joined: dict[int, list[Person]] = {}
    for k, person in enumerate(people):
        joined.setdefault(root(k), []).append(person)
    out = []
    for parts in joined.values():
        if len(parts) == 1:
            out.append(parts[0])
            continue
        n = sum(q.n_points for q in parts)
        out.append(
            Person(
                mask=np.logical_or.reduce([q.mask for q in parts]),
                n_points=n,
                centroid=np.sum([q.centroid * q.n_points for q in parts], axis=0) / n,
                height_m=max(q.height_m for q in parts),
                width_m=max(q.width_m for q in parts),
                depth_m=max(q.depth_m for q in parts),
            )
        )
    return out


def _split(
    person: Person, points: np.ndarray, height: np.ndarray, up: np.ndarray, floor: Floor | None, params: PeopleParams
) -> list[Person]:
    """``person`` in two or three parts if it is wider than one person and splits into people no
    wider than that and parts too low to be anyone (k-means over the floor places of its
    readings), else as it is."""
    if person.width_m <= params.max_single_width_m:
        return [person]
    rows, cols = np.nonzero(person.mask)
    p = points[rows, cols]
    flat = p - np.outer(p @ up, up)  # the readings' places on the floor
    for k in (2, 3):
        assignment = _kmeans(flat, k)
        parts = []
        for j in range(k):
            mask = np.zeros_like(person.mask)
            mask[rows[assignment == j], cols[assignment == j]] = True
            parts.append(_describe(mask, points, height))
        single = [
            q.width_m <= params.max_single_width_m and _person_shaped(q, points, height, floor, params) for q in parts
        ]
        if (
            any(single)
            and all(ok or q.height_m < params.min_height_m for ok, q in zip(single, parts))
            and _dips_between(flat, height[rows, cols], assignment, single, params.split_dip_m)
        ):
            return parts
    return [person]


#: Readings within this of the plane between two parts are where they meet (metres).
MEETING_BAND_M = 0.05


def _dips_between(flat: np.ndarray, h: np.ndarray, assignment: np.ndarray, people: list[bool], dip_m: float) -> bool:
    """Whether the readings' tops dip by ``dip_m`` where each two neighbouring parts that are
    ``people`` meet (below the lower of the two parts' tops): two heads side by side, not one
    person with the arms spread, whom the split would cut through the head."""
    centres = np.array([flat[assignment == j].mean(axis=0) for j in range(len(people))])
    axis = centres[-1] - centres[0]
    order = np.argsort(centres @ axis)
    for a, b in zip(order, order[1:]):
        if not (people[a] and people[b]):
            continue  # a person and furniture: nothing to dip
        direction = centres[b] - centres[a]
        direction /= np.linalg.norm(direction)
        offset = (flat - 0.5 * (centres[a] + centres[b])) @ direction
        meeting = h[np.abs(offset) < MEETING_BAND_M]
        tops = [float(np.percentile(h[assignment == j], 99.5)) for j in (a, b)]
        if len(meeting) and min(tops) - float(np.percentile(meeting, 99.5)) < dip_m:
            return False
    return True


def _kmeans(x: np.ndarray, k: int, *, iterations: int = 20) -> np.ndarray:
    """(n,) the cluster of each row of ``x`` (k-means, started from the points spread farthest
    along the first principal axis)."""
    centred = x - x.mean(axis=0)
    axis = np.linalg.svd(centred[:: max(1, len(x) // 2000)], full_matrices=False)[2][0]
    order = np.argsort(centred @ axis)
    centres = x[order[np.linspace(0, len(x) - 1, k + 2)[1:-1].astype(int)]]
    assignment = np.zeros(len(x), dtype=np.int64)
    for _ in range(iterations):
        assignment = np.argmin(((x[:, None, :] - centres[None]) ** 2).sum(-1), axis=1)
        new = np.array([x[assignment == j].mean(axis=0) if (assignment == j).any() else centres[j] for j in range(k)])
        if np.allclose(new, centres):
            break
        centres = new
    return assignment


def _person_shaped(
    person: Person, points: np.ndarray, height: np.ndarray, floor: Floor | None, params: PeopleParams
) -> bool:
    h = height[person.mask]
    # Cut by the image's bottom or top edge (close to the camera: legs or head out of view): what
    # is seen of a person may be short and need not reach the floor.
    cut = bool(person.mask[-CUT_ROWS:].any() or person.mask[:CUT_ROWS].any())
    if not cut and floor is not None and float(np.percentile(h, 0.5)) > params.max_lift_m:
        return False  # floating: a desk top, a shelf, a picture on the wall
    return (
        (params.min_cut_height_m if cut else params.min_height_m) <= person.height_m <= params.max_height_m
        and person.width_m <= params.max_width_m
        and params.min_depth_m <= person.depth_m <= params.max_depth_m
    )


@njit(cache=True)
def _label(z: np.ndarray, jump_m: float) -> tuple[np.ndarray, int]:
    """4-connected regions of the pixels with z > 0, neighbours joined when their depths differ by
    less than ``jump_m`` times max(1, z / 2): (labels (H, W) int32, 0 for none; their count)."""
    height, width = z.shape
    labels = np.zeros((height, width), dtype=np.int32)
    stack = np.empty(height * width, dtype=np.int64)
    n = 0
    for r0 in range(height):
        for c0 in range(width):
            if z[r0, c0] <= 0.0 or labels[r0, c0] != 0:
                continue
            n += 1
            labels[r0, c0] = n
            top = 0
            stack[top] = r0 * width + c0
            top += 1
            while top > 0:
                top -= 1
                r, c = divmod(stack[top], width)
                here = z[r, c]
                limit = jump_m * max(1.0, here / 2.0)
                for dr, dc in ((1, 0), (-1, 0), (0, 1), (0, -1)):
                    rr, cc = r + dr, c + dc
                    if 0 <= rr < height and 0 <= cc < width and labels[rr, cc] == 0:
                        there = z[rr, cc]
                        if there > 0.0 and abs(there - here) < limit:
                            labels[rr, cc] = n
                            stack[top] = rr * width + cc
                            top += 1
    return labels, n


def person_readings(
    depth_mm: np.ndarray,
    people: Sequence[Person],
    index: int,
    *,
    grow_px: int = 2,
    margin: float = 0.1,
    ahead_m: float = 0.6,
    behind_m: float = 0.25,
) -> np.ndarray:
    """``depth_mm`` for a tracker that follows ``people[index]``: the readings around them.

    Alone in view, the whole frame (the tracker then works as on one person, exactly).  With
    others, their readings go (their pixels grown by ``grow_px``: the mixed pixels at their
    outline), and of the rest those within the person's box in the image (grown by ``margin`` of
    its size) and from ``ahead_m`` in front of their nearest reading to ``behind_m`` behind their
    farthest stay (what is left of the others, farther off, goes too).  So what segmentation gave
    no one but belongs to the person stays (an arm reaching forward that a depth step cut off, the
    soles taken with the floor): the tracker's own preparation and body graph (paper Sect. 2)
    tell the person from the rest."""
    import cv2

    if len(people) == 1:
        return depth_mm
    person = people[index]
    rows, cols = np.nonzero(person.mask)
    if len(rows) == 0:
        return np.zeros_like(depth_mm)
    pad_r = int(np.ceil(margin * (rows.max() - rows.min() + 1)))
    pad_c = int(np.ceil(margin * (cols.max() - cols.min() + 1)))
    box = np.zeros(depth_mm.shape, dtype=bool)
    box[max(0, rows.min() - pad_r) : rows.max() + pad_r + 1, max(0, cols.min() - pad_c) : cols.max() + pad_c + 1] = True
    z = depth_mm[rows, cols]
    keep = box & (depth_mm >= int(z.min()) - 1000 * ahead_m) & (depth_mm <= int(z.max()) + 1000 * behind_m)
    others = np.logical_or.reduce([p.mask for k, p in enumerate(people) if k != index])
    size = 2 * grow_px + 1
    keep &= ~cv2.dilate(others.astype(np.uint8), np.ones((size, size), np.uint8)).astype(bool)
    return np.where(keep, depth_mm, 0).astype(depth_mm.dtype)


def person_only(recording: Recording, index: int = 0, *, params: PeopleParams = PeopleParams()) -> Recording:
    """``recording`` with each frame's readings restricted to its ``index``-th person, nearest
    first (0: the nearest; a frame with fewer people is empty), for a tracker that follows one.

    The floor comes from the background frame, or without one from the first frame.

    Raises
    ------
    ValueError
        A negative ``index``, or no floor in view (:func:`depthpose.tracker.floor.estimate_floor`).
    """
    if index < 0:
        raise ValueError(f"`index` must be >= 0 (0: the nearest person), got {index}")
    scene = recording.background if recording.background is not None else recording.depth[0]
    floor = estimate_floor(scene, recording.intrinsics)
    depth = np.zeros_like(recording.depth)
    for k in range(len(recording)):
        found = segment_people(
            recording.depth[k], recording.intrinsics, floor=floor, background_mm=recording.background, params=params
        )
        if index < len(found):
            depth[k] = person_readings(recording.depth[k], found, index)
    return replace(recording, depth=depth, meta={**recording.meta, "person": index})
