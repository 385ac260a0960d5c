"""Poses in the coordinates of game engines: Unity, Unreal and Godot (glTF).

depthpose's camera frame (docs/messages.md, "Camera frame"; the Kinect SDK's): metres, origin
at the sensor, **+X to the camera's left, +Y up, +Z along the view** (away from the camera), a
right-handed frame.  Each engine's frame here is that camera placed as the engine's own camera
at the origin in its default pose: what the depth camera sees lies in front of it, its left
stays left and up stays up.  So a conversion is a change of axes ``M`` (and of unit):

============  ==========================  ==========================================  ==========
engine        axes                        a camera-frame point (X, Y, Z) becomes       unit
============  ==========================  ==========================================  ==========
``unity``     left-handed, Y up, Z fwd    ``(-X, Y, Z)``                                metres
``unreal``    left-handed, Z up, X fwd    ``(100 Z, -100 X, 100 Y)``                    centimetres
``godot``     right-handed, Y up, -Z fwd  ``(-X, Y, -Z)`` (also glTF: a camera looks    metres
              (glTF's axes too)           along -Z, an asset faces +Z)
============  ==========================  ==========================================  ==========

A rotation ``R`` (a joint's orientation) becomes ``M R M^T``: the same turn seen in the engine's
axes, acting on engine vectors.  As a quaternion ``(w, v)`` that is ``(w, det(M) M v)``: the
axis is carried over and, where the handedness flips (Unity, Unreal), the angle changes sign
so that the turn is the same in the world.  Quaternions stay (w, x, y, z) here; every engine's
own constructor takes (x, y, z, w): Unity ``new Quaternion(x, y, z, w)``, Unreal
``FQuat(X, Y, Z, W)``, Godot ``Quaternion(x, y, z, w)``.

The bone axes turn with the frame: a bone's axis along the bone is ``M (0, 1, 0)`` in engine
axes (:attr:`EnginePose.bone_axis`): +Y in Unity and Godot, +Z in Unreal.  Forward kinematics in
engine coordinates is then that of :mod:`depthpose.orientations` with this axis.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from depthpose.orientations import BONE_AXIS, Orientations, canonical, rotate
from depthpose.skeleton import JOINT_NAMES, N_JOINTS, PARENTS


@dataclass(frozen=True, eq=False)
class Engine:
    """A game engine's coordinate convention."""

    name: str
    axes: np.ndarray  # (3, 3) M: engine vector = M @ camera vector (before the unit)
    units_per_metre: float
    description: str

    @property
    def flips_handedness(self) -> bool:
        return bool(np.linalg.det(self.axes) < 0)


ENGINES: dict[str, Engine] = {
    "unity": Engine(
        "unity",
        np.array([[-1.0, 0, 0], [0, 1, 0], [0, 0, 1]]),
        1.0,
        "left-handed, +X right, +Y up, +Z forward, metres",
    ),
    "unreal": Engine(
        "unreal",
        np.array([[0.0, 0, 1], [-1, 0, 0], [0, 1, 0]]),
        100.0,
        "left-handed, +X forward, +Y right, +Z up, centimetres",
    ),
    "godot": Engine(
        "godot",
        np.array([[-1.0, 0, 0], [0, 1, 0], [0, 0, -1]]),
        1.0,
        "right-handed, +X right, +Y up, -Z forward (glTF's axes), metres",
    ),
}
#: glTF's axes are Godot's.
ENGINES["gltf"] = ENGINES["godot"]


def engine(name: str) -> Engine:
    """The engine called ``name`` (:data:`ENGINES`); ``ValueError`` naming the choices."""
    try:
        return ENGINES[name.lower()]
    except (KeyError, AttributeError):
        raise ValueError(f"`engine` must be one of {', '.join(ENGINES)}, got {name!r}") from None


def convert_points(points: np.ndarray, name: str) -> np.ndarray:
    """(..., 3) camera-frame points (metres) in the engine's axes and unit."""
    e = engine(name)
    return e.units_per_metre * np.einsum("ab,...b->...a", e.axes, np.asarray(points, dtype=np.float64))


def convert_directions(vectors: np.ndarray, name: str) -> np.ndarray:
    """(..., 3) camera-frame directions (no unit) in the engine's axes."""
    return np.einsum("ab,...b->...a", engine(name).axes, np.asarray(vectors, dtype=np.float64))


def convert_quaternions(quaternions: np.ndarray, name: str) -> np.ndarray:
    """(..., 4) camera-frame rotations (w, x, y, z) in the engine's axes (w, x, y, z), ``w >= 0``."""
    e = engine(name)
    q = np.asarray(quaternions, dtype=np.float64)
    vector = np.linalg.det(e.axes) * np.einsum("ab,...b->...a", e.axes, q[..., 1:])
    return canonical(np.concatenate([q[..., :1], vector], axis=-1))


def convert_matrices(matrices: np.ndarray, name: str) -> np.ndarray:
    """(..., 3, 3) camera-frame rotation matrices as ``M R M^T``."""
    m = engine(name).axes
    return m @ np.asarray(matrices, dtype=np.float64) @ m.T


@dataclass(frozen=True, eq=False)
class EnginePose:
    """A pose in an engine's coordinates (see the module docstring); arrays in joint order.

    Attributes
    ----------
    engine : str
    positions : (20, 3) float64
        The joints (where the Kinect SDK puts them), engine axes and unit.
    pivots : (20, 3) float64
        Where the bones turn (the root's: the avatar's hips), engine axes and unit.
    orientations, local_orientations : (20, 4) float64
        Absolute and hierarchical orientations, (w, x, y, z) in engine axes.
    bone_lengths : (20,) float64
        Engine unit.
    offsets : (20, 3) float64
        The joints from their pivots in their bones' axes, engine axes and unit.
    bone_axis : (3,) float64
        The bones' axis along the bone, in engine axes.
    """

    engine: str
    positions: np.ndarray
    pivots: np.ndarray
    orientations: np.ndarray
    local_orientations: np.ndarray
    bone_lengths: np.ndarray
    offsets: np.ndarray
    bone_axis: np.ndarray

    def joint(self, name: str) -> dict[str, Any]:
        """One joint's values as plain lists (position, pivot, orientation, local_orientation)."""
        j = JOINT_NAMES.index(name)
        return {
            "position": self.positions[j].tolist(),
            "pivot": self.pivots[j].tolist(),
            "orientation": self.orientations[j].tolist(),
            "local_orientation": self.local_orientations[j].tolist(),
        }

    def forward_kinematics(self) -> np.ndarray:
        """(20, 3) the joints again, by forward kinematics in engine coordinates (a check and
        the recipe an engine script follows): pivots along ``bone_axis``, then the offsets."""
        bones = self.bone_lengths[:, None] * rotate(self.orientations, self.bone_axis)
        pivots = np.empty((N_JOINTS, 3))
        pivots[0] = self.pivots[0]
        for j in range(1, N_JOINTS):
            pivots[j] = pivots[PARENTS[j]] + bones[j]
        return pivots + rotate(self.orientations, self.offsets)


def orientations_to_engine(o: Orientations, name: str) -> EnginePose:
    """The pose of orientations ``o`` (camera frame) in an engine's coordinates."""
    e = engine(name)
    return EnginePose(
        engine=e.name,
        positions=convert_points(o.joints(), name),
        pivots=convert_points(o.pivots(), name),
        orientations=convert_quaternions(o.absolute, name),
        local_orientations=convert_quaternions(o.hierarchical, name),
        bone_lengths=e.units_per_metre * o.bone_lengths,
        offsets=convert_points(o.joint_offsets, name),
        bone_axis=convert_directions(BONE_AXIS, name),
    )


def orientations_of(joints: Sequence[Any]) -> Orientations | None:
    """The orientations of a pose's 20 joints (:class:`depthpose.client.Joint` s); None when a
    joint has no orientation or position.  The root's pivot is its position less its offset."""
    if (
        len(joints) != N_JOINTS
        or any(
            j.orientation is None or j.local_orientation is None or j.bone_length is None or j.offset is None
            for j in joints
        )
        or joints[0].position is None
    ):
        return None
    absolute = np.array([j.orientation for j in joints], dtype=np.float64)
    offsets = np.array([j.offset for j in joints], dtype=np.float64)
    return Orientations(
        root_position=np.asarray(joints[0].position, dtype=np.float64) - rotate(absolute[0], offsets[0]),
        absolute=absolute,
        hierarchical=np.array([j.local_orientation for j in joints], dtype=np.float64),
        bone_lengths=np.array([j.bone_length for j in joints], dtype=np.float64),
        joint_offsets=offsets,
    )


def to_engine(pose: Any, name: str) -> EnginePose | None:
    """A :class:`depthpose.client.SkeletonPose` in an engine's coordinates; None when it has no
    orientations (no person, or from a schema 1 sender)."""
    engine(name)  # the name is checked first
    o = orientations_of(pose.joints)
    return None if o is None else orientations_to_engine(o, name)
