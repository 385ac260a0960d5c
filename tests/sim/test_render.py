"""The rasteriser against ray casting (Möller-Trumbore), and the analytic background scene."""

from __future__ import annotations

import numpy as np
import numpy.testing as npt
import pytest

from depthpose.camera import SR4000, Intrinsics
from depthpose.sim.render import render_depth
from depthpose.sim.scene import Scene, box_mesh, ellipsoid_mesh, merge_meshes, stand_in_body

#: A small camera keeps the reference ray caster fast (64x48, about 55 degrees wide).
SMALL = Intrinsics(60.0, 60.0, 31.5, 23.5, 64, 48)
DEPTH_TOL_M = 1e-3  # the brief's bound; float32 output is far better (micrometres)


def pixel_rays(intrinsics: Intrinsics) -> np.ndarray:
    """(H, W, 3) ray directions through pixel centres, scaled to unit Z."""
    v, u = np.mgrid[0 : intrinsics.height, 0 : intrinsics.width].astype(np.float64)
    return np.stack(
        [(intrinsics.cx - u) / intrinsics.fx, (intrinsics.cy - v) / intrinsics.fy, np.ones_like(u)], axis=-1
    )


def ray_cast(vertices, faces, intrinsics, *, near_m=0.05):
    """Reference: Möller-Trumbore ray-triangle intersection for every pixel and triangle.

    Returns the Z of the nearest hit (inf for none) and the index of that triangle (-1).
    A triangle with a vertex nearer than ``near_m`` is ignored, as the rasteriser does.
    """
    rays = pixel_rays(intrinsics).reshape(-1, 3)
    best = np.full(len(rays), np.inf)
    index = np.full(len(rays), -1)
    for f, (i0, i1, i2) in enumerate(np.asarray(faces)):
        p0, p1, p2 = (np.asarray(vertices[i], dtype=np.float64) for i in (i0, i1, i2))
        if min(p0[2], p1[2], p2[2]) < near_m:
            continue
        e1, e2 = p1 - p0, p2 - p0
        pvec = np.cross(rays, e2)
        det = pvec @ e1
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = 1.0 / det
            tvec = -p0  # ray origin (the camera) minus p0
            b1 = (pvec @ tvec) * inv
            qvec = np.cross(tvec, e1)
            b2 = (rays @ qvec) * inv
            t = (qvec @ e2) * inv
        hit = (det != 0) & (b1 >= 0) & (b2 >= 0) & (b1 + b2 <= 1) & (t > 0) & (t < best)
        best[hit] = t[hit]  # rays have unit Z, so t is the Z of the hit
        index[hit] = f
    return best.reshape(intrinsics.shape), index.reshape(intrinsics.shape)


def assert_matches_ray_cast(vertices, faces, intrinsics, *, max_mask_mismatch=0):
    depth, face_index = render_depth(vertices, faces, intrinsics, return_face_index=True)
    ref_depth, ref_index = ray_cast(vertices, faces, intrinsics)
    assert depth.dtype == np.float32 and depth.shape == intrinsics.shape
    hit, ref_hit = np.isfinite(depth), np.isfinite(ref_depth)
    # Coverage may differ only for pixel centres on a silhouette edge (to rounding).
    assert np.count_nonzero(hit != ref_hit) <= max_mask_mismatch
    both = hit & ref_hit
    assert both.sum() > 0.2 * ref_hit.sum()
    npt.assert_allclose(depth[both], ref_depth[both], atol=DEPTH_TOL_M, rtol=0)
    npt.assert_array_equal(face_index >= 0, hit)
    return depth, face_index, ref_depth, ref_index


def test_single_triangle_depth_is_the_plane_through_the_pixel():
    v = np.array([[-1.03, -0.97, 2.01], [1.07, -1.02, 3.03], [0.013, 0.99, 2.51]])
    depth, _, ref, _ = assert_matches_ray_cast(v, [[0, 1, 2]], SMALL)
    # The plane is not fronto-parallel, so the depth varies across the triangle.
    assert np.ptp(depth[np.isfinite(depth)]) > 0.3
    npt.assert_allclose(depth[np.isfinite(depth)], ref[np.isfinite(ref)], atol=1e-5)


def test_random_triangle_soup_matches_ray_cast():
    rng = np.random.default_rng(7)
    centres = rng.uniform([-0.8, -0.6, 1.5], [0.8, 0.6, 4.0], size=(60, 3))
    vertices = (centres[:, None, :] + rng.normal(scale=0.25, size=(60, 3, 3))).reshape(-1, 3)
    faces = np.arange(len(vertices)).reshape(-1, 3)
    _, face_index, _, ref_index = assert_matches_ray_cast(vertices, faces, SMALL)
    # The same triangle is seen (intersecting triangles may tie only on measure-zero sets).
    seen = ref_index >= 0
    assert np.mean(face_index[seen] == ref_index[seen]) > 0.995


def test_sphere_matches_ray_cast_and_the_analytic_sphere():
    centre, radius = np.array([0.1, -0.05, 2.0]), 0.5
    vertices, faces = ellipsoid_mesh(centre, [radius] * 3, rings=24, segments=48)
    # A pixel centre exactly on an edge may be counted by one method and not the other.
    depth, *_ = assert_matches_ray_cast(vertices, faces, SMALL, max_mask_mismatch=2)
    # Compared with the true sphere, the tessellation is inside it: never nearer, and
    # away from the silhouette within the sag of the facets (about 2 mm here).
    rays = pixel_rays(SMALL)
    rr, b = (rays * rays).sum(-1), rays @ centre
    disc = b * b - rr * (centre @ centre - radius * radius)
    with np.errstate(invalid="ignore"):
        z_sphere = (b - np.sqrt(disc)) / rr
    hit = np.isfinite(depth)
    assert np.all(depth[hit] >= z_sphere[hit] - 1e-6)
    off_axis = np.sqrt(np.maximum(centre @ centre - b * b / rr, 0.0))  # ray-to-centre distance
    interior = hit & (off_axis < 0.8 * radius)
    assert interior.sum() > 100
    assert np.all(depth[interior] - z_sphere[interior] < 0.005)


def test_box_and_overlapping_meshes_match_ray_cast():
    # A box seen corner-on (rotated 30 degrees about Y and 20 about X) in front of another.
    vertices, faces = box_mesh([0.0, 0.0, 0.0], [0.6, 0.4, 0.5])
    a, b = np.radians(30.0), np.radians(20.0)
    rot_y = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
    rot_x = np.array([[1, 0, 0], [0, np.cos(b), -np.sin(b)], [0, np.sin(b), np.cos(b)]])
    front = (vertices @ (rot_x @ rot_y).T + [0.2, 0.1, 1.8], faces)
    back = box_mesh([-0.3, -0.2, 2.6], [1.2, 1.0, 0.4])
    assert_matches_ray_cast(*merge_meshes([front, back]), SMALL, max_mask_mismatch=2)


def test_any_winding_renders_the_same():
    vertices, faces = stand_in_body(distance_m=3.2)
    rng = np.random.default_rng(3)
    flipped = faces.copy()
    flip = rng.random(len(faces)) < 0.5
    flipped[flip] = flipped[flip][:, ::-1]
    depth = render_depth(vertices, faces, SR4000)
    assert np.isfinite(depth).sum() > 2000
    npt.assert_array_equal(render_depth(vertices, flipped, SR4000), depth)


def test_closed_mesh_has_no_cracks_between_triangles():
    # Every pixel inside the silhouette of a closed convex mesh is covered: no pixel
    # centre on a shared edge is lost, even for a finely tessellated sphere.
    vertices, faces = ellipsoid_mesh([0.0, 0.0, 2.0], [0.6, 0.6, 0.6], rings=40, segments=80)
    depth = render_depth(vertices, faces, SMALL)
    hit = np.isfinite(depth)
    rows = np.flatnonzero(hit.any(axis=1))
    for r in rows:
        cols = np.flatnonzero(hit[r])
        assert np.all(hit[r, cols.min() : cols.max() + 1]), f"hole in row {r}"


def test_triangles_in_front_of_the_near_plane_are_skipped():
    far = np.array([[-1.0, -1.0, 2.0], [1.0, -1.0, 2.0], [0.0, 1.0, 2.0]])
    crossing = np.array([[-1.0, -1.0, 0.01], [1.0, -1.0, 2.0], [0.0, 1.0, 2.0]])
    vertices = np.concatenate([far, crossing - [0.0, 0.0, 0.5]])
    depth, face_index = render_depth(vertices, [[0, 1, 2], [3, 4, 5]], SMALL, return_face_index=True)
    assert np.isfinite(depth).any()
    assert set(np.unique(face_index)) == {-1, 0}
    assert np.all(depth[np.isfinite(depth)] == 2.0)


def test_out_buffer_is_reset_and_reused():
    vertices, faces = stand_in_body(distance_m=3.2)
    out = np.zeros(SR4000.shape, dtype=np.float32)
    result = render_depth(vertices, faces, SR4000, out=out)
    assert result is out
    npt.assert_array_equal(out, render_depth(vertices, faces, SR4000))
    render_depth(vertices + [0.0, 0.0, 0.5], faces, SR4000, out=out)
    assert out[np.isfinite(out)].min() > 2.9  # nothing of the first rendering is left


@pytest.mark.parametrize(
    "vertices, faces, out, match",
    [
        (np.zeros((3, 2)), [[0, 1, 2]], None, "`vertices` must be"),
        (np.array([[0, 0, 1.0], [1, 0, 1], [0, np.nan, 1]]), [[0, 1, 2]], None, "finite"),
        (np.zeros((3, 3)), [[0, 1, 3]], None, "index vertices 0..2"),
        (np.zeros((3, 3)), [[0.0, 1.0, 2.0]], None, "`faces` must be"),
        (np.zeros((3, 3)), [[0, 1, 2]], np.empty((48, 64), dtype=np.float64), "`out` must be"),
    ],
)
def test_bad_input_is_rejected(vertices, faces, out, match):
    with pytest.raises(ValueError, match=match):
        render_depth(vertices, np.asarray(faces), SMALL, out=out)


def test_background_is_the_nearer_of_floor_and_wall():
    scene = Scene(floor_y=-1.0, wall_z=4.5)
    depth = scene.background_depth(SR4000)
    assert depth.dtype == np.float32 and depth.shape == SR4000.shape
    assert not depth.flags.writeable
    assert scene.background_depth(SR4000) is depth  # cached per camera
    # Rows above the horizon see the wall; the bottom row sees the floor at fy*h/(v - cy).
    npt.assert_array_equal(depth[: int(SR4000.cy) + 1], 4.5)
    bottom = SR4000.height - 1
    npt.assert_allclose(depth[bottom], 220.0 * 1.0 / (bottom - 71.5), rtol=1e-6)
    # Every pixel's 3D point lies on the floor or on the wall.
    points = SR4000.backproject(depth)
    on_floor = np.abs(points[..., 1] + 1.0) < 1e-5
    on_wall = np.abs(points[..., 2] - 4.5) < 1e-5
    assert np.all(on_floor | on_wall) and on_floor.sum() > SR4000.width


def test_background_matches_rendering_the_floor_and_wall_as_triangles():
    scene = Scene(floor_y=-1.1, wall_z=4.0)
    floor = (
        np.array([[-9, -1.1, 0.1], [9, -1.1, 0.1], [9, -1.1, 4.0], [-9, -1.1, 4.0]]),
        np.array([[0, 1, 2], [0, 2, 3]]),
    )
    wall = (np.array([[-9, -9, 4.0], [9, -9, 4.0], [9, 9, 4.0], [-9, 9, 4.0]]), np.array([[0, 1, 2], [0, 2, 3]]))
    rendered = render_depth(*merge_meshes([floor, wall]), SMALL)
    npt.assert_allclose(rendered, scene.background_depth(SMALL), rtol=1e-6)


def test_no_wall_leaves_the_sky_empty():
    depth = Scene(wall_z=np.inf).background_depth(SMALL)
    assert np.all(np.isinf(depth[: int(SMALL.cy) + 1]))
    assert np.all(np.isfinite(depth[int(SMALL.cy) + 1 :]))


def test_compose_takes_the_nearer_surface():
    scene = Scene()
    vertices, faces = stand_in_body(distance_m=3.2)
    actor = render_depth(vertices, faces, SR4000)
    composed = scene.compose(actor, SR4000)
    background = scene.background_depth(SR4000)
    npt.assert_array_equal(composed, np.minimum(actor, background))
    seen = np.isfinite(actor)
    npt.assert_array_equal(composed[seen], actor[seen])  # the actor stands in front of the wall
    assert np.all(np.isfinite(composed))
    with pytest.raises(ValueError, match="`actor_depth_m` must be"):
        scene.compose(actor[:-1], SR4000)


@pytest.mark.parametrize("kwargs", [{"floor_y": 0.5}, {"wall_z": -1.0}, {"floor_y": float("nan")}])
def test_bad_scene_is_rejected(kwargs):
    with pytest.raises(ValueError):
        Scene(**kwargs)


def test_stand_in_body_is_a_closed_outward_mesh_of_body_size():
    vertices, faces = stand_in_body(distance_m=3.0, floor_y=-1.0)
    assert vertices.shape == (1554, 3) and faces.shape == (3080, 3)
    # Closed: every edge is shared by exactly two triangles, traversed in opposite directions.
    edges = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    directed = {tuple(e) for e in edges.tolist()}
    assert len(directed) == len(edges)
    assert all((b, a) in directed for a, b in directed)
    npt.assert_allclose(vertices[:, 1].min(), -1.0, atol=1e-9)  # feet on the floor
    npt.assert_allclose(vertices[:, 1].max() - vertices[:, 1].min(), 1.74, atol=0.01)


def test_stand_in_body_at_full_sr4000_resolution_matches_ray_cast():
    vertices, faces = stand_in_body(distance_m=2.5)
    assert_matches_ray_cast(vertices, faces, SR4000, max_mask_mismatch=2)
