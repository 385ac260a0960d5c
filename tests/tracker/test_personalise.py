"""The person's body shape while tracking (Helten et al. 2013): the shape derivative, the groups,
and the estimate on simulated actors of other sizes."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from depthpose.body import load_body_model
from depthpose.body.model import scaled_rest
from depthpose.camera import camera_preset
from depthpose.motion.files import load_motion
from depthpose.sim.sensor import sensor_preset
from depthpose.sim.simulate import Placement, simulate_clip
from depthpose.skeleton import JOINT_INDEX, N_JOINTS
from depthpose.tracker import _localopt_kernels as kernels
from depthpose.tracker.database_build import load_or_build_default_database
from depthpose.tracker.localopt import CloudIndex, LocalOptimiser, Pose
from depthpose.tracker.personalise import GROUP_OF_JOINT, N_GROUPS, SHAPE_GROUPS, joint_scales, personal_body
from depthpose.tracker.tracker import FeatureExtractor, Tracker, TrackerParams


@pytest.fixture(scope="module")
def body(data_dir):
    return load_body_model(data_dir)


def test_groups_cover_every_bone_once():
    assert GROUP_OF_JOINT.shape == (N_JOINTS, N_GROUPS)
    assert GROUP_OF_JOINT[0].sum() == 0 and (GROUP_OF_JOINT[1:].sum(axis=1) == 1).all()
    scales = joint_scales(np.array([1.1, 0.9, 1.2, 0.8]))
    assert scales[JOINT_INDEX["HipCenter"]] == 1.0
    assert scales[JOINT_INDEX["KneeLeft"]] == scales[JOINT_INDEX["FootRight"]] == 0.8
    assert [name for name, _ in SHAPE_GROUPS] == ["torso", "width", "arms", "legs"]
    with pytest.raises(ValueError, match="positive"):
        joint_scales(np.array([1.0, 1.0, -1.0, 1.0]))


def test_lengths_only_scaling_keeps_the_limbs_thickness(body):
    scales = np.ones(N_JOINTS)
    scales[JOINT_INDEX["KneeLeft"]] = 1.2  # the left thigh 20 % longer
    joints, vertices = scaled_rest(body.rest_joints, body.rest_vertices, body.weights, scales, lengths_only=True)
    hip, knee = joints[JOINT_INDEX["HipLeft"]], joints[JOINT_INDEX["KneeLeft"]]
    rest_hip, rest_knee = body.rest_joints[JOINT_INDEX["HipLeft"]], body.rest_joints[JOINT_INDEX["KneeLeft"]]
    assert np.linalg.norm(knee - hip) == pytest.approx(1.2 * np.linalg.norm(rest_knee - rest_hip))
    thigh = body.segment == JOINT_INDEX["KneeLeft"]

    def radius(v, a, b):
        axis = (b - a) / np.linalg.norm(b - a)
        rel = v - a
        return np.linalg.norm(rel - np.outer(rel @ axis, axis), axis=1)

    np.testing.assert_allclose(
        radius(vertices[thigh], hip, knee), radius(body.rest_vertices[thigh], rest_hip, rest_knee), atol=0.012
    )  # blended vertices near the joints move a little


def test_shape_derivative_matches_finite_differences(data_dir, body):
    motion = load_motion("02_05", body.rest_joints, data_dir=data_dir, fps=30.0).slice_time(0.0, 0.1)
    actor = body.scaled(1.1)
    recording = simulate_clip(
        motion, actor, camera_preset("sr4000"), sensor_preset("sr4000"), placement=Placement(distance_m=3.5), seed=2
    )
    features = FeatureExtractor().extract(recording.depth[0], recording.intrinsics, recording.background)
    optimiser = LocalOptimiser(body)
    index = CloudIndex(features.cloud, features.intrinsics)
    pose = Pose(np.array([0.0, 0.0, 3.5]), np.tile(np.diag([-1.0, 1.0, -1.0]), (N_JOINTS, 1, 1)))
    pose.rotations[1:] = np.eye(3)
    x, weight, residual = optimiser.pairs(pose, index, depth_m=features.depth_m, silhouette=features.silhouette)
    assert (weight > 0).sum() > 100
    step = 1e-5
    derivative = np.empty(x.shape + (N_GROUPS,))
    for g in range(N_GROUPS):
        scales = np.ones(N_GROUPS)
        scales[g] = np.exp(step)
        joints, vertices = personal_body(body, scales)
        derivative[..., g] = (optimiser.reshaped(joints, vertices).subset_vertices(pose)[0] - x) / step
    root, rotations = np.array(pose.root_position), np.array(pose.rotations)
    positions, glob, _, _, _ = kernels._posed_subset(*optimiser._skinning, root, rotations)
    sk, model = optimiser._skinning, optimiser._model
    _, shape, gradient = kernels._shape_normal_equations(
        x,
        weight,
        residual,
        glob,
        positions[model[1]],
        model[2],
        model[3],
        model[4],
        sk[4],
        sk[5],
        sk[6],
        sk[7],
        sk[3],
        sk[1],
        GROUP_OF_JOINT,
    )
    want_gradient = np.einsum("kag,ka->g", derivative, residual)
    want_shape = np.einsum("k,kag,kah->gh", weight, derivative, derivative)
    np.testing.assert_allclose(gradient, want_gradient, rtol=0.02, atol=1e-3 * np.abs(want_gradient).max())
    np.testing.assert_allclose(shape, want_shape, rtol=0.02, atol=1e-3 * np.abs(want_shape).max())


@pytest.mark.parametrize("size", [0.85, 1.15])
def test_tracking_a_person_of_another_size(data_dir, body, size):
    """Punches of an actor scaled by ``size``, 3 s: the estimated size moves towards the
    actor's, and from 2 s on the joints come nearer than with the model's own shape
    (measured 2026-12-18 with the two-pass start: x1.15 101.0 -> 61.1 mm, x0.85 122.9 ->
    62.8 mm; before it x1.15 82.8 -> 56.1: single starts differ)."""
    database = load_or_build_default_database(body, data_dir=data_dir)
    actor = body.scaled(size)
    motion = load_motion("02_05", actor.rest_joints, data_dir=data_dir, fps=30.0).slice_time(0.0, 3.0)
    recording = simulate_clip(
        motion, actor, camera_preset("sr4000"), sensor_preset("sr4000"), placement=Placement(distance_m=3.7), seed=1
    )
    errors, scales = {}, None
    for personalise in (False, True):
        tracker = Tracker(body, database, params=replace(TrackerParams(), personalise=personalise))
        tracker.reset()
        per_frame = []
        for frame in recording:
            estimate = tracker.track(frame.depth, recording.intrinsics, recording.background)
            per_frame.append(np.nanmean(np.linalg.norm(estimate.joints - frame.joints, axis=-1)))
        errors[personalise] = float(np.mean(per_frame[60:]))
        if personalise:
            scales = tracker.fusion.group_scales
    mean_scale = float(np.exp(np.mean(np.log(scales))))
    assert errors[True] < errors[False] - 0.010, errors
    # At least 40 % of the way to the actor's size after 3 s (the estimate under-reaches,
    # the growth most; measured 2026-12-22 with prior_weight 0.2: x1.15 -> 1.071, 47 % of
    # the way; x0.85 -> 0.858, 95 %; with 1.0 on 2026-12-18: 1.045 and 0.911).  The estimate
    # is about 3 % small at every size (x1.0 -> 0.969): the contour removal shaves the top of
    # the head and the soles, and a stronger pull to the model's size (prior_weight 1.0) hid
    # that at x1.0 at the cost of every other size.
    assert abs(mean_scale - size) < 0.6 * abs(1.0 - size), scales
