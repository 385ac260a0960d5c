"""Reading a BVH file back with an independent reader: the `bvh` package (PyPI) parses it, the
forward kinematics here uses scipy's Euler angles; nothing of depthpose reads its own output."""

from __future__ import annotations

import numpy as np
from bvh import Bvh
from scipy.spatial.transform import Rotation


def bvh_joint_positions(text: str) -> tuple[dict[str, np.ndarray], float, Bvh]:
    """(T, 3) metres per BVH joint by forward kinematics of what `bvh` parses (centimetres)."""
    mocap = Bvh(text)
    names = mocap.get_joints_names()
    frames = np.array(mocap.frames, dtype=np.float64)
    world_rotation: dict[str, Rotation] = {}
    positions: dict[str, np.ndarray] = {}
    for name in names:  # parents come first in the file
        channels = mocap.joint_channels(name)
        start = mocap.get_joint_channels_index(name)
        values = frames[:, start : start + len(channels)]
        rotation_axes = "".join(c[0] for c in channels if c.endswith("rotation"))
        angles = values[:, [i for i, c in enumerate(channels) if c.endswith("rotation")]]
        local = Rotation.from_euler(rotation_axes.upper(), angles, degrees=True)  # intrinsic: Rz Rx Ry
        # The translation from the parent: the OFFSET, a position channel replacing its component.
        translation = np.tile(np.array(mocap.joint_offset(name), dtype=np.float64), (len(frames), 1))
        for i, c in enumerate(channels):
            if c.endswith("position"):
                translation[:, "XYZ".index(c[0])] = values[:, i]
        parent = mocap.joint_parent(name)
        if parent is None:
            positions[name] = translation
            world_rotation[name] = local
        else:
            positions[name] = positions[parent.name] + world_rotation[parent.name].apply(translation)
            world_rotation[name] = world_rotation[parent.name] * local
    return {n: p * 0.01 for n, p in positions.items()}, float(mocap.frame_time), mocap
