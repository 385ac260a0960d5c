"""Fixtures of the benchmark tests."""

import numpy as np
import pytest

from depthpose.skeleton import N_JOINTS
from depthpose.tracker.database import PoseDatabase


@pytest.fixture
def database_claiming():
    """A factory: a one-pose database that says it was built from the given clips."""

    def make(clips: tuple[str, ...]) -> PoseDatabase:
        return PoseDatabase(
            joints=np.zeros((1, N_JOINTS, 3)),
            rotations=np.tile(np.eye(3), (1, N_JOINTS, 1, 1)),
            clip_index=np.zeros(1),
            frame_index=np.zeros(1),
            clips=clips,
            threshold=0.02,
            fps=30.0,
            body_model="test",
            rest_joints=np.zeros((N_JOINTS, 3)),
        )

    return make
