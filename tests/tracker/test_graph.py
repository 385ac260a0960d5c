"""The body graph (paper Sect. 3.2): edges, union-find components, dropping and joining."""

from __future__ import annotations

import itertools

import numpy as np
import numpy.testing as npt
import pytest
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components as scipy_components

from depthpose.camera import SR4000
from depthpose.tracker.graph import (
    DEFAULT_MAX_EDGE_M,
    BodyGraph,
    DepthGraph,
    GraphParams,
    build_body_graph,
    connected_components,
    pixel_graph,
)


def flat_points(shape, *, z=2.0, spacing=0.01):
    """A fronto-parallel plane: points 1 cm apart at depth ``z``."""
    points = np.zeros(shape + (3,), np.float32)
    points[..., 0], points[..., 1] = np.meshgrid(np.arange(shape[1]) * spacing, np.arange(shape[0]) * spacing)
    points[..., 2] = z
    return points


def as_sparse(graph: DepthGraph) -> sp.csr_matrix:
    n = graph.n_nodes
    return sp.csr_matrix((graph.weights, graph.indices, graph.indptr), shape=(n, n))


def reference_edges(points, mask, max_edge_m):
    """Brute force: {(pixel a, pixel b): length} of every 8-neighbour pair below the threshold."""
    edges = {}
    h, w = mask.shape
    for r, c in zip(*np.nonzero(mask)):
        for dr, dc in itertools.product((-1, 0, 1), repeat=2):
            i, j = r + dr, c + dc
            if (dr or dc) and 0 <= i < h and 0 <= j < w and mask[i, j]:
                length = float(np.linalg.norm(points[r, c].astype(np.float64) - points[i, j]))
                if length < max_edge_m:
                    edges[(r, c), (i, j)] = length
    return edges


def graph_edges(graph: DepthGraph):
    edges = {}
    for a in range(graph.n_nodes):
        for e in range(graph.indptr[a], graph.indptr[a + 1]):
            b = graph.indices[e]
            edges[tuple(graph.node_pixel[a]), tuple(graph.node_pixel[b])] = float(graph.weights[e])
    return edges


def test_pixel_graph_matches_brute_force():
    rng = np.random.default_rng(4)
    shape = (20, 25)
    mask = rng.random(shape) < 0.8
    points = flat_points(shape)
    points[..., 2] += rng.normal(0, 0.03, shape).astype(np.float32)  # some steps exceed 6 cm
    graph = pixel_graph(points, mask, max_edge_m=0.06)
    expected = reference_edges(points, mask, 0.06)
    got = graph_edges(graph)
    assert got.keys() == expected.keys()
    npt.assert_allclose([got[k] for k in expected], list(expected.values()), rtol=1e-12)
    assert 0 < len(expected) < 8 * mask.sum()  # the threshold did cut some edges
    # nodes in row-major order, with their points
    npt.assert_array_equal(graph.node_pixel, np.argwhere(mask))
    npt.assert_array_equal(graph.node_point, points[mask])
    assert (as_sparse(graph) != as_sparse(graph).T).nnz == 0  # symmetric
    assert graph.n_edges == len(expected) // 2


def test_a_depth_step_above_the_threshold_cuts_the_graph():
    points = flat_points((6, 10))
    points[:, 5:, 2] += 0.08  # an 8 cm step between columns 4 and 5
    graph = pixel_graph(points, np.ones((6, 10), bool), max_edge_m=0.06)
    labels, sizes = connected_components(graph)
    npt.assert_array_equal(sizes, [30, 30])
    assert (labels[graph.node_pixel[:, 1] < 5] == labels[0]).all()
    assert len(set(labels.tolist())) == 2


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_union_find_matches_scipy(seed):
    rng = np.random.default_rng(seed)
    mask = rng.random((30, 30)) < 0.42  # near the percolation threshold: many pieces
    graph = pixel_graph(flat_points((30, 30)), mask, max_edge_m=0.05)
    labels, sizes = connected_components(graph)
    k, expected = scipy_components(as_sparse(graph), directed=False)
    assert sizes.size == k > 5
    # the same partition: a bijection between the labellings
    pairs = set(zip(labels.tolist(), expected.tolist()))
    assert len(pairs) == k
    npt.assert_array_equal(np.bincount(labels), sizes)
    assert (np.diff(sizes) <= 0).all()  # numbered by decreasing size


def two_blobs_and_a_speck():
    """A 20x20 torso, a 10x6 arm 0.15 m away in depth (cut from it), a 2-pixel speck."""
    mask = np.zeros((40, 40), bool)
    mask[5:25, 5:25] = True  # torso
    mask[8:18, 25:31] = True  # arm, adjacent in the image
    mask[35, 35:37] = True  # speck
    points = flat_points((40, 40))
    points[8:18, 25:31, 2] -= 0.15  # the arm is in front of the torso
    return points, mask


def test_small_components_are_dropped_and_others_joined_by_their_closest_pair():
    points, mask = two_blobs_and_a_speck()
    body = build_body_graph(points, mask, params=GraphParams(max_edge_m=0.05))
    assert isinstance(body, BodyGraph)
    assert body.n_components == 3 and body.n_dropped_nodes == 2
    assert not body.elsewhere.any()  # the dropped speck is noise
    g = body.graph
    assert g.n_nodes == 400 + 60
    assert not body.mask[35, 35] and body.mask.sum() == 460
    k, _ = scipy_components(as_sparse(g), directed=False)
    assert k == 1  # joined into one graph
    assert (body.component[:] == 0).sum() == 400 and (body.component == 1).sum() == 60
    # the join edge is the brute-force closest pair between arm and torso
    torso, arm = g.node_point[body.component == 0], g.node_point[body.component == 1]
    pair_dist = np.linalg.norm(torso[:, None].astype(np.float64) - arm[None], axis=-1)
    assert body.joins.shape == (1, 2)
    a, b = body.joins[0]
    assert body.component[a] == 0 and body.component[b] == 1
    npt.assert_allclose(body.join_lengths[0], pair_dist.min(), rtol=1e-6)
    npt.assert_allclose(
        np.linalg.norm(g.node_point[a].astype(np.float64) - g.node_point[b]), pair_dist.min(), rtol=1e-6
    )
    # stored in both directions with its length
    for u, v in ((a, b), (b, a)):
        nbrs = g.indices[g.indptr[u] : g.indptr[u + 1]]
        assert v in nbrs
        npt.assert_allclose(g.weights[g.indptr[u] : g.indptr[u + 1]][nbrs == v], body.join_lengths[0])
    # all other edges are the pixel graph's, renumbered
    raw = pixel_graph(points, body.mask, max_edge_m=0.05)
    assert g.n_edges == raw.n_edges + 1
    npt.assert_array_equal(g.node_pixel, raw.node_pixel)


def test_the_join_is_exact_when_the_closest_torso_point_is_interior():
    """A slanted torso and a blob facing an interior torso point along its normal: the pair
    of boundary pixels is not the closest pair, the join still is."""
    points = flat_points((40, 50))
    points[..., 2] += 0.02 * np.arange(50)  # slanted: 2 cm deeper per column
    mask = np.zeros((40, 50), bool)
    mask[5:35, 5:35] = True
    mask[10:14, 42:46] = True  # the blob, apart in the image
    normal = np.array([-0.02, 0.0, 0.01]) / np.hypot(0.02, 0.01)
    target = points[20, 20].astype(np.float64) + 0.12 * normal
    offsets = np.stack(np.meshgrid(np.arange(4) * 0.01, np.arange(4) * 0.01, [0.0]), -1).reshape(4, 4, 3)
    points[10:14, 42:46] = target + offsets
    body = build_body_graph(points, mask, params=GraphParams(max_edge_m=0.05))
    g = body.graph
    torso, blob = np.flatnonzero(body.component == 0), np.flatnonzero(body.component == 1)
    pair = np.linalg.norm(g.node_point[torso][:, None].astype(np.float64) - g.node_point[blob][None], axis=-1)
    a, b = body.joins[0]
    npt.assert_allclose(body.join_lengths[0], pair.min(), rtol=1e-9)
    r, c = g.node_pixel[a]
    assert 10 < r < 30 and 10 < c < 30  # an interior torso pixel
    assert body.component[b] == 1


def test_a_component_too_far_from_the_torso_is_dropped():
    points, mask = two_blobs_and_a_speck()
    points[8:18, 25:31, 2] -= 0.5  # the "arm" is now 0.65 m in front: another object
    body = build_body_graph(points, mask, params=GraphParams(max_edge_m=0.05, max_join_m=0.4))
    assert body.graph.n_nodes == 400 and body.joins.shape == (0, 2)
    assert body.n_dropped_nodes == 62
    # the far blob is another object; the speck is noise, not elsewhere
    assert body.elsewhere.sum() == 60 and body.elsewhere[8:18, 25:31].all() and not body.elsewhere[35, 35]
    assert not (body.elsewhere & body.mask).any()


def test_the_size_threshold_is_relative_to_the_body():
    points, mask = two_blobs_and_a_speck()
    # with a 20% fraction the 60-node arm is noise too
    body = build_body_graph(points, mask, params=GraphParams(max_edge_m=0.05, min_component_fraction=0.2))
    assert body.graph.n_nodes == 400
    body = build_body_graph(
        points, mask, params=GraphParams(max_edge_m=0.05, min_component_nodes=1, min_component_fraction=0.0)
    )
    assert body.graph.n_nodes == 462 and body.joins.shape == (2, 2)


def test_one_component_and_empty_mask():
    points = flat_points((10, 10))
    mask = np.zeros((10, 10), bool)
    mask[2:8, 2:8] = True
    body = build_body_graph(points, mask)
    assert body.graph.n_nodes == 36 and body.n_components == 1 and body.joins.shape == (0, 2)
    npt.assert_array_equal(body.mask, mask)
    empty = build_body_graph(points, np.zeros((10, 10), bool))
    assert empty.graph.n_nodes == 0 and empty.n_components == 0


def test_params_for_camera_scale_with_the_pixel_footprint():
    assert GraphParams.for_camera(SR4000).max_edge_m == DEFAULT_MAX_EDGE_M
    half = GraphParams.for_camera(SR4000.scaled(0.5), distance_m=3.0)
    npt.assert_allclose(half.max_edge_m, 3.0 * np.sqrt(2) * 3.0 / 110.0)
    assert GraphParams.for_camera(SR4000, max_join_m=0.3).max_join_m == 0.3


def test_bad_arguments_are_refused():
    points = flat_points((4, 4))
    with pytest.raises(ValueError, match="`mask`"):
        pixel_graph(points, np.ones((4, 4), np.uint8))
    with pytest.raises(ValueError, match="`points`"):
        pixel_graph(points[:, :3], np.ones((4, 4), bool))
    with pytest.raises(ValueError, match="`max_edge_m`"):
        pixel_graph(points, np.ones((4, 4), bool), max_edge_m=float("nan"))
    points[1, 1, 2] = np.nan
    with pytest.raises(ValueError, match="finite"):
        pixel_graph(points, np.ones((4, 4), bool))
    with pytest.raises(ValueError, match="`max_join_m`"):
        GraphParams(max_join_m=-1.0)
    with pytest.raises(ValueError, match="`min_component_fraction`"):
        GraphParams(min_component_fraction=1.5)
