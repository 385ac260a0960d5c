"""The body graph of a depth frame: pixels as nodes, 3D neighbour distances as edges (Sect. 3.2).

Strategy: nodes are the mask pixels in row-major order; each node links to those of its 8
pixel-grid neighbours whose 3D distance is below a threshold (a longer step is a depth
discontinuity: an arm in front of the torso, or two legs).  Union-find gives the connected
components; small components (noise) are dropped, the largest is taken as the torso, and
every other component is linked to the torso by one edge between their closest pair of
points, so that the geodesic extrema of :mod:`depthpose.tracker.extrema` reach a hand or a
forearm that a depth jump separated from the body.  All graphs are undirected, stored in
CSR form with each edge once in each direction.

The closest pair is exact and cheap without a kd-tree (building one over a 15,000-point
torso costs more than the whole graph): the closest pair of the two components' boundary
nodes (pixels with a missing neighbour; usually the true closest pair) bounds the distance
``D``; only torso points within ``D`` of the component's bounding box, and component points
within ``D`` of those, can do better, and these few are compared pair by pair.

References
----------
M. Baak et al., "A Data-Driven Approach for Real-Time Full Body Pose Reconstruction from a
Depth Camera", ICCV 2011, Sect. 3.2.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from depthpose._jit import njit
from depthpose.camera import Intrinsics

#: The default edge threshold (metres), see :attr:`GraphParams.max_edge_m`.
DEFAULT_MAX_EDGE_M = 0.06


@dataclass(frozen=True, slots=True)
class GraphParams:
    """Parameters of :func:`build_body_graph`, all in one place."""

    #: Neighbouring pixels are linked when their 3D distance is below this (metres).  At
    #: 176x144 (SR4000, f = 220 px) a pixel 3 m away spans 1.4 cm, 2 cm along a diagonal;
    #: 6 cm admits surfaces slanted up to ~70 degrees to the line of sight while a hand held
    #: 10 cm or more in front of the chest stays apart.  Coarser images need a larger value,
    #: see :meth:`for_camera`.
    max_edge_m: float = DEFAULT_MAX_EDGE_M
    #: Components with fewer nodes than ``max(min_component_nodes, min_component_fraction *
    #: number of nodes)`` are noise and dropped.  A hand 3 m away covers ~50 pixels at
    #: 176x144, ~12 at 88x72; the fraction keeps the rule independent of the resolution.
    min_component_nodes: int = 8
    min_component_fraction: float = 0.005
    #: A kept component whose closest point is farther than this from the torso is another
    #: object (a second person, a chair) and dropped instead of joined (metres).  The paper
    #: joins every component.  On the real Kinect frames a hand held 0.45 m in front of the
    #: chest, its forearm hidden, is 0.36 m from the torso; a second person standing beside
    #: and 0.7 m behind the actor is 0.50 m away.
    max_join_m: float = 0.4

    def __post_init__(self) -> None:
        for name in ("max_edge_m", "max_join_m"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"`{name}` must be a positive number of metres, got {value!r}")
        if self.min_component_nodes < 1:
            raise ValueError(f"`min_component_nodes` must be >= 1, got {self.min_component_nodes!r}")
        if not 0.0 <= self.min_component_fraction < 1.0:
            raise ValueError(f"`min_component_fraction` must be in [0, 1), got {self.min_component_fraction!r}")

    @classmethod
    def for_camera(
        cls, intrinsics: Intrinsics, *, distance_m: float = 3.0, pixels: float = 3.0, **overrides
    ) -> GraphParams:
        """Parameters whose edge threshold suits the camera's resolution.

        ``max_edge_m = max(0.06, pixels * diagonal pixel footprint at distance_m)``: at
        88x72 (f = 110 px) and 3 m this is 11.6 cm, at 176x144 and finer it stays 6 cm.
        """
        footprint = math.sqrt(2.0) * distance_m / min(intrinsics.fx, intrinsics.fy)
        overrides.setdefault("max_edge_m", max(DEFAULT_MAX_EDGE_M, pixels * footprint))
        return cls(**overrides)


@dataclass(frozen=True, slots=True)
class DepthGraph:
    """An undirected weighted graph over depth pixels, CSR form.

    The neighbours of node ``i`` are ``indices[indptr[i]:indptr[i + 1]]`` with edge lengths
    ``weights[...]`` (metres); every edge is stored in both directions.
    """

    indptr: np.ndarray  # (n + 1,) int64
    indices: np.ndarray  # (m,) int32
    weights: np.ndarray  # (m,) float64, 3D distance in metres
    node_pixel: np.ndarray  # (n, 2) int32, (row, col) of each node
    node_point: np.ndarray  # (n, 3) float32, camera-frame point of each node

    @property
    def n_nodes(self) -> int:
        return int(self.node_pixel.shape[0])

    @property
    def n_edges(self) -> int:
        """Undirected edges (each stored twice)."""
        return int(self.indices.shape[0]) // 2


@dataclass(frozen=True, slots=True)
class BodyGraph:
    """The body graph of a frame after components are dropped and joined (Sect. 3.2)."""

    graph: DepthGraph  # the kept nodes, renumbered, with the join edges added
    mask: np.ndarray  # (H, W) bool, pixels of the kept nodes
    component: np.ndarray  # (n,) int32, kept component of each node; 0 = the torso
    joins: np.ndarray  # (k, 2) int32 node pairs (torso node, other node) of the join edges
    join_lengths: np.ndarray  # (k,) float64, metres
    n_components: int  # connected components before dropping any
    n_dropped_nodes: int  # nodes of the dropped components
    #: (H, W) bool, pixels of the components dropped as another object (farther than
    #: ``max_join_m`` from the torso: a second person, a chair), not as noise
    elsewhere: np.ndarray


def pixel_graph(points: np.ndarray, mask: np.ndarray, *, max_edge_m: float = DEFAULT_MAX_EDGE_M) -> DepthGraph:
    """The 8-neighbour pixel graph of the masked points (paper Sect. 3.2).

    Parameters
    ----------
    points : (H, W, 3) float32
        Camera-frame points in metres (read where ``mask``).
    mask : (H, W) bool
        The body pixels; they become the nodes in row-major order.
    max_edge_m : float
        Neighbours are linked when their 3D distance is strictly below this.

    Returns
    -------
    DepthGraph
    """
    points, mask = _check_points_mask(points, mask)
    if not (math.isfinite(max_edge_m) and max_edge_m > 0.0):
        raise ValueError(f"`max_edge_m` must be a positive number of metres, got {max_edge_m!r}")
    node_index = np.full(mask.shape, -1, dtype=np.int32)
    n = int(np.count_nonzero(mask))
    node_pixel = np.empty((n, 2), dtype=np.int32)
    node_point = np.empty((n, 3), dtype=np.float32)
    if not _number_nodes(mask, points, node_index, node_pixel, node_point):
        raise ValueError("`points` must be finite at every `mask` pixel")
    indptr, indices, weights = _edges(node_index, node_pixel, node_point, max_edge_m * max_edge_m)
    return DepthGraph(indptr, indices, weights, node_pixel, node_point)


def connected_components(graph: DepthGraph) -> tuple[np.ndarray, np.ndarray]:
    """Connected components by union-find (paper Sect. 3.2).

    Parameters
    ----------
    graph : DepthGraph

    Returns
    -------
    labels : (n,) int32
        Component of each node, numbered by decreasing size (0 = the largest; equal sizes
        in the order of their first node).
    sizes : (k,) int64
        Nodes per component, decreasing.
    """
    parent = np.arange(graph.n_nodes, dtype=np.int32)
    labels = np.empty(graph.n_nodes, dtype=np.int32)
    counts = np.zeros(graph.n_nodes, dtype=np.int64)
    k = _union_find(graph.indptr, graph.indices, parent, labels, counts)
    # labels number the components by their first node; renumber by decreasing size
    order = np.argsort(-counts[:k], kind="stable")
    rank = np.empty(k, dtype=np.int32)
    rank[order] = np.arange(k, dtype=np.int32)
    return rank[labels], counts[order]


def build_body_graph(points: np.ndarray, mask: np.ndarray, *, params: GraphParams = GraphParams()) -> BodyGraph:
    """The joined body graph of a prepared frame (paper Sect. 3.2).

    Builds :func:`pixel_graph`, finds :func:`connected_components`, drops components smaller
    than the size threshold, takes the largest as the torso and links every other kept
    component to it by one edge between their closest pair of points (3D distance, see the
    module docstring); components farther than ``params.max_join_m`` are dropped.  The kept
    nodes are renumbered in row-major order.

    Parameters
    ----------
    points : (H, W, 3) float32
        Camera-frame points in metres, e.g. :attr:`PreparedFrame.points`.
    mask : (H, W) bool
        The body pixels, e.g. :attr:`PreparedFrame.mask`.
    params : GraphParams

    Returns
    -------
    BodyGraph
        With a connected ``graph``; empty (0 nodes) when ``mask`` is empty.
    """
    raw = pixel_graph(points, mask, max_edge_m=params.max_edge_m)
    n = raw.n_nodes
    if n == 0:
        return BodyGraph(
            raw,
            np.zeros(mask.shape, bool),
            np.zeros(0, np.int32),
            np.zeros((0, 2), np.int32),
            np.zeros(0, np.float64),
            0,
            0,
            np.zeros(mask.shape, bool),
        )
    labels, sizes = connected_components(raw)
    min_size = max(params.min_component_nodes, int(math.ceil(params.min_component_fraction * n)))
    keep_component = sizes >= min_size
    keep_component[0] = True  # the torso is kept whatever its size

    torso_nodes = np.flatnonzero(labels == 0)
    boundary = np.diff(raw.indptr) < 8  # a missing neighbour: off the mask or cut
    joins_old, lengths, far = [], [], []
    for comp in np.flatnonzero(keep_component[1:]) + 1:
        a, b, d2 = _closest_pair(raw.node_point, torso_nodes, np.flatnonzero(labels == comp), boundary)
        length = math.sqrt(d2)
        if length > params.max_join_m:
            keep_component[comp] = False
            far.append(comp)
            continue
        joins_old.append((a, b))
        lengths.append(length)

    if keep_component.all() and not joins_old:  # one component: the graph as it is
        return BodyGraph(
            graph=raw,
            mask=mask.copy(),
            component=np.zeros(n, np.int32),
            joins=np.zeros((0, 2), np.int32),
            join_lengths=np.zeros(0, np.float64),
            n_components=1,
            n_dropped_nodes=0,
            elsewhere=np.zeros(mask.shape, bool),
        )
    keep_node = keep_component[labels]
    new_index = np.full(n, -1, dtype=np.int32)
    new_index[keep_node] = np.arange(int(np.count_nonzero(keep_node)), dtype=np.int32)
    joins = new_index[np.asarray(joins_old, dtype=np.int64).reshape(-1, 2)].astype(np.int32)
    join_lengths = np.asarray(lengths, dtype=np.float64)

    n_new = int(np.count_nonzero(keep_node))
    degree = np.zeros(n_new, dtype=np.int64)
    _compact_degree(raw.indptr, new_index, joins, degree)
    indptr = np.zeros(n_new + 1, dtype=np.int64)
    np.cumsum(degree, out=indptr[1:])
    indices = np.empty(indptr[-1], dtype=np.int32)
    weights = np.empty(indptr[-1], dtype=np.float64)
    _compact_fill(raw.indptr, raw.indices, raw.weights, new_index, joins, join_lengths, indptr, indices, weights)
    graph = DepthGraph(indptr, indices, weights, raw.node_pixel[keep_node], raw.node_point[keep_node])

    kept_labels = labels[keep_node]
    renumber = np.cumsum(keep_component) - 1  # kept components stay in size order
    body_mask = np.zeros(mask.shape, dtype=bool)
    body_mask[graph.node_pixel[:, 0], graph.node_pixel[:, 1]] = True
    elsewhere = np.zeros(mask.shape, dtype=bool)
    far_pixels = raw.node_pixel[np.isin(labels, far)]
    elsewhere[far_pixels[:, 0], far_pixels[:, 1]] = True
    return BodyGraph(
        graph=graph,
        mask=body_mask,
        component=renumber[kept_labels].astype(np.int32),
        joins=joins,
        join_lengths=join_lengths,
        n_components=int(sizes.size),
        n_dropped_nodes=n - n_new,
        elsewhere=elsewhere,
    )


def _check_points_mask(points, mask) -> tuple[np.ndarray, np.ndarray]:
    if not isinstance(mask, np.ndarray) or mask.ndim != 2 or mask.dtype != np.bool_:
        got = f"{mask.shape} {mask.dtype}" if isinstance(mask, np.ndarray) else type(mask).__name__
        raise ValueError(f"`mask` must be an (H, W) bool image, got {got}")
    if not isinstance(points, np.ndarray) or points.shape != mask.shape + (3,):
        got = points.shape if isinstance(points, np.ndarray) else type(points).__name__
        raise ValueError(f"`points` must be (H, W, 3) matching `mask` {mask.shape}, got {got}")
    return np.ascontiguousarray(points, dtype=np.float32), np.ascontiguousarray(mask)


# The 8 neighbour offsets (row, col).
_DR = np.array([-1, -1, -1, 0, 0, 1, 1, 1], dtype=np.int64)
_DC = np.array([-1, 0, 1, -1, 1, -1, 0, 1], dtype=np.int64)


@njit(cache=True)
def _number_nodes(mask, points, node_index, node_pixel, node_point):
    """Fills the node arrays; returns False when a masked point is not finite."""
    finite = True
    n = 0
    for r in range(mask.shape[0]):
        for c in range(mask.shape[1]):
            if mask[r, c]:
                node_index[r, c] = n
                node_pixel[n, 0] = r
                node_pixel[n, 1] = c
                for k in range(3):
                    x = points[r, c, k]
                    finite &= np.isfinite(x)
                    node_point[n, k] = x
                n += 1
    return finite


@njit(cache=True)
def _edge_length_sq(node_point, a, b):
    dx = np.float64(node_point[a, 0]) - np.float64(node_point[b, 0])
    dy = np.float64(node_point[a, 1]) - np.float64(node_point[b, 1])
    dz = np.float64(node_point[a, 2]) - np.float64(node_point[b, 2])
    return dx * dx + dy * dy + dz * dz


@njit(cache=True)
def _edges(node_index, node_pixel, node_point, max_sq):
    """The CSR edges (indptr, indices, weights) of each node to its 8 neighbours nearer than
    ``sqrt(max_sq)``, in the order of the neighbour offsets, in one pass over the nodes."""
    h, w = node_index.shape
    n = node_pixel.shape[0]
    neighbour = np.empty((n, 8), dtype=np.int32)
    length = np.empty((n, 8))
    indptr = np.zeros(n + 1, dtype=np.int64)
    for a in range(n):
        r, c = node_pixel[a, 0], node_pixel[a, 1]
        m = 0
        for k in range(8):
            i, j = r + _DR[k], c + _DC[k]
            if 0 <= i < h and 0 <= j < w:
                b = node_index[i, j]
                if b >= 0:
                    d2 = _edge_length_sq(node_point, a, b)
                    if d2 < max_sq:
                        neighbour[a, m] = b
                        length[a, m] = math.sqrt(d2)
                        m += 1
        indptr[a + 1] = indptr[a] + m
    indices = np.empty(indptr[n], dtype=np.int32)
    weights = np.empty(indptr[n], dtype=np.float64)
    for a in range(n):
        lo = indptr[a]
        for m in range(indptr[a + 1] - lo):
            indices[lo + m] = neighbour[a, m]
            weights[lo + m] = length[a, m]
    return indptr, indices, weights


@njit(cache=True)
def _closest_pair(points, first, second, boundary):
    """Nodes (a, b) of ``first`` x ``second`` at the smallest 3D distance, and its square."""
    a, b, d2 = _closest_pair_brute(points, first[boundary[first]], second[boundary[second]])
    if a < 0:  # a side without boundary nodes: cannot happen for a
        return _closest_pair_brute(points, first, second)  # finite component, but stay exact
    bound = math.sqrt(d2)
    near_first = _near_box(points, first, second, bound)
    near_second = _near_box(points, second, near_first, bound)
    a2, b2, d2_near = _closest_pair_brute(points, near_first, near_second)
    if d2_near < d2:
        return a2, b2, d2_near
    return a, b, d2


@njit(cache=True)
def _near_box(points, nodes, others, margin):
    """The ``nodes`` within ``margin`` of the bounding box of ``others``."""
    lo = np.full(3, np.inf)
    hi = np.full(3, -np.inf)
    for b in others:
        for k in range(3):
            lo[k] = min(lo[k], points[b, k])
            hi[k] = max(hi[k], points[b, k])
    keep = np.empty(nodes.shape[0], dtype=np.int64)
    m = 0
    for a in nodes:
        inside = True
        for k in range(3):
            inside &= lo[k] - margin <= points[a, k] <= hi[k] + margin
        if inside:
            keep[m] = a
            m += 1
    return keep[:m]


@njit(cache=True)
def _closest_pair_brute(points, first, second):
    best_a, best_b, best = -1, -1, np.inf
    for a in first:
        ax, ay, az = np.float64(points[a, 0]), np.float64(points[a, 1]), np.float64(points[a, 2])
        for b in second:
            dx = np.float64(points[b, 0]) - ax
            dy = np.float64(points[b, 1]) - ay
            dz = np.float64(points[b, 2]) - az
            d2 = dx * dx + dy * dy + dz * dz
            if d2 < best:
                best_a, best_b, best = a, b, d2
    return best_a, best_b, best


@njit(cache=True)
def _find(parent, a):
    root = a
    while parent[root] != root:
        root = parent[root]
    while parent[a] != root:  # path compression
        nxt = parent[a]
        parent[a] = root
        a = nxt
    return root


@njit(cache=True)
def _union_find(indptr, indices, parent, labels, counts):
    """Union of every edge, then labels by first node; returns the number of components."""
    for a in range(parent.shape[0]):
        for e in range(indptr[a], indptr[a + 1]):
            b = indices[e]
            if b > a:
                ra, rb = _find(parent, a), _find(parent, b)
                if ra != rb:  # the smaller index becomes the root: roots come first
                    if ra < rb:
                        parent[rb] = ra
                    else:
                        parent[ra] = rb
    k = 0
    for a in range(parent.shape[0]):
        root = _find(parent, a)  # root <= a, so its label is already set
        if root == a:
            labels[a] = k
            k += 1
        else:
            labels[a] = labels[root]
        counts[labels[a]] += 1
    return k


@njit(cache=True)
def _compact_degree(indptr, new_index, joins, degree):
    for a in range(new_index.shape[0]):
        if new_index[a] >= 0:
            degree[new_index[a]] = indptr[a + 1] - indptr[a]
    for k in range(joins.shape[0]):
        degree[joins[k, 0]] += 1
        degree[joins[k, 1]] += 1


@njit(cache=True)
def _compact_fill(old_indptr, old_indices, old_weights, new_index, joins, join_lengths, indptr, indices, weights):
    fill = indptr[:-1].copy()
    for a in range(new_index.shape[0]):
        na = new_index[a]
        if na < 0:
            continue
        for e in range(old_indptr[a], old_indptr[a + 1]):
            indices[fill[na]] = new_index[old_indices[e]]  # same component, hence kept
            weights[fill[na]] = old_weights[e]
            fill[na] += 1
    for k in range(joins.shape[0]):
        u, v = joins[k, 0], joins[k, 1]
        indices[fill[u]] = v
        weights[fill[u]] = join_lengths[k]
        fill[u] += 1
        indices[fill[v]] = u
        weights[fill[v]] = join_lengths[k]
        fill[v] += 1
