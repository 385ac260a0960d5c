"""A synthetic pose database for the lookup tests (test_lookup, test_lookup_unseen)."""

from __future__ import annotations

import numpy as np

from depthpose.skeleton import N_JOINTS
from depthpose.tracker.database import PoseDatabase


def make_db(joints: np.ndarray) -> PoseDatabase:
    """A database of the normalised ``joints`` (n, 20, 3), identity rotations."""
    n = len(joints)
    return PoseDatabase(
        joints=joints,
        rotations=np.broadcast_to(np.eye(3), (n, N_JOINTS, 3, 3)),
        clip_index=np.zeros(n),
        frame_index=np.arange(n),
        clips=("synthetic",),
        threshold=0.05,
        fps=30.0,
        body_model="test",
        rest_joints=np.zeros((N_JOINTS, 3)),
    )
