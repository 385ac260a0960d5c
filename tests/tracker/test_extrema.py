"""Geodesic extrema (paper Sect. 3.2, Fig. 3): incremental Dijkstra vs references, limb tips,
and the real Kinect frames."""

from __future__ import annotations

import dataclasses
import doctest

import numpy as np
import numpy.testing as npt
import pytest

from depthpose.camera import KINECT, SR4000, Intrinsics
from depthpose.paths import resolve_data_dir
from depthpose.tracker import extrema as extrema_module
from depthpose.tracker.extrema import (
    geodesic_extrema,
    multi_source_dijkstra_reference,
    nearest_node,
    restarting_geodesic_extrema,
)
from depthpose.tracker.graph import DepthGraph, GraphParams, build_body_graph, pixel_graph
from depthpose.tracker.preprocess import PrepParams, prepare_frame

FLOOR_Y = -0.9  # camera 0.9 m above the floor


# --- a synthetic person: spheres swept along the bones, ray-cast into a depth image ------------


def stick_figure(*, shoulder_deg=(-60.0, -60.0), distance=3.0):
    """Sphere centres (m, 3), radii (m,) and the 5 limb tips (5, 3) of a standing person.

    Facing the camera, feet on the floor; ``shoulder_deg`` lifts the actor's left and right arm
    from horizontal (negative: down).  Tips: left hand, right hand, left foot, right foot, head top.
    """
    hip, neck, head = (np.array([0, FLOOR_Y + height, 0]) for height in (0.95, 1.5, 1.65))
    bones = [(hip + [dx, 0, 0], neck + [dx, -0.05, 0], 0.1) for dx in (-0.1, 0.0, 0.1)]  # a wide torso
    bones.append((head, head, 0.11))
    tips = []
    for side, lift in zip((1, -1), shoulder_deg):  # actor's left is the camera's -X
        shoulder = neck + [-side * 0.2, -0.03, 0]
        a = np.deg2rad(lift)
        direction = np.array([-side * np.cos(a), np.sin(a), 0])
        elbow, hand = shoulder + 0.3 * direction, shoulder + 0.6 * direction
        bones += [(shoulder, elbow, 0.05), (elbow, hand, 0.04)]
        tips.append(hand + 0.04 * direction)
    for side in (1, -1):
        hip_j = hip + [-side * 0.1, 0, 0]
        knee = hip_j + [-side * 0.05, -0.45, 0]
        ankle = np.array([knee[0] - side * 0.03, FLOOR_Y + 0.07, 0])
        toe = ankle + [0, -0.02, -0.18]
        bones += [(hip_j, knee, 0.08), (knee, ankle, 0.06), (ankle, toe, 0.045)]
        tips.append(toe + [0, -0.045, 0])
    tips.append(head + [0, 0.11, 0])
    centres, radii = [], []
    for a, b, r in bones:
        m = max(int(np.ceil(np.linalg.norm(b - a) / 0.02)), 1)
        for t in np.linspace(0.0, 1.0, m + 1):
            centres.append(a + t * (b - a))
            radii.append(r)
    shift = np.array([0, 0, distance])
    return np.array(centres) + shift, np.array(radii), np.array(tips) + shift


def render_spheres(centres, radii, intrinsics: Intrinsics, *, wall_z=4.5):
    """Depth (mm) of the spheres in front of a floor and a back wall, and the background alone."""
    h, w = intrinsics.shape
    u, v = np.meshgrid(np.arange(w), np.arange(h))
    rays = np.stack([(intrinsics.cx - u) / intrinsics.fx, (intrinsics.cy - v) / intrinsics.fy, np.ones((h, w))], -1)
    with np.errstate(divide="ignore"):
        floor = np.where(rays[..., 1] < 0, FLOOR_Y / rays[..., 1], np.inf)
    background = np.minimum(floor, wall_z)
    depth = background.copy()
    unit = rays / np.linalg.norm(rays, axis=-1, keepdims=True)
    for c, r in zip(centres, radii):  # each sphere only touches its image box
        (u0, v0), (u1, v1) = intrinsics.project(c + [r, r, 0]), intrinsics.project(c - [r, r, 0])
        rows = slice(max(int(v0) - 2, 0), min(int(v1) + 3, h))
        cols = slice(max(int(u0) - 2, 0), min(int(u1) + 3, w))
        d = unit[rows, cols]
        dc = d @ c
        disc = dc**2 - c @ c + r * r
        t = np.where(disc > 0, dc - np.sqrt(np.maximum(disc, 0)), np.inf)
        depth[rows, cols] = np.minimum(depth[rows, cols], t * d[..., 2])
    to_mm = lambda z: np.where(z < 60, np.round(z * 1000), 0).astype(np.uint16)
    return to_mm(depth), to_mm(background)


@pytest.fixture(scope="module")
def body_graph():
    centres, radii, tips = stick_figure()
    depth, background = render_spheres(centres, radii, SR4000)
    frame = prepare_frame(depth, SR4000, background)
    return build_body_graph(frame.points, frame.mask).graph, tips


def random_graph(seed, shape=(30, 40)):
    """A pixel graph with random (tie-free) weights over a random blobby mask."""
    rng = np.random.default_rng(seed)
    mask = rng.random(shape) < 0.85
    points = np.zeros(shape + (3,), np.float32)
    points[..., 0], points[..., 1] = np.meshgrid(np.arange(shape[1]) * 0.01, np.arange(shape[0]) * 0.01)
    points[..., 2] = 2.0 + rng.normal(0, 0.004, shape)
    return pixel_graph(points, mask, max_edge_m=0.05)


# --- the incremental Dijkstra against the references -------------------------------------------


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_incremental_extrema_equal_multi_source_dijkstra(seed):
    graph = random_graph(seed)
    ex = geodesic_extrema(graph, n=12)
    assert ex.nodes.size == 12
    sources = [ex.source]
    for k in range(12):
        reference = multi_source_dijkstra_reference(graph, sources)
        finite = np.where(np.isfinite(reference), reference, -1.0)
        assert ex.nodes[k] == np.argmax(finite)
        npt.assert_allclose(ex.distances[k], finite.max(), rtol=0, atol=1e-6)
        sources.append(int(ex.nodes[k]))
    # the final distance array is that of every source of the last pass
    npt.assert_allclose(ex.geodesic, multi_source_dijkstra_reference(graph, sources[:-1]), rtol=0, atol=1e-6)
    npt.assert_array_equal(ex.pixels, graph.node_pixel[ex.nodes])
    npt.assert_array_equal(ex.points, graph.node_point[ex.nodes])


@pytest.mark.parametrize("seed", [0, 3])
def test_restarting_baseline_finds_the_same_extrema(seed):
    graph = random_graph(seed)
    inc, res = geodesic_extrema(graph, n=15), restarting_geodesic_extrema(graph, n=15)
    npt.assert_array_equal(inc.nodes, res.nodes)
    npt.assert_allclose(inc.distances, res.distances, rtol=0, atol=1e-9)
    reachable = int(np.isfinite(inc.geodesic).sum())
    npt.assert_array_equal(res.visits, reachable)  # every pass settles every reachable node
    assert inc.visits[0] == reachable


@pytest.mark.parametrize("find", [geodesic_extrema, restarting_geodesic_extrema])
def test_cut_nodes_are_sources_from_the_start(find):
    """``cut`` (where the body leaves the view): its nodes are sources with the first one, so
    every extremum is the farthest node from the source, the cut and the earlier extrema."""
    graph = random_graph(4)
    cut = graph.node_pixel[:, 0] == graph.node_pixel[:, 0].max()  # the bottom row leaves the image
    ex = find(graph, n=8, cut=cut)
    sources = [ex.source, *np.flatnonzero(cut).tolist()]
    for k in range(8):
        reference = multi_source_dijkstra_reference(graph, sources)
        finite = np.where(np.isfinite(reference), reference, -1.0)
        assert ex.nodes[k] == np.argmax(finite)
        sources.append(int(ex.nodes[k]))
    assert not cut[ex.nodes].any()


def test_no_extremum_beside_the_cut_of_a_body_cut_off_by_the_frame():
    """The stick figure with the image cut at its knees: with the border rows as ``cut``, the
    first five extrema keep 0.5 m (geodesic) from the cut, head and hands first; only keeping
    the border rows from being extrema puts the fourth and fifth on the rows beside them."""
    centres, radii, tips = stick_figure()
    depth, background = render_spheres(centres, radii, SR4000)
    knee_row = int(SR4000.project(np.array([0.0, FLOOR_Y + 0.5, 3.0]))[1])
    camera = dataclasses.replace(SR4000, height=knee_row)
    frame = prepare_frame(depth[:knee_row], camera, background[:knee_row])
    graph = build_body_graph(frame.points, frame.mask).graph
    border = graph.node_pixel[:, 0] >= knee_row - 3
    with_cut = geodesic_extrema(graph, n=5, cut=border)
    border_only = geodesic_extrema(graph, n=5, eligible=~border)
    to_cut = multi_source_dijkstra_reference(graph, np.flatnonzero(border).tolist())
    assert to_cut[with_cut.nodes].min() > 0.5, to_cut[with_cut.nodes]
    assert to_cut[border_only.nodes].min() < 0.05, to_cut[border_only.nodes]
    head_and_hands = tips[[0, 1, 4]]
    dist = np.linalg.norm(with_cut.points[:3, None] - head_and_hands[None], axis=-1)
    assert sorted(dist.argmin(axis=1).tolist()) == [0, 1, 2] and dist.min(axis=1).max() < 0.12


def test_incremental_passes_visit_far_fewer_nodes_on_a_body(body_graph):
    graph, _ = body_graph
    inc, res = geodesic_extrema(graph, n=20), restarting_geodesic_extrema(graph, n=20)
    npt.assert_array_equal(inc.nodes, res.nodes)
    assert 2000 < graph.n_nodes < 6000
    assert inc.visits[0] == res.visits[0] == graph.n_nodes
    # paper Fig. 3: after the first pass only the region around the new source changes
    ratio = inc.visits[1:].sum() / res.visits[1:].sum()
    assert ratio < 0.2, (ratio, inc.visits)
    assert inc.visits[1:].max() < 0.5 * graph.n_nodes


def test_first_five_extrema_are_the_limb_tips(body_graph):
    graph, tips = body_graph
    ex = geodesic_extrema(graph, n=5)
    # each extremum near a distinct tip (head top, hands, feet); the tips are the tops of the
    # spheres, the extrema lie on the visible front surface one eroded contour pixel inside
    # (the paper's feature check allows 0.2 m)
    dist = np.linalg.norm(ex.points[:, None, :] - tips[None, :, :], axis=-1)
    nearest = dist.argmin(axis=1)
    assert sorted(nearest.tolist()) == [0, 1, 2, 3, 4], dist.round(2)
    assert dist.min(axis=1).max() < 0.12, dist.round(2)


@pytest.mark.parametrize("shoulders", [(30.0, -20.0), (0.0, 0.0)])
def test_limb_tips_in_other_poses(shoulders):
    centres, radii, tips = stick_figure(shoulder_deg=shoulders, distance=3.1)
    depth, background = render_spheres(centres, radii, SR4000)
    frame = prepare_frame(depth, SR4000, background)
    ex = geodesic_extrema(build_body_graph(frame.points, frame.mask).graph, n=5)
    dist = np.linalg.norm(ex.points[:, None, :] - tips[None, :, :], axis=-1)
    assert sorted(dist.argmin(axis=1).tolist()) == [0, 1, 2, 3, 4]
    assert dist.min(axis=1).max() < 0.12


# --- edge cases -----------------------------------------------------------------------------------


def test_unreachable_nodes_are_never_extrema_and_the_search_stops():
    mask = np.zeros((10, 20), bool)
    mask[2:5, 1:6] = True  # 15 nodes around the source
    mask[2:8, 10:19] = True  # unreachable from it
    points = np.zeros((10, 20, 3), np.float32)
    points[..., 0], points[..., 1] = np.meshgrid(np.arange(20) * 0.01, np.arange(10) * 0.01)
    points[..., 2] = 2.0
    graph = pixel_graph(points, mask, max_edge_m=0.05)
    source = int(np.flatnonzero((graph.node_pixel == [3, 3]).all(axis=1))[0])
    ex = geodesic_extrema(graph, n=20, source=source)
    component = set(np.flatnonzero(graph.node_pixel[:, 1] < 6).tolist())
    assert ex.nodes.size == 14  # all of the source's component, then nothing left
    assert set(ex.nodes.tolist()) == component - {source}
    assert np.isinf(ex.geodesic[graph.node_pixel[:, 1] >= 10]).all()
    assert ex.visits.size == 14 and ex.visits[0] == 15


def test_a_single_node_has_no_extrema():
    mask = np.zeros((3, 3), bool)
    mask[1, 1] = True
    graph = pixel_graph(np.ones((3, 3, 3), np.float32), mask)
    for find in (geodesic_extrema, restarting_geodesic_extrema):
        ex = find(graph, n=5)
        assert ex.nodes.size == 0 and ex.points.shape == (0, 3) and ex.source == 0
        npt.assert_array_equal(ex.geodesic, [0.0])


def test_default_source_is_the_node_nearest_the_centroid(body_graph):
    graph, _ = body_graph
    ex = geodesic_extrema(graph, n=1)
    centroid = graph.node_point.astype(np.float64).mean(axis=0)
    brute = np.argmin(np.linalg.norm(graph.node_point - centroid, axis=1))
    assert ex.source == nearest_node(graph, centroid) == brute


def test_bad_arguments_are_refused():
    graph = random_graph(0, shape=(5, 5))
    with pytest.raises(ValueError, match="`n`"):
        geodesic_extrema(graph, n=0)
    with pytest.raises(ValueError, match="`source`"):
        geodesic_extrema(graph, source=graph.n_nodes)
    with pytest.raises(TypeError, match="`graph`"):
        geodesic_extrema("graph")
    empty = DepthGraph(
        np.zeros(1, np.int64),
        np.zeros(0, np.int32),
        np.zeros(0),
        np.zeros((0, 2), np.int32),
        np.zeros((0, 3), np.float32),
    )
    with pytest.raises(ValueError, match="no nodes"):
        geodesic_extrema(empty)


def test_docstring_examples():
    result = doctest.testmod(extrema_module)
    assert result.attempted > 0 and result.failed == 0


# --- the real Kinect frames ------------------------------------------------------------------------

KINECT_DIR = resolve_data_dir() / "skeltrack-kinect"

#: Landmark boxes (rows, cols) at 320x240, read off the silhouettes by eye (not from the
#: extrema): the head's top and the two hands.
KINECT_LANDMARKS = {
    "depth-data-1028894671": {
        "head": ((45, 95), (125, 180)),
        "hand_a": ((165, 205), (30, 80)),
        "hand_b": ((148, 182), (228, 272)),
    },
    "depth-data-1058893191": {
        "head": ((45, 95), (125, 185)),
        "hand_a": ((88, 170), (40, 85)),
        "hand_b": ((75, 155), (225, 275)),
    },
}


@pytest.mark.skipif(not KINECT_DIR.is_dir(), reason="reference data directory absent")
@pytest.mark.parametrize("name", sorted(KINECT_LANDMARKS))
def test_real_kinect_frames_first_extrema_are_head_and_hands(name):
    depth = np.fromfile(KINECT_DIR / name, dtype="<u2").reshape(480, 640)
    frame = prepare_frame(depth, KINECT, params=PrepParams(downsample=2))
    assert frame.has_person and frame.n_points > 10_000
    body = build_body_graph(frame.points, frame.mask, params=GraphParams.for_camera(frame.intrinsics, distance_m=1.3))
    assert body.graph.n_nodes > 0.95 * frame.n_points  # the body is one piece (or joined)
    ex = geodesic_extrema(body.graph, n=3)
    hits = []
    for r, c in ex.pixels:
        inside = [
            key for key, ((r0, r1), (c0, c1)) in KINECT_LANDMARKS[name].items() if r0 <= r <= r1 and c0 <= c <= c1
        ]
        hits += inside
    assert sorted(hits) == ["hand_a", "hand_b", "head"], ex.pixels
    # far apart: the three extrema are at least 0.3 m from each other
    pairwise = np.linalg.norm(ex.points[:, None] - ex.points[None], axis=-1)
    assert pairwise[np.triu_indices(3, 1)].min() > 0.3
