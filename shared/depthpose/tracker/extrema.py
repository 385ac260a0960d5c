"""Geodesic extrema of the body graph by an incremental Dijkstra (paper Sect. 3.2, Fig. 3).

Strategy: Dijkstra from a source near the centroid gives every node's geodesic distance;
the farthest node is the first extremum e1.  Instead of restarting from all sources for
e2, e1 becomes one more source: its distance is set to 0 and Dijkstra runs again on the
same distance array, pushing a node only when its distance strictly decreases.  A pass
therefore touches only the nodes now closer to the new source than to all earlier ones
(the region around a limb tip), and the distance array always equals that of a
multi-source Dijkstra from every source so far.  The farthest node is the next extremum.

The kernel is a binary heap with lazy deletion (a node may sit in the heap several
times; stale entries are skipped) on the CSR arrays of :class:`DepthGraph`.

References
----------
M. Baak et al., "A Data-Driven Approach for Real-Time Full Body Pose Reconstruction from a
Depth Camera", ICCV 2011, Sect. 3.2 and Fig. 3.
"""

from __future__ import annotations

import heapq
from dataclasses import dataclass

import numpy as np

from depthpose._jit import njit
from depthpose.tracker.graph import DepthGraph


@dataclass(frozen=True, slots=True)
class GeodesicExtrema:
    """The first ``k`` geodesic extrema of a graph, in the order they were found."""

    nodes: np.ndarray  # (k,) int64, graph nodes e1..ek
    pixels: np.ndarray  # (k, 2) int32, (row, col) of each extremum
    points: np.ndarray  # (k, 3) float32, camera-frame points of each extremum
    distances: np.ndarray  # (k,) float64, geodesic distance of e_i to the sources s, e1..e_(i-1)
    visits: np.ndarray  # (k,) int64, nodes settled by the pass that found e_(i+1);
    #   pass 0 is the full Dijkstra from s
    source: int  # the first source s
    geodesic: np.ndarray  # (n,) float64, distance of every node to the sources of the last
    #   pass; inf where unreachable


def geodesic_extrema(
    graph: DepthGraph,
    *,
    n: int = 20,
    source: int | None = None,
    eligible: np.ndarray | None = None,
    cut: np.ndarray | None = None,
) -> GeodesicExtrema:
    """The first ``n`` geodesic extrema by the incremental Dijkstra (paper Sect. 3.2).

    Parameters
    ----------
    graph : DepthGraph
        Usually :attr:`BodyGraph.graph` (connected).
    n : int
        How many extrema.  Fewer are returned when fewer nodes are reachable from the
        source with a positive distance (every reachable node already is a source, or sits
        at distance 0 of one): the search stops there.  Unreachable nodes are never extrema.
    source : int or None
        The first source node; default: the node nearest to the centroid of all nodes.
    eligible : (n_nodes,) bool or None
        Nodes that may be chosen as extrema (default all).  The others still carry geodesic
        distances.
    cut : (n_nodes,) bool or None
        Nodes where the body leaves the view (the image border): sources from the start, with
        the first one, so that no node near a cut is an extremum.  A body cut off by the
        frame (legs out of view, a close upper body) ends there without an extremity, and
        only excluding the border itself would make the row beside it the extremum.

    Returns
    -------
    GeodesicExtrema

    Examples
    --------
    >>> import numpy as np
    >>> from depthpose.tracker.graph import pixel_graph
    >>> mask = np.zeros((5, 9), bool); mask[2, :] = True            # a line of 9 pixels
    >>> cols = np.arange(9, dtype=np.float32)
    >>> points = np.zeros((5, 9, 3), np.float32); points[..., 0] = cols / 32   # exact steps
    >>> ex = geodesic_extrema(pixel_graph(points, mask, max_edge_m=0.05), n=3)
    >>> ex.pixels[:, 1].tolist(), ex.source                         # both ends, then a midpoint
    ([0, 8, 2], 4)
    """
    return _extrema(graph, n, source, eligible, cut, restart=False)


def restarting_geodesic_extrema(
    graph: DepthGraph,
    *,
    n: int = 20,
    source: int | None = None,
    eligible: np.ndarray | None = None,
    cut: np.ndarray | None = None,
) -> GeodesicExtrema:
    """The baseline of paper Fig. 3: a full multi-source Dijkstra from all sources per pass.

    Same parameters and result as :func:`geodesic_extrema` (identical extrema up to ties);
    ``visits`` counts the nodes each full pass settles, for the comparison.
    """
    return _extrema(graph, n, source, eligible, cut, restart=True)


def multi_source_dijkstra_reference(graph: DepthGraph, sources) -> np.ndarray:
    """Geodesic distance of every node to the nearest of ``sources``: pure Python, for tests.

    Parameters
    ----------
    graph : DepthGraph
    sources : sequence of int

    Returns
    -------
    (n,) float64
        ``inf`` for nodes that no source reaches.
    """
    dist = [float("inf")] * graph.n_nodes
    heap = []
    for s in sources:
        dist[int(s)] = 0.0
        heap.append((0.0, int(s)))
    heapq.heapify(heap)
    indptr, indices, weights = graph.indptr.tolist(), graph.indices.tolist(), graph.weights.tolist()
    while heap:
        d, a = heapq.heappop(heap)
        if d > dist[a]:
            continue
        for e in range(indptr[a], indptr[a + 1]):
            b, nd = indices[e], d + weights[e]
            if nd < dist[b]:
                dist[b] = nd
                heapq.heappush(heap, (nd, b))
    return np.array(dist, dtype=np.float64)


def _node_mask(mask: np.ndarray | None, n_nodes: int, name: str, default: bool) -> np.ndarray:
    if mask is None:
        return np.full(n_nodes, default, dtype=np.bool_)
    mask = np.ascontiguousarray(mask, dtype=np.bool_)
    if mask.shape != (n_nodes,):
        raise ValueError(f"`{name}` must be ({n_nodes},) bool, got {mask.shape}")
    return mask


def _extrema(
    graph: DepthGraph,
    n: int,
    source: int | None,
    eligible: np.ndarray | None,
    cut: np.ndarray | None,
    *,
    restart: bool,
) -> GeodesicExtrema:
    if not isinstance(graph, DepthGraph):
        raise TypeError(f"`graph` must be a DepthGraph, got {type(graph)!r}")
    if int(n) != n or n < 1:
        raise ValueError(f"`n` must be a positive integer, got {n!r}")
    n_nodes = graph.n_nodes
    if n_nodes == 0:
        raise ValueError("`graph` has no nodes")
    if source is None:
        source = nearest_node(graph, graph.node_point.mean(axis=0, dtype=np.float64))
    elif not 0 <= int(source) < n_nodes:
        raise ValueError(f"`source` must be a node index in [0, {n_nodes}), got {source!r}")
    eligible = _node_mask(eligible, n_nodes, "eligible", True)
    first_sources = np.flatnonzero(_node_mask(cut, n_nodes, "cut", False)).astype(np.int64)
    first_sources = np.concatenate([np.array([int(source)], dtype=np.int64), first_sources])
    nodes = np.empty(int(n), dtype=np.int64)
    distances = np.empty(int(n), dtype=np.float64)
    visits = np.empty(int(n), dtype=np.int64)
    dist = np.empty(n_nodes, dtype=np.float64)
    # lazy-deletion heap: at most one entry per successful relaxation plus one per source,
    # and the sentinel slot
    capacity = graph.indices.shape[0] + n_nodes + first_sources.shape[0] + 2
    heap_key = np.empty(capacity, dtype=np.float64)
    heap_node = np.empty(capacity, dtype=np.int64)
    k = _extrema_kernel(
        graph.indptr,
        graph.indices,
        graph.weights,
        first_sources,
        restart,
        eligible,
        dist,
        heap_key,
        heap_node,
        nodes,
        distances,
        visits,
    )
    nodes, distances, visits = nodes[:k], distances[:k], visits[:k]
    return GeodesicExtrema(
        nodes=nodes,
        pixels=graph.node_pixel[nodes],
        points=graph.node_point[nodes],
        distances=distances,
        visits=visits,
        source=int(source),
        geodesic=dist,
    )


def nearest_node(graph: DepthGraph, point) -> int:
    """The node whose point is nearest (3D) to ``point`` (3,) in metres."""
    point = np.asarray(point, dtype=np.float64).reshape(3)
    if graph.n_nodes == 0 or not np.isfinite(point).all():
        raise ValueError(f"`point` must be finite and `graph` non-empty, got {point} and {graph.n_nodes} nodes")
    return int(_nearest(graph.node_point, point))


# The heap: keys and nodes in two arrays, a binary min-heap over ``key[:size]`` with
# ``key[size] = inf`` as a sentinel, so the sift-down picks the smaller child without a
# bounds branch (the comparisons of a heap are unpredictable; a branch-free choice of the
# child made the whole Dijkstra ~1.5x faster).  Capacity: pushes + 2.


@njit(cache=True, inline="always")
def _heap_push(key, node, size, k, v):
    """Inserts (k, v) into the heap of ``size`` entries; returns the new size."""
    i = size
    while i > 0:
        parent = (i - 1) >> 1
        if key[parent] <= k:
            break
        key[i] = key[parent]
        node[i] = node[parent]
        i = parent
    key[i] = k
    node[i] = v
    key[size + 1] = np.inf
    return size + 1


@njit(cache=True)
def _relax(indptr, indices, weights, dist, key, node, size):
    """Dijkstra from the heap's entries on ``dist``; returns the number of nodes settled."""
    settled = 0
    while size > 0:
        d, a = key[0], node[0]
        # pop: move the last entry to the root and sift it down
        size -= 1
        k, v = key[size], node[size]
        key[size] = np.inf
        i = 0
        while True:
            child = 2 * i + 1
            if child >= size:
                break
            child += np.int64(key[child + 1] < key[child])
            if key[child] >= k:
                break
            key[i] = key[child]
            node[i] = node[child]
            i = child
        if size > 0:
            key[i] = k
            node[i] = v
        if d > dist[a]:
            continue  # stale entry (lazy deletion)
        settled += 1
        for e in range(indptr[a], indptr[a + 1]):
            b = indices[e]
            nd = d + weights[e]
            if nd < dist[b]:
                dist[b] = nd
                size = _heap_push(key, node, size, nd, b)
    return settled


@njit(cache=True)
def _nearest(points, p):
    best, best_d = 0, np.inf
    for a in range(points.shape[0]):
        dx, dy, dz = points[a, 0] - p[0], points[a, 1] - p[1], points[a, 2] - p[2]
        d = dx * dx + dy * dy + dz * dz
        if d < best_d:
            best, best_d = a, d
    return best


@njit(cache=True)
def _farthest(dist, eligible):
    """The eligible node of largest finite distance (lowest index on ties), -1 if none is positive."""
    best_d = 0.0
    for a in range(dist.shape[0]):  # branch-free max, then its first node
        d = dist[a]
        best_d = max(best_d, d if d < np.inf and eligible[a] else 0.0)
    if best_d == 0.0:
        return -1
    for a in range(dist.shape[0]):
        if dist[a] == best_d and eligible[a]:
            return a
    return -1


@njit(cache=True)
def _extrema_kernel(
    indptr, indices, weights, first_sources, restart, eligible, dist, heap_key, heap_node, nodes, distances, visits
):
    dist[:] = np.inf
    size = 0
    for s in first_sources:
        dist[s] = 0.0
        size = _heap_push(heap_key, heap_node, size, 0.0, s)
    visits[0] = _relax(indptr, indices, weights, dist, heap_key, heap_node, size)
    for i in range(nodes.shape[0]):
        e = _farthest(dist, eligible)
        if e < 0:
            return i
        nodes[i] = e
        distances[i] = dist[e]
        if i + 1 == nodes.shape[0]:
            break
        if restart:  # baseline: all sources, from scratch
            dist[:] = np.inf
            size = 0
            for s in first_sources:
                dist[s] = 0.0
                size = _heap_push(heap_key, heap_node, size, 0.0, s)
            for j in range(i + 1):
                dist[nodes[j]] = 0.0
                size = _heap_push(heap_key, heap_node, size, 0.0, nodes[j])
        else:  # incremental: the new extremum joins the sources
            dist[e] = 0.0
            size = _heap_push(heap_key, heap_node, 0, 0.0, e)
        visits[i + 1] = _relax(indptr, indices, weights, dist, heap_key, heap_node, size)
    return nodes.shape[0]
