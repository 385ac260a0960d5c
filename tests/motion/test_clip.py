"""The Motion type: validation, resampling (slerp), time slices; the rotation helpers."""

from __future__ import annotations

import numpy as np
import numpy.testing as npt
import pytest

from depthpose.geometry import rotation_about
from depthpose.kinematics import forward_kinematics, identity_rotations
from depthpose.motion.clip import Motion, SourceMotion, axis_rotations, compose_axis_rotations, slerp_matrices
from depthpose.motion.retarget import retarget, source_rest_joints
from depthpose.skeleton import N_JOINTS


def turning_motion(angles_deg, fps: float = 1.0) -> Motion:
    """Every joint turned by the given angle about z, the root moving along x by 1 per frame."""
    rotations = np.stack([np.broadcast_to(rotation_about("z", np.radians(a)), (N_JOINTS, 3, 3)) for a in angles_deg])
    root = np.stack([[float(k), 0.0, 0.0] for k in range(len(angles_deg))])
    return Motion(fps=fps, root_position=root, rotations=rotations, source="synthetic")


@pytest.fixture(scope="module")
def walk_motion(walk):
    return retarget(walk, source_rest_joints(walk))


def test_resample_120_to_30_keeps_the_poses_at_shared_times(walk_motion):
    slow = walk_motion.resample(30.0)
    assert slow.fps == 30.0 and slow.source == walk_motion.source
    assert slow.n_frames == (walk_motion.n_frames - 1) // 4 + 1
    npt.assert_allclose(slow.rotations, walk_motion.rotations[::4], atol=1e-12)
    npt.assert_allclose(slow.root_position, walk_motion.root_position[::4], atol=1e-12)
    npt.assert_allclose(slow.joints, walk_motion.joints[::4], atol=1e-12)
    # And back up: every 4th frame is again a 30 fps frame.
    fast = slow.resample(120.0)
    npt.assert_allclose(fast.rotations[::4], slow.rotations, atol=1e-12)


def test_resample_interpolates_by_slerp_and_lerp():
    motion = turning_motion([0.0, 90.0]).resample(4.0)
    assert motion.n_frames == 5
    for k, angle in enumerate([0.0, 22.5, 45.0, 67.5, 90.0]):
        npt.assert_allclose(motion.rotations[k, 7], rotation_about("z", np.radians(angle)), atol=1e-12)
    npt.assert_allclose(motion.root_position[:, 0], [0.0, 0.25, 0.5, 0.75, 1.0])


def test_slerp_takes_the_shorter_way():
    # From +170 to -170 degrees is 20 degrees through 180, not 340 through 0.
    middle = slerp_matrices(rotation_about("z", np.radians(170)), rotation_about("z", np.radians(-170)), 0.5)
    npt.assert_allclose(middle, rotation_about("z", np.pi), atol=1e-12)


def test_slice_time():
    motion = turning_motion(np.arange(240.0), fps=120.0)
    part = motion.slice_time(1.0, 0.5)
    assert part.n_frames == 60 and part.fps == 120.0
    npt.assert_array_equal(part.root_position[[0, -1], 0], [120.0, 179.0])
    assert part.duration == pytest.approx(0.5)
    assert motion.slice_time(1.9, 10.0).n_frames == 12
    with pytest.raises(ValueError, match="past the end of the clip"):
        motion.slice_time(2.0, 1.0)
    with pytest.raises(ValueError, match="`duration_s` must be > 0"):
        motion.slice_time(0.0, 0.0)


def test_duration_and_joint_positions(walk_motion, walk):
    assert walk_motion.duration == pytest.approx(343 / 120)
    npt.assert_allclose(walk_motion.times()[[0, 1]], [0.0, 1 / 120])
    rest = source_rest_joints(walk)
    npt.assert_array_equal(
        walk_motion.joint_positions(rest), forward_kinematics(rest, walk_motion.root_position, walk_motion.rotations)[0]
    )


def test_motion_validates_and_freezes_its_arrays():
    with pytest.raises(ValueError, match=r"`rotations` must be \(2, 20, 3, 3\)"):
        Motion(fps=30.0, root_position=np.zeros((2, 3)), rotations=identity_rotations((3,)), source="x")
    with pytest.raises(ValueError, match="`fps` must be a positive number"):
        Motion(fps=0.0, root_position=np.zeros((1, 3)), rotations=identity_rotations((1,)), source="x")
    with pytest.raises(ValueError, match="at least one frame"):
        Motion(fps=30.0, root_position=np.zeros((0, 3)), rotations=identity_rotations((0,)), source="x")
    with pytest.raises(ValueError, match=r"`joints` must be \(1, 20, 3\)"):
        Motion(
            fps=30.0,
            root_position=np.zeros((1, 3)),
            rotations=identity_rotations((1,)),
            source="x",
            joints=np.zeros((1, 19, 3)),
        )
    motion = Motion(
        fps=30.0, root_position=np.zeros((1, 3), np.float32), rotations=identity_rotations((1,)), source="x"
    )
    assert motion.root_position.dtype == np.float64
    with pytest.raises(ValueError, match="read-only"):
        motion.root_position[0, 0] = 1.0


def test_source_motion_needs_parents_before_children():
    def make(parents):
        n = len(parents)
        return SourceMotion(
            fps=120.0,
            source="x",
            bone_names=tuple("abc"[:n]),
            parents=parents,
            rest_heads=np.zeros((n, 3)),
            rest_tails=np.zeros((n, 3)),
            heads=np.zeros((1, n, 3)),
            tails=np.zeros((1, n, 3)),
            rotations=np.broadcast_to(np.eye(3), (1, n, 3, 3)),
        )

    assert make([-1, 0, 1]).n_frames == 1
    with pytest.raises(ValueError, match="parents before children"):
        make([-1, 2, 0])


@pytest.mark.parametrize("axis", ["x", "y", "z"])
def test_axis_rotations_match_the_reference(axis):
    angles = np.linspace(-3.0, 3.0, 7)
    npt.assert_allclose(axis_rotations(axis, angles), [rotation_about(axis, a) for a in angles], atol=1e-15)


def test_compose_axis_rotations_multiplies_in_the_listed_order():
    angles = np.array([0.3, -1.1, 2.0])
    want = rotation_about("z", 0.3) @ rotation_about("x", -1.1) @ rotation_about("y", 2.0)
    npt.assert_allclose(compose_axis_rotations("zxy", angles), want, atol=1e-15)
    npt.assert_allclose(compose_axis_rotations("", np.zeros((4, 0))), np.broadcast_to(np.eye(3), (4, 3, 3)))
    with pytest.raises(ValueError, match=r"`angles` must be \(\.\.\., 2\)"):
        compose_axis_rotations("xy", angles)
