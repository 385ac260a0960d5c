"""Joint orientations (depthpose.orientations): quaternions, the bone axes, forward kinematics."""

from __future__ import annotations

import numpy as np
import numpy.testing as npt
import pytest
from scipy.spatial.transform import Rotation

from depthpose.orientations import (
    BONE_AXIS,
    Orientations,
    absolute_from_hierarchical,
    hierarchical_from_absolute,
    matrix_to_quaternion,
    quaternion_multiply,
    quaternion_to_matrix,
    rotate,
)
from depthpose.skeleton import JOINT_INDEX, PARENTS


def wxyz(rotation: Rotation) -> np.ndarray:
    q = rotation.as_quat()  # scipy: (x, y, z, w)
    q = np.concatenate([q[..., 3:], q[..., :3]], axis=-1)
    return np.where(q[..., :1] < 0, -q, q)


def test_quaternions_agree_with_scipy_and_round_trip():
    rotations = Rotation.random(500, random_state=1)
    # Rotations near the identity and near half turns about each axis: Shepperd's branches.
    special = Rotation.from_rotvec(np.concatenate([np.eye(3) * np.pi, np.eye(3) * (np.pi - 1e-9), np.zeros((1, 3))]))
    for r in (rotations, special):
        q = matrix_to_quaternion(r.as_matrix())
        npt.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-15)
        assert (q[:, 0] >= 0).all()
        npt.assert_allclose(quaternion_to_matrix(q), r.as_matrix(), atol=1e-14)
        npt.assert_allclose(np.abs(np.sum(q * wxyz(r), axis=1)), 1.0, atol=1e-12)  # the same rotation
    a, b = Rotation.random(2, random_state=2)
    npt.assert_allclose(quaternion_to_matrix(quaternion_multiply(wxyz(a), wxyz(b))), (a * b).as_matrix(), atol=1e-14)


def test_hand_worked_quaternions():
    c = np.sqrt(0.5)
    # 90 degrees about +Z turns +X onto +Y: (w, x, y, z) = (cos 45, 0, 0, sin 45).
    npt.assert_allclose(matrix_to_quaternion([[0, -1, 0], [1, 0, 0], [0, 0, 1]]), [c, 0, 0, c], atol=1e-15)
    npt.assert_allclose(rotate([c, 0, 0, c], [1.0, 0, 0]), [0, 1, 0], atol=1e-15)
    # A half turn about +Y: (0, 0, 1, 0); it takes +Z to -Z.
    npt.assert_allclose(matrix_to_quaternion(np.diag([-1.0, 1, -1])), [0, 0, 1, 0], atol=1e-15)


@pytest.fixture(scope="module")
def clip(data_dir):
    """A second of the CMU boxing clip on the tracking model, and the model."""
    from depthpose.body import load_body_model
    from depthpose.motion.files import load_motion

    body = load_body_model(data_dir)
    motion = load_motion("02_05", body.rest_joints, data_dir=data_dir, fps=30).slice_time(0.0, 1.0)
    return body, motion


def test_orientations_reproduce_the_joints_of_a_scaled_body(clip):
    """On a person with other bone lengths: forward kinematics of the orientations with that
    person's bone lengths and the Kinect SDK's joint offsets gives the joints (< 1 mm; ~1e-15 m)."""
    base, motion = clip
    body = base.scaled({"ElbowLeft": 1.12, "KneeRight": 0.9, "Spine": 1.05}, height_m=1.8)
    lengths = np.linalg.norm(body.rest_joints - body.rest_joints[np.maximum(PARENTS, 0)], axis=1)
    worst = 0.0
    for root, rotations in zip(motion.root_position, motion.rotations):
        o = body.orientations(root, rotations)
        npt.assert_allclose(np.linalg.norm(o.absolute, axis=1), 1.0, atol=1e-12)
        npt.assert_allclose(np.linalg.norm(o.hierarchical, axis=1), 1.0, atol=1e-12)
        npt.assert_allclose(o.bone_lengths, lengths, atol=1e-12)
        worst = max(worst, float(np.abs(o.joints() - body.kinect_joints(root, rotations)).max()))
        npt.assert_allclose(o.pivots(), body.joint_positions(root, rotations), atol=1e-9)
        # The hierarchical orientations compose to the absolute ones, and back.
        npt.assert_allclose(absolute_from_hierarchical(o.hierarchical), o.absolute, atol=1e-12)
        npt.assert_allclose(hierarchical_from_absolute(o.absolute), o.hierarchical, atol=1e-12)
        # Each bone's +Y runs from the parent's pivot to its own.
        pivots = o.pivots()
        bone = pivots[1:] - pivots[PARENTS[1:]]
        along = rotate(o.absolute[1:], BONE_AXIS)
        npt.assert_allclose(np.sum(bone * along, axis=1), lengths[1:], atol=1e-9)
    assert worst < 1e-3


def test_the_bone_axes_at_rest_follow_the_documented_convention(clip):
    body, _ = clip
    o = body.orientations(np.zeros(3), np.broadcast_to(np.eye(3), (20, 3, 3)))
    axes = quaternion_to_matrix(o.absolute)  # columns: the bone's x, y, z in the model frame
    npt.assert_allclose(axes[0], np.eye(3), atol=1e-12)  # the root: the body's own axes
    thigh = axes[JOINT_INDEX["KneeLeft"]]
    assert thigh[1, 1] < -0.95  # +Y down the thigh, from hip to knee
    assert thigh[0, 0] < -0.9 and thigh[2, 2] > 0.9  # +X to the person's right, +Z forward
    arm = axes[JOINT_INDEX["ElbowLeft"]]
    # The model rests in an A-pose: the left upper arm's +Y runs out to the person's left (+X) and down.
    assert arm[0, 1] > 0.5 and arm[1, 1] < 0


def test_bad_orientations_are_refused_naming_the_field():
    good = dict(
        root_position=np.zeros(3),
        absolute=np.tile([1.0, 0, 0, 0], (20, 1)),
        hierarchical=np.tile([1.0, 0, 0, 0], (20, 1)),
        bone_lengths=np.full(20, 0.2),
        joint_offsets=np.zeros((20, 3)),
    )
    Orientations(**good)
    with pytest.raises(ValueError, match=r"`absolute\[3\]` is not a unit quaternion"):
        Orientations(**{**good, "absolute": np.where(np.arange(20)[:, None] == 3, 2.0, good["absolute"])})
    with pytest.raises(ValueError, match="`bone_lengths` must be"):
        Orientations(**{**good, "bone_lengths": np.full(20, np.nan)})
    with pytest.raises(ValueError, match=r"`joint_offsets` must be \(20, 3\)"):
        Orientations(**{**good, "joint_offsets": np.zeros(3)})
    # A file's rounded quaternions are renormalised; far from unit they are refused.
    rounded = Orientations(**good).to_dict()
    rounded["absolute"][0] = [0.99999, 0, 0, 0]
    assert np.linalg.norm(Orientations.from_dict(rounded).absolute[0]) == pytest.approx(1.0, abs=1e-15)
    rounded["absolute"][0] = [0.9, 0, 0, 0]
    with pytest.raises(ValueError, match="unit quaternion"):
        Orientations.from_dict(rounded)
