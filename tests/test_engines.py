"""Engine coordinates (depthpose.engines), against examples worked by hand.

The camera frame: +X the camera's left, +Y up, +Z away from the camera, metres.  Each engine
sees it as its own default camera at the origin (the module docstring):

- Unity (left-handed; +X right, +Y up, +Z forward; metres): (X, Y, Z) -> (-X, Y, Z).
- Unreal (left-handed; +X forward, +Y right, +Z up; cm): (X, Y, Z) -> (100 Z, -100 X, 100 Y).
- Godot / glTF (right-handed; +X right, +Y up, -Z forward; metres): (X, Y, Z) -> (-X, Y, -Z).

A rotation by 90 degrees about a camera axis, worked by hand per engine: what it does to a
camera direction must be what the converted rotation does to the converted direction.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.testing as npt
import pytest

from depthpose.engines import (
    convert_directions,
    convert_points,
    convert_quaternions,
    engine,
    orientations_to_engine,
)
from depthpose.orientations import matrix_to_quaternion, rotate

C = math.sqrt(0.5)  # cos 45 = sin 45
#: 90 degrees about the camera's +X, +Y, +Z: (w, x, y, z).
ABOUT_X, ABOUT_Y, ABOUT_Z = [C, C, 0, 0], [C, 0, C, 0], [C, 0, 0, C]


@pytest.mark.parametrize(
    ("name", "point", "expected"),
    [
        # 1 m to the camera's left, 2 m up, 3 m away.
        ("unity", [1.0, 2.0, 3.0], [-1.0, 2.0, 3.0]),  # left is -X in Unity
        ("unreal", [1.0, 2.0, 3.0], [300.0, -100.0, 200.0]),  # 3 m forward (+X), 1 m left (-Y), 2 m up (+Z), cm
        ("godot", [1.0, 2.0, 3.0], [-1.0, 2.0, -3.0]),  # ahead of a Godot camera is -Z
        ("gltf", [1.0, 2.0, 3.0], [-1.0, 2.0, -3.0]),
        ("unity", [0.0, 0.0, 2.0], [0.0, 0.0, 2.0]),  # straight ahead: each engine's forward
        ("unreal", [0.0, 0.0, 2.0], [200.0, 0.0, 0.0]),
        ("godot", [0.0, 0.0, 2.0], [0.0, 0.0, -2.0]),
    ],
)
def test_a_point_by_hand(name, point, expected):
    npt.assert_allclose(convert_points(point, name), expected, atol=1e-12)


@pytest.mark.parametrize(
    ("name", "camera_rotation", "expected"),
    [
        # Unity: the X flip keeps the x part and negates y and z (handedness flips: angle -> -angle
        # about the mirrored axis): about +X stays about +X; about +Y and +Z turn the other way.
        ("unity", ABOUT_X, [C, C, 0, 0]),
        ("unity", ABOUT_Y, [C, 0, -C, 0]),
        ("unity", ABOUT_Z, [C, 0, 0, -C]),
        # Unreal: (w, x, y, z) -> (w, -z, x, -y).  Camera +X (left) is Unreal -Y; camera +Y (up)
        # is Unreal +Z; camera +Z (away) is Unreal +X.
        ("unreal", ABOUT_X, [C, 0, C, 0]),  # up -> away is Unreal's +Z -> +X: +90 about +Y
        ("unreal", ABOUT_Y, [C, 0, 0, -C]),  # away -> left is +X -> -Y: -90 about +Z
        ("unreal", ABOUT_Z, [C, -C, 0, 0]),  # left -> up is -Y -> +Z: -90 about +X
        # Godot: a half turn about Y (proper): (w, x, y, z) -> (w, -x, y, -z).
        ("godot", ABOUT_X, [C, -C, 0, 0]),  # up -> away is +Y -> -Z: -90 about +X
        ("godot", ABOUT_Y, [C, 0, C, 0]),
        ("godot", ABOUT_Z, [C, 0, 0, -C]),
    ],
)
def test_a_rotation_about_each_axis_by_hand(name, camera_rotation, expected):
    got = convert_quaternions(camera_rotation, name)
    npt.assert_allclose(got, expected, atol=1e-12)
    # What the rotation does to every camera axis, the converted one does to the converted axis.
    for axis in np.eye(3):
        npt.assert_allclose(
            rotate(got, convert_directions(axis, name)),
            convert_directions(rotate(camera_rotation, axis), name),
            atol=1e-12,
        )


def test_engine_handedness_and_names():
    assert engine("unity").flips_handedness and engine("Unreal").flips_handedness
    assert not engine("godot").flips_handedness
    with pytest.raises(ValueError, match="`engine` must be one of unity, unreal, godot, gltf, got 'blender'"):
        engine("blender")


def test_a_pose_converts_with_its_forward_kinematics(data_dir):
    """A whole pose: the engine's forward kinematics (its bone axis, its units) gives the
    converted joints, and the hierarchy composes in engine axes as in the camera's."""
    from depthpose.body import load_body_model
    from depthpose.geometry import rotvec_to_matrix
    from depthpose.orientations import quaternion_multiply
    from depthpose.skeleton import PARENTS

    body = load_body_model(data_dir)
    rng = np.random.default_rng(5)
    rotations = rotvec_to_matrix(rng.normal(scale=0.4, size=(20, 3)))
    o = body.orientations(np.array([0.1, -0.2, 2.5]), rotations)
    for name, axis in (("unity", [0, 1, 0]), ("unreal", [0, 0, 1]), ("godot", [0, 1, 0])):
        pose = orientations_to_engine(o, name)
        npt.assert_allclose(pose.bone_axis, axis)
        npt.assert_allclose(pose.positions, convert_points(o.joints(), name), atol=1e-12)
        npt.assert_allclose(pose.forward_kinematics(), pose.positions, atol=1e-9)
        composed = quaternion_multiply(pose.orientations[PARENTS[1:]], pose.local_orientations[1:])
        npt.assert_allclose(np.abs(np.sum(composed * pose.orientations[1:], axis=1)), 1.0, atol=1e-12)
    assert orientations_to_engine(o, "unreal").bone_lengths[1] == pytest.approx(100 * o.bone_lengths[1])


def test_unity_matrix_by_hand():
    """The Unity orientation is M R M^T with M = diag(-1, 1, 1): checked on a matrix."""
    r = np.array([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]])  # camera: 90 about +Z (left -> up)
    m = np.diag([-1.0, 1, 1])
    npt.assert_allclose(convert_quaternions(matrix_to_quaternion(r), "unity"), matrix_to_quaternion(m @ r @ m.T))
