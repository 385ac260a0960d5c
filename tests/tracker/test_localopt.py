"""Local optimisation of the body model (paper Sect. 3.1).

The numba path of :mod:`depthpose.tracker.localopt` is held to the numpy reference below
(the original implementation: dense Jacobian, ``numpy.linalg.solve``, kd-trees of the cloud
and of the visible C vertices for the correspondences, the occlusion test in numpy), kernel
by kernel and iteration by iteration from the same state, so with the same
correspondences; the image-based nearest-neighbour index against ``cKDTree``.
"""

from dataclasses import replace

import numpy as np
import pytest
from scipy.spatial import cKDTree

from depthpose.body import load_body_model
from depthpose.camera import SR4000
from depthpose.geometry import matrix_to_rotvec, rotation_about, rotvec_to_matrix
from depthpose.kinematics import identity_rotations
from depthpose.skeleton import JOINT_INDEX, N_JOINTS, PARENTS, descendants_mask
from depthpose.tracker._localopt_kernels import (
    _correspondences,
    _damped_step,
    _nearest_points,
    _normal_equations,
    _unoccluded,
)
from depthpose.tracker.localopt import (
    N_PARAMS,
    PAPER_LOCAL,
    CloudIndex,
    LocalOptimiser,
    LocalOptParams,
    Pose,
    _vertex_normals,
    clamp_to_limits,
    cut_edges,
)

PIVOT_JOINT = np.where(PARENTS < 0, 0, PARENTS)


@pytest.fixture(scope="module")
def body(data_dir):
    return load_body_model(data_dir)


def _posed(body):
    rot = identity_rotations()
    rot[0] = rotation_about("y", np.pi)  # facing the camera
    rot[JOINT_INDEX["ElbowLeft"]] = rotvec_to_matrix([0.3, 0.0, 0.8])
    rot[JOINT_INDEX["WristLeft"]] = rotvec_to_matrix([-0.9, 0.0, 0.0])
    rot[JOINT_INDEX["KneeRight"]] = rotvec_to_matrix([-0.5, 0.0, 0.0])
    rot[JOINT_INDEX["AnkleRight"]] = rotvec_to_matrix([0.6, 0.0, 0.0])
    return Pose(np.array([0.0, 0.0, 2.5]), rot)


def _perturbed(true):
    """A start a few cm and 0.1-0.3 rad away from ``true``."""
    start_rot = true.rotations.copy()
    start_rot[0] = rotation_about("y", np.pi + 0.12)
    start_rot[JOINT_INDEX["ElbowLeft"]] = rotvec_to_matrix([0.1, 0.0, 0.5])
    start_rot[JOINT_INDEX["KneeRight"]] = rotvec_to_matrix([-0.3, 0.0, 0.0])
    return Pose(true.root_position + np.array([0.04, -0.03, 0.05]), start_rot)


def _front_surface_cloud(body, pose, rng, per_triangle=2):
    """Points sampled on the camera-facing triangles of the posed mesh."""
    v = body.skin(pose.root_position, pose.rotations)
    v0, v1, v2 = (v[body.triangles[:, k]] for k in range(3))
    facing = np.einsum("ij,ij->i", np.cross(v1 - v0, v2 - v0), (v0 + v1 + v2) / 3) < 0
    v0, v1, v2 = v0[facing], v1[facing], v2[facing]
    a = rng.random((per_triangle, len(v0), 2))
    flip = a.sum(axis=2) > 1
    a[flip] = 1 - a[flip]
    pts = v0 + a[..., :1] * (v1 - v0) + a[..., 1:] * (v2 - v0)
    return pts.reshape(-1, 3)


# --- The numpy reference -------------------------------------------------------------------


def _subtree_weight(body):
    weights = body.weights[body.correspondence_vertices].astype(np.float64)
    return weights @ descendants_mask().T.astype(np.float64)


def reference_subset_vertices(body, root, rotations):
    """Posed subset C: vertices (k,3), normals (k,3), joint positions, global rotations."""
    subset = body.correspondence_vertices
    positions, glob, b = body.skinning_transforms(root, rotations)
    blended = body.weights[subset].astype(np.float64) @ np.concatenate([glob.reshape(N_JOINTS, 9), b], axis=1)
    rot = blended[:, :9].reshape(-1, 3, 3)
    vertices = np.einsum("nab,nb->na", rot, body.rest_vertices[subset]) + blended[:, 9:]
    rest_normals = _vertex_normals(body.rest_vertices, body.triangles)[subset]
    normals = np.einsum("nab,nb->na", rot, rest_normals)
    return vertices, normals, positions, glob


def reference_jacobian(x, pivots, subtree_weight):
    """(m, 3, 63) derivatives of vertices w.r.t. [translation, 20 world rotation vectors]."""
    m = len(x)
    jac = np.zeros((m, 3, N_PARAMS))
    jac[:, 0, 0] = jac[:, 1, 1] = jac[:, 2, 2] = 1.0
    v = (x[:, None, :] - pivots[None, :, :]) * subtree_weight[:, :, None]  # (m, 20, 3)
    vx, vy, vz = v[..., 0], v[..., 1], v[..., 2]
    block = jac[:, :, 3:].reshape(m, 3, N_JOINTS, 3)
    # d x / d w_a = e_a x v
    block[:, 1, :, 0], block[:, 2, :, 0] = -vz, vy
    block[:, 0, :, 1], block[:, 2, :, 1] = vz, -vx
    block[:, 0, :, 2], block[:, 1, :, 2] = -vy, vx
    return jac


def reference_rotation_offsets(rotations, start, glob):
    """(63,) world rotation vectors from the start pose to the current one, per joint."""
    out = np.zeros(N_PARAMS)
    parent_glob = glob[np.maximum(PARENTS, 0)]
    parent_glob[0] = np.eye(3)
    rel = np.einsum("jab,jbc->jac", rotations, np.transpose(start, (0, 2, 1)))  # R S^T
    world = np.einsum("jab,jbc,jdc->jad", parent_glob, rel, parent_glob)
    out[3:] = matrix_to_rotvec(world).reshape(-1)
    return out


def reference_apply_step(root, rotations, glob, step):
    """Apply translation and world rotation vectors: R_k <- P_k^T exp(w_k) P_k R_k."""
    turn = rotvec_to_matrix(step[3:].reshape(N_JOINTS, 3))
    parent_glob = glob[np.maximum(PARENTS, 0)]
    parent_glob[0] = np.eye(3)
    new = np.einsum("jba,jbc,jcd,jde->jae", parent_glob, turn, parent_glob, rotations)
    return root + step[:3], new


def reference_clamp_to_limits(body, rotations):
    """Rotations with every joint's rotation vector (in its frame) clipped to the limits."""
    local = np.einsum("jba,jbc,jcd->jad", body.frames[1:], rotations[1:], body.frames[1:])
    rv = matrix_to_rotvec(local)
    clipped = np.clip(rv, body.limits[1:, :, 0], body.limits[1:, :, 1])
    out = rotations.copy()
    changed = np.any(clipped != rv, axis=1)
    if np.any(changed):
        idx = np.flatnonzero(changed)
        fixed = rotvec_to_matrix(clipped[idx])
        f = body.frames[1:][idx]
        out[1 + idx] = np.einsum("jab,jbc,jdc->jad", f, fixed, f)
    return out


def reference_occluded(x, depth_m, intrinsics, margin_m, cut=None):
    """(k,) bool: vertices behind a reading of the depth image nearer by more than ``margin_m``,
    or off the image beyond an edge that cuts the body (``cut``: top, bottom, left, right;
    default: the edges with a reading within 3 pixels)."""
    if cut is None:
        cut = [depth_m[:3].any(), depth_m[-3:].any(), depth_m[:, :3].any(), depth_m[:, -3:].any()]
    with np.errstate(all="ignore"):
        uv = np.rint(intrinsics.project(x))
    ahead = x[:, 2] > 0
    beyond = ahead & (
        (cut[0] & (uv[:, 1] < 0))
        | (cut[1] & (uv[:, 1] >= intrinsics.height))
        | (cut[2] & (uv[:, 0] < 0))
        | (cut[3] & (uv[:, 0] >= intrinsics.width))
    )
    inside = (uv[:, 0] >= 0) & (uv[:, 0] < intrinsics.width) & (uv[:, 1] >= 0) & (uv[:, 1] < intrinsics.height) & ahead
    uv = np.where(inside[:, None], uv, 0).astype(np.int64)
    seen = np.where(inside, depth_m[uv[:, 1], uv[:, 0]], 0.0)
    return ((seen > 0) & (seen < x[:, 2] - margin_m)) | beyond


def reference_correspondences(p, x, normals, cloud, tree, samples, depth=None):
    """(rows, residuals, weights, mean model -> cloud distance, model -> cloud pair count).

    ``depth`` (depth_m, intrinsics) leaves out the facing vertices it occludes."""
    visible = np.einsum("na,na->n", normals, x) < 0.0  # faces the camera at the origin
    if depth is not None:
        visible &= ~reference_occluded(x, *depth, p.occlusion_margin_m)
    dist, idx = tree.query(x[visible], distance_upper_bound=p.max_correspondence_m)
    ok = np.isfinite(dist)
    rows = np.flatnonzero(visible)[ok]
    r = x[rows] - cloud[idx[ok]]  # (m, 3) model -> cloud
    d = dist[ok]
    residual = float(d.mean()) if ok.any() else np.inf
    w = 1.0 / (1.0 + (d / p.robust_scale_m) ** 2)  # Cauchy weights
    if len(samples):
        vis_rows = np.flatnonzero(visible)
        d2, j2 = cKDTree(x[vis_rows]).query(samples, distance_upper_bound=p.max_correspondence_m)
        ok2 = np.isfinite(d2)
        rows = np.concatenate([rows, vis_rows[j2[ok2]]])
        r = np.concatenate([r, x[vis_rows[j2[ok2]]] - samples[ok2]])
        w = np.concatenate([w, p.cloud_weight / (1.0 + (d2[ok2] / p.robust_scale_m) ** 2)])
    return rows, r, w, residual, int(ok.sum())


def reference_normal_equations(body, xs, positions, rows, r, w):
    jac = reference_jacobian(xs, positions[PIVOT_JOINT], _subtree_weight(body)[rows]).reshape(-1, N_PARAMS)
    jw = jac * np.repeat(w, 3)[:, None]
    return jw.T @ jac, jw.T @ r.reshape(-1)


def reference_damped_step(p, jtj, jtr, rotations, start, glob):
    diag = np.diag(jtj).copy()
    lam = p.damping * max(diag.mean(), 1e-9)
    stiff = p.stiffness * max(diag.mean(), 1e-9)
    prior = np.zeros(N_PARAMS)
    prior[6:] = stiff
    rhs = -jtr - prior * reference_rotation_offsets(rotations, start, glob)
    return np.linalg.solve(jtj + np.diag(lam + prior + 1e-12), rhs)


def reference_iterate(body, p, root, rotations, start, cloud, tree, samples, depth=None):
    """One iteration: (root, rotations, residual), or None with fewer than 6 pairs."""
    x, normals, positions, glob = reference_subset_vertices(body, root, rotations)
    rows, r, w, residual, count = reference_correspondences(p, x, normals, cloud, tree, samples, depth)
    if count < 6:
        return None
    jtj, jtr = reference_normal_equations(body, x[rows], positions, rows, r, w)
    step = reference_damped_step(p, jtj, jtr, rotations, start, glob)
    root, rotations = reference_apply_step(root, rotations, glob, step)
    return root, reference_clamp_to_limits(body, rotations), residual


def reference_samples(p, cloud):
    step_n = max(1, len(cloud) // p.cloud_samples) if p.cloud_samples else 0
    return cloud[::step_n] if step_n else cloud[:0]


def fit_reference(body, p, pose, cloud, tree, depth=None):
    """``p.iterations`` iterations, stopping early as LocalOptimiser.fit does."""
    root, rotations = np.array(pose.root_position, float), np.array(pose.rotations, float)
    start, residual, samples = rotations.copy(), np.inf, reference_samples(p, cloud)
    for _ in range(p.iterations):
        out = reference_iterate(body, p, root, rotations, start, cloud, tree, samples, depth)
        if out is None:
            break
        root, rotations, step_residual = out
        improved, residual = residual - step_residual, step_residual
        if improved < p.tolerance_m:
            break
    return Pose(root, rotations), residual


def _random_rotations(rng, n_poses, scale):
    return rotvec_to_matrix(rng.normal(scale=scale, size=(n_poses, N_JOINTS, 3)))


# --- Behaviour -----------------------------------------------------------------------------


def test_jacobian_matches_finite_differences(body):
    opt = LocalOptimiser(body)
    pose = _posed(body)
    x, _, positions, glob = opt.subset_vertices(pose)
    jac = reference_jacobian(x, positions[PIVOT_JOINT], _subtree_weight(body))
    for k in [0, 4, 3 + 3 * JOINT_INDEX["Spine"] + 2, 3 + 3 * JOINT_INDEX["KneeRight"]]:
        step = np.zeros(N_PARAMS)
        step[k] = 1e-6
        root, rot = reference_apply_step(pose.root_position, pose.rotations, glob, step)
        numeric = (opt.subset_vertices(Pose(root, rot))[0] - x) / 1e-6
        # Exact but for vertices blended across a joint boundary (weight approximation).
        assert np.median(np.abs(numeric - jac[:, :, k])) < 1e-5
        assert np.abs(numeric - jac[:, :, k]).max() < 0.02


def test_recovers_a_known_pose_from_a_perturbed_start(body):
    rng = np.random.default_rng(3)
    true = _posed(body)
    cloud = _front_surface_cloud(body, true, rng)
    start = _perturbed(true)
    truth = body.joint_positions(true.root_position, true.rotations)
    error = lambda p: np.linalg.norm(body.joint_positions(p.root_position, p.rotations) - truth, axis=1).mean()  # noqa: E731
    fitted, residual = LocalOptimiser(body).fit(start, cloud, CloudIndex(cloud))
    assert error(start) > 0.07
    assert error(fitted) < 0.4 * error(start)
    assert error(fitted) < 0.035
    assert residual < 0.02
    # The true pose is (nearly) a fixed point.
    again, _ = LocalOptimiser(body).fit(true, cloud)
    assert error(again) < 0.015


def test_joint_limits_are_enforced(body):
    rot = identity_rotations()
    knee = JOINT_INDEX["AnkleLeft"]  # the shin: the knee bends one way only
    rot[knee] = rotvec_to_matrix([-1.2, 0.0, 0.0])  # world -X: the shin swings forwards
    clamped = clamp_to_limits(body, rot)
    local = body.frames[knee].T @ clamped[knee] @ body.frames[knee]
    rv = matrix_to_rotvec(local)
    assert np.all(rv >= body.limits[knee, :, 0] - 1e-9) and np.all(rv <= body.limits[knee, :, 1] + 1e-9)
    bent = identity_rotations()
    bent[knee] = rotvec_to_matrix([1.2, 0.0, 0.0])  # a real knee bend is left alone
    np.testing.assert_allclose(clamp_to_limits(body, bent), bent, atol=1e-9)


def test_a_cloud_out_of_reach_leaves_the_pose_alone(body):
    pose = _posed(body)
    cloud = _front_surface_cloud(body, pose, np.random.default_rng(0)) + np.array([0.0, 0.0, 1.0])
    fitted, residual = LocalOptimiser(body).fit(pose, cloud)
    assert residual == np.inf
    np.testing.assert_array_equal(fitted.rotations, pose.rotations)
    np.testing.assert_array_equal(fitted.root_position, pose.root_position)


def test_rejects_malformed_input(body):
    opt = LocalOptimiser(body)
    pose = _posed(body)
    with pytest.raises(ValueError, match="`cloud` must be"):
        opt.fit(pose, np.zeros((10, 2)))
    with pytest.raises(ValueError, match="`pose.rotations` must be"):
        opt.fit(Pose(pose.root_position, pose.rotations[:5]), np.zeros((10, 3)))
    with pytest.raises(ValueError, match="`rotations` must be"):
        clamp_to_limits(body, np.eye(3))


# --- The numba path against the reference --------------------------------------------------


def test_subset_vertices_match_reference(body):
    rng = np.random.default_rng(1)
    opt = LocalOptimiser(body)
    for rotations in [_posed(body).rotations, *_random_rotations(rng, 3, 0.5)]:
        root = rng.normal(size=3)
        got = opt.subset_vertices(Pose(root, rotations))
        for g, want in zip(got, reference_subset_vertices(body, root, rotations)):
            np.testing.assert_allclose(g, want, rtol=0, atol=1e-12)


def test_joint_positions_match_the_body_model(body):
    rng = np.random.default_rng(6)
    opt = LocalOptimiser(body)
    for rotations in [_posed(body).rotations, *_random_rotations(rng, 3, 0.5)]:
        pose = Pose(rng.normal(size=3), rotations)
        np.testing.assert_allclose(
            opt.joint_positions(pose), body.joint_positions(pose.root_position, rotations), rtol=0, atol=1e-12
        )


def test_clamp_matches_reference(body):
    rng = np.random.default_rng(2)
    rotations = _random_rotations(rng, 20, 1.2)  # most joints beyond some limit
    rotations[0, 5] = rotvec_to_matrix([0.0, np.pi - 1e-8, 0.0])  # an angle near pi
    clamped = 0
    for rot in rotations:
        got, want = clamp_to_limits(body, rot), reference_clamp_to_limits(body, rot)
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-12)
        clamped += int(np.sum(np.abs(got - rot).max(axis=(1, 2)) > 1e-9))
    assert clamped > 100


@pytest.fixture(scope="module")
def scene(body):
    """The true pose, its cloud, a kd-tree of it and a perturbed start."""
    true = _posed(body)
    cloud = _front_surface_cloud(body, true, np.random.default_rng(3))
    return true, cloud, cKDTree(cloud), _perturbed(true)


def _fast_correspondences(opt, x, normals, cloud, tree, samples):
    p = opt.params
    visible = np.flatnonzero(np.einsum("na,na->n", normals, x) < 0.0)
    dist, idx = tree.query(x[visible], distance_upper_bound=p.max_correspondence_m)
    no_uncovered = np.full(len(samples), -2, dtype=np.int64)  # every sample covered: the paper's pairs
    return _correspondences(
        x,
        visible,
        dist,
        idx,
        cloud,
        samples,
        p.max_correspondence_m,
        p.robust_scale_m,
        p.cloud_weight,
        no_uncovered,
        0.0,
        1.0,
    )


def _per_vertex(n, rows, r, w):
    weight, residual = np.zeros(n), np.zeros((n, 3))
    np.add.at(weight, rows, w)
    np.add.at(residual, rows, w[:, None] * r)
    return weight, residual


def test_correspondences_match_reference(body, scene):
    _, cloud, tree, start = scene
    opt = LocalOptimiser(body)
    samples = reference_samples(opt.params, cloud)
    x, normals, _, _ = opt.subset_vertices(start)
    rows, r, w, residual, count = reference_correspondences(opt.params, x, normals, cloud, tree, samples)
    # Samples in cloud order, then shuffled: the sweep's pointer and its bound from the
    # previous sample's vertex give the same pairs.
    shuffle = np.random.default_rng(4).permutation(len(samples))
    for order in (np.arange(len(samples)), shuffle):
        rows_o, r_o, w_o, _, _ = reference_correspondences(opt.params, x, normals, cloud, tree, samples[order])
        want_weight, want_res = _per_vertex(len(x), rows_o, r_o, w_o)
        weight, res_sum, got_count, got_residual = _fast_correspondences(opt, x, normals, cloud, tree, samples[order])
        assert got_count == count > 50
        assert len(rows) > count  # the cloud -> model term took part
        assert got_residual == pytest.approx(residual, rel=1e-12)
        np.testing.assert_allclose(weight, want_weight, rtol=1e-12, atol=0)
        np.testing.assert_allclose(res_sum, want_res, rtol=0, atol=1e-14)


def test_normal_equations_and_step_match_reference(body, scene):
    _, cloud, tree, start = scene
    p = LocalOptParams(stiffness=0.3)
    opt = LocalOptimiser(body, p)
    samples = reference_samples(p, cloud)
    x, normals, positions, glob = opt.subset_vertices(start)
    rows, r, w, _, _ = reference_correspondences(p, x, normals, cloud, tree, samples)
    weight, res_sum = _per_vertex(len(x), rows, r, w)
    parents, pivot_joint, active, n_active, subtree_weight, order, first, _, _ = opt._model
    jtj, jtr = _normal_equations(x, weight, res_sum, positions[pivot_joint], active, n_active, subtree_weight)
    want_jtj, want_jtr = reference_normal_equations(body, x[rows], positions, rows, r, w)
    scale = np.abs(want_jtj).max()
    np.testing.assert_allclose(jtj, want_jtj, rtol=0, atol=1e-13 * scale)
    np.testing.assert_allclose(jtr, want_jtr, rtol=0, atol=1e-13 * np.abs(want_jtr).max())
    # The damped step, with the pull towards a start pose other than the current one.
    other = _posed(body).rotations
    step = _damped_step(want_jtj, want_jtr, p.damping, p.stiffness, start.rotations, other, glob, parents, order, first)
    want = reference_damped_step(p, want_jtj, want_jtr, start.rotations, other, glob)
    np.testing.assert_allclose(step, want, rtol=0, atol=1e-10 * np.abs(want).max())


@pytest.mark.parametrize(
    "params", [LocalOptParams(), LocalOptParams(stiffness=0.3, cloud_samples=0)], ids=["default", "stiff-no-samples"]
)
def test_iterations_match_reference(body, scene, params):
    _, cloud, tree, start = scene
    np.testing.assert_array_equal(LocalOptimiser(body, params)._samples(cloud), reference_samples(params, cloud))
    index = CloudIndex(cloud)
    # Iteration by iteration: n iterations without the early stop, from the same start.
    for n in range(1, params.iterations + 1):
        p = replace(params, iterations=n, tolerance_m=0.0)
        fitted, residual = LocalOptimiser(body, p).fit(start, cloud, index)
        want, want_residual = fit_reference(body, p, start, cloud, tree)
        assert residual == pytest.approx(want_residual, rel=1e-12)
        np.testing.assert_allclose(fitted.root_position, want.root_position, rtol=0, atol=1e-11)
        np.testing.assert_allclose(fitted.rotations, want.rotations, rtol=0, atol=1e-11)
    fitted, residual = LocalOptimiser(body, params).fit(start, cloud, index)
    want, want_residual = fit_reference(body, params, start, cloud, tree)
    assert residual == pytest.approx(want_residual, rel=1e-12)
    np.testing.assert_allclose(fitted.root_position, want.root_position, rtol=0, atol=1e-11)
    np.testing.assert_allclose(fitted.rotations, want.rotations, rtol=0, atol=1e-11)


def _occluded(x, depth_m, intrinsics, margin_m, cut=(False, False, False, False)):
    """(k,) bool from the kernel's kept rows."""
    kept = _unoccluded(
        x,
        np.arange(len(x)),
        depth_m,
        intrinsics.fx,
        intrinsics.fy,
        intrinsics.cx,
        intrinsics.cy,
        margin_m,
        np.array(cut),
    )
    hidden = np.ones(len(x), dtype=bool)
    hidden[kept] = False
    return hidden


def test_vertices_behind_nearer_readings_are_occluded():
    depth = np.zeros(SR4000.shape)
    depth[72, 88] = 2.0  # a reading at 2 m in the image centre
    x = np.array(
        [
            [0.0, 0.0, 2.5],  # behind it by 0.5 m: hidden
            [0.0, 0.0, 2.03],  # within the margin: seen
            [0.5, 0.5, 2.5],  # elsewhere, no reading: seen (may pull to the cloud)
            [0.0, 0.0, -1.0],
        ]
    )  # behind the camera: not judged
    np.testing.assert_array_equal(_occluded(x, depth, SR4000, 0.06), [True, False, False, False])
    np.testing.assert_array_equal(reference_occluded(x, depth, SR4000, 0.06), [True, False, False, False])
    # Many vertices, against the numpy reference, with and without cut edges.
    rng = np.random.default_rng(5)
    depth = np.where(rng.random(SR4000.shape) < 0.5, rng.uniform(1.0, 3.0, SR4000.shape), 0.0)
    x = rng.normal(size=(2000, 3)) * [0.8, 0.8, 1.0] + [0.0, 0.0, 2.0]
    for cut in ([False] * 4, [True, False, True, False], [False, True, False, True]):
        hidden = _occluded(x, depth, SR4000, 0.06, cut)
        assert 100 < hidden.sum() < 1900
        np.testing.assert_array_equal(hidden, reference_occluded(x, depth, SR4000, 0.06, cut))


def test_vertices_beyond_an_edge_that_cuts_the_body_are_out_of_view():
    """Legs out of view: the body reaches the bottom edge, so a vertex below the image is not
    seen (no correspondence pulls it into view); one above the (uncut) top edge is kept."""
    depth = np.zeros(SR4000.shape)
    depth[40 : SR4000.height - 1, 70:100] = 2.5  # down to the last row but the contour's
    np.testing.assert_array_equal(cut_edges(depth), [False, True, False, False])
    assert not cut_edges(np.zeros(SR4000.shape)).any() and not cut_edges(np.zeros((0, 0))).any()
    x = np.array(
        [
            [0.0, -1.5, 2.5],  # below the image: out of view
            [0.0, 1.5, 2.5],  # above it: kept
            [1.5, 0.0, 2.5],  # off the left or right edge: kept
            [0.0, -0.3, 2.5],
        ]
    )  # on the body's pixels, at their depth: seen
    np.testing.assert_array_equal(_occluded(x, depth, SR4000, 0.06, cut_edges(depth)), [True, False, False, False])
    np.testing.assert_array_equal(reference_occluded(x, depth, SR4000, 0.06), [True, False, False, False])


def test_fit_checks_the_depth_image(body):
    from depthpose.camera import SR4000

    cloud = np.zeros((10, 3)) + [0.0, 0.0, 2.5]
    with pytest.raises(ValueError, match="go together"):
        LocalOptimiser(body).fit(_posed(body), cloud, depth_m=np.zeros(SR4000.shape))
    with pytest.raises(ValueError, match="depth_m"):
        LocalOptimiser(body).fit(_posed(body), cloud, depth_m=np.zeros((3, 3)), intrinsics=SR4000)


def test_fit_stops_when_an_iteration_no_longer_helps(body):
    rng = np.random.default_rng(3)
    true = _posed(body)
    cloud = _front_surface_cloud(body, true, rng)
    start = Pose(true.root_position + np.array([0.04, -0.03, 0.05]), true.rotations)
    # The residual is measured before each step: the second iteration shows that the first
    # helped by less than a metre, and its step is the last.
    two, _ = LocalOptimiser(body, replace(LocalOptParams(), iterations=2)).fit(start, cloud)
    stopped, _ = LocalOptimiser(body, replace(LocalOptParams(), iterations=8, tolerance_m=1.0)).fit(start, cloud)
    np.testing.assert_array_equal(stopped.rotations, two.rotations)
    full, _ = LocalOptimiser(body, replace(LocalOptParams(), iterations=8, tolerance_m=0.0)).fit(start, cloud)
    assert not np.allclose(full.rotations, two.rotations)


# --- The image-based nearest-neighbour index against cKDTree -------------------------------


def _camera_frame(body, pose, intrinsics=SR4000):
    """What the camera sees of the posed mesh: (cloud (n, 3), depth image (H, W) metres), one
    point per pixel on its ray, as the preparation makes them."""
    points = _front_surface_cloud(body, pose, np.random.default_rng(7), per_triangle=40)
    uv = np.rint(intrinsics.project(points)).astype(np.int64)
    inside = (uv[:, 0] >= 0) & (uv[:, 0] < intrinsics.width) & (uv[:, 1] >= 0) & (uv[:, 1] < intrinsics.height)
    depth = np.full(intrinsics.shape, np.inf)
    np.minimum.at(depth, (uv[inside, 1], uv[inside, 0]), points[inside, 2])
    depth[~np.isfinite(depth)] = 0.0
    image = intrinsics.backproject(depth)
    return image[depth > 0].astype(np.float64), depth.astype(np.float32)


def _assert_same_answers(index, tree, queries, bound):
    dist, idx = index.query(queries, distance_upper_bound=bound)
    want_dist, want_idx = tree.query(queries, distance_upper_bound=bound)
    np.testing.assert_array_equal(idx, want_idx)
    np.testing.assert_array_equal(np.isinf(dist), np.isinf(want_dist))
    found = np.isfinite(want_dist)
    np.testing.assert_allclose(dist[found], want_dist[found], rtol=1e-12, atol=0)
    return found.mean()


def test_cloud_index_finds_what_the_kd_tree_finds(body):
    rng = np.random.default_rng(8)
    cloud, _ = _camera_frame(body, _posed(body))
    assert len(cloud) > 1000
    index, tree = CloudIndex(cloud, SR4000), cKDTree(cloud)
    x = LocalOptimiser(body).subset_vertices(_perturbed(_posed(body)))[0]
    queries = np.concatenate(
        [
            x,  # near the surface, both sides
            cloud[rng.integers(len(cloud), size=300)] + rng.normal(scale=0.1, size=(300, 3)),
            rng.normal(size=(100, 3)) * [1.5, 1.5, 1.0] + [0.0, 0.0, 2.5],  # far, some off the image
            rng.normal(size=(20, 3)) * 0.3,  # at and behind the camera
        ]
    )
    assert _assert_same_answers(index, tree, queries, 0.3) > 0.8
    assert _assert_same_answers(index, tree, queries, np.inf) == 1.0
    assert 0.1 < _assert_same_answers(index, tree, queries, 0.03) < 0.8
    # Seeded (the fit's warm start from the previous iteration), with arbitrary seeds.
    seeds = rng.integers(-1, len(cloud), size=len(queries))
    dist, idx = np.empty(len(queries)), np.empty(len(queries), dtype=np.int64)
    _nearest_points(queries, np.arange(len(queries)), index._index, 0.3, dist, idx, seeds)
    want_dist, want_idx = tree.query(queries, distance_upper_bound=0.3)
    np.testing.assert_array_equal(idx, want_idx)
    np.testing.assert_array_equal(seeds, np.where(want_idx < len(cloud), want_idx, -1))
    np.testing.assert_allclose(dist[np.isfinite(want_dist)], want_dist[np.isfinite(want_dist)], rtol=1e-12)
    # Points off the image and behind the camera are found too.
    odd = np.concatenate([cloud, [[5.0, 0.0, 2.0], [0.0, 0.0, -1.0], [0.1, 0.1, 0.0]]])
    queries = np.concatenate([queries, odd[-3:] + 0.01])
    _assert_same_answers(CloudIndex(odd, SR4000), cKDTree(odd), queries, 0.3)
    _assert_same_answers(CloudIndex(odd, SR4000), cKDTree(odd), queries, np.inf)


def test_facing_distances_match_reference(body):
    """The vote's term: the facing C vertices (einsum of normals and positions) and cKDTree."""
    cloud, _ = _camera_frame(body, _posed(body))
    start = _perturbed(_posed(body))
    x, normals, _, _ = reference_subset_vertices(body, start.root_position, start.rotations)
    want_facing = np.flatnonzero(np.einsum("na,na->n", normals, x) < 0.0)
    want, _ = cKDTree(cloud).query(x[want_facing], distance_upper_bound=0.1)
    facing, distances = LocalOptimiser(body).facing_distances(
        start, CloudIndex(cloud, SR4000), distance_upper_bound=0.1
    )
    np.testing.assert_array_equal(facing, want_facing)
    np.testing.assert_array_equal(np.isinf(distances), np.isinf(want))
    assert 0 < np.isinf(want).sum() < len(want) // 2
    np.testing.assert_allclose(distances[np.isfinite(want)], want[np.isfinite(want)], rtol=1e-12)


def test_cloud_index_without_a_camera_frames_any_cloud():
    rng = np.random.default_rng(9)
    for shift in (2.5, 0.5, -3.0):  # in front of, around and behind the origin
        cloud = rng.normal(size=(2000, 3)) * [0.5, 0.8, 0.3] + [0.0, 0.0, shift]
        index = CloudIndex(cloud)
        queries = rng.normal(size=(300, 3)) * [0.7, 1.0, 0.5] + [0.0, 0.0, shift]
        _assert_same_answers(index, cKDTree(cloud), queries, 0.1)
        _assert_same_answers(index, cKDTree(cloud), queries, np.inf)
    assert CloudIndex(np.zeros((0, 3))).query(np.ones((2, 3)))[1].tolist() == [0, 0]


def test_cloud_index_rejects_malformed_input(body):
    with pytest.raises(ValueError, match="`cloud` must be"):
        CloudIndex(np.zeros((10, 2)))
    with pytest.raises(ValueError, match="finite"):
        CloudIndex(np.full((10, 3), np.nan))
    index = CloudIndex(np.ones((10, 3)))
    with pytest.raises(ValueError, match="`points` must be"):
        index.query(np.zeros(3))
    with pytest.raises(ValueError, match="distance_upper_bound"):
        index.query(np.zeros((1, 3)), distance_upper_bound=0.0)
    with pytest.raises(ValueError, match="`index` holds 10 points"):
        LocalOptimiser(body).fit(_posed(body), np.ones((11, 3)), index)


def test_fit_in_the_camera_image_matches_reference_with_occlusion(body):
    """The tracker's case: the camera's cloud, its index and depth image (occlusion on)."""
    true = _posed(body)
    true.rotations[JOINT_INDEX["ShoulderLeft"]] = rotvec_to_matrix([-1.2, 0.0, 0.0])  # arm to the front
    cloud, depth = _camera_frame(body, true)
    start = _perturbed(true)
    params = replace(PAPER_LOCAL, iterations=6)
    x, normals, _, _ = reference_subset_vertices(body, start.root_position, start.rotations)
    facing = np.einsum("na,na->n", normals, x) < 0.0
    assert (reference_occluded(x, depth, SR4000, params.occlusion_margin_m) & facing).sum() >= 5
    fitted, residual = LocalOptimiser(body, params).fit(
        start, cloud, CloudIndex(cloud, SR4000), depth_m=depth, intrinsics=SR4000
    )
    want, want_residual = fit_reference(body, params, start, cloud, cKDTree(cloud), (depth, SR4000))
    assert residual == pytest.approx(want_residual, rel=1e-12)
    np.testing.assert_allclose(fitted.root_position, want.root_position, rtol=0, atol=1e-11)
    np.testing.assert_allclose(fitted.rotations, want.rotations, rtol=0, atol=1e-11)


def test_the_vote_leaves_out_vertices_beyond_an_edge_that_cuts_the_body(body):
    """The pose seen from 1.8 m: the legs run off the bottom of the SR4000's image.  Given the
    depth image, the facing vertices below it are left out of the mesh -> cloud term."""
    pose = _posed(body)
    pose = Pose(np.array([0.0, -0.25, 1.8]), pose.rotations)
    cloud, depth = _camera_frame(body, pose)
    assert cut_edges(depth)[1] and not cut_edges(depth)[0]
    optimiser = LocalOptimiser(body)
    index = CloudIndex(cloud, SR4000)
    facing_all, distances_all = optimiser.facing_distances(pose, index, distance_upper_bound=0.1)
    facing, distances = optimiser.facing_distances(pose, index, distance_upper_bound=0.1, depth_m=depth)
    x = optimiser.subset_vertices(pose)[0]
    rows = SR4000.project(x)[:, 1]
    below = facing_all[np.rint(rows[facing_all]) >= SR4000.height]
    assert len(below) >= 20
    np.testing.assert_array_equal(facing, np.setdiff1d(facing_all, below))
    np.testing.assert_array_equal(distances, distances_all[np.isin(facing_all, facing)])
    with pytest.raises(ValueError, match="depth_m"):
        optimiser.facing_distances(pose, index, distance_upper_bound=0.1, depth_m=depth[:-1])


def test_fits_keep_the_rotations_orthonormal_over_many_frames(body):
    """The update uses a parent's transpose as its inverse: a start a little off orthonormal
    (a float32 database pose is off by ~1e-7) used to shrink the hands' matrices by det(P)^2
    per step, until after a few hundred frames of local tracking the joints flew kilometres
    away.  Each step now makes every rotation orthonormal again."""
    rng = np.random.default_rng(11)
    true = _posed(body)
    cloud = _front_surface_cloud(body, true, rng)
    index = CloudIndex(cloud)
    start = _perturbed(true)
    pose = Pose(start.root_position, start.rotations * (1.0 - 1e-3))  # det 0.997 each
    optimiser = LocalOptimiser(body)
    bones = lambda p: np.linalg.norm(
        np.diff(body.joint_positions(p.root_position, p.rotations)[[0, 1, 2]], axis=0), axis=1
    )  # noqa: E731
    for _ in range(200):
        pose, _ = optimiser.fit(pose, cloud, index)
    np.testing.assert_allclose(
        np.einsum("jab,jac->jbc", pose.rotations, pose.rotations), np.tile(np.eye(3), (N_JOINTS, 1, 1)), atol=1e-9
    )
    np.testing.assert_allclose(np.linalg.det(pose.rotations), 1.0, atol=1e-9)
    np.testing.assert_allclose(bones(pose), bones(true), atol=1e-6)
    hand = JOINT_INDEX["HandLeft"]
    truth = body.joint_positions(true.root_position, true.rotations)
    assert np.linalg.norm(body.joint_positions(pose.root_position, pose.rotations)[hand] - truth[hand]) < 0.1
