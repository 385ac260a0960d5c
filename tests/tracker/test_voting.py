"""The two sparse Hausdorff distances of the vote (paper Sect. 3.4), on hand-made cases."""

import numpy as np
import pytest
from scipy.spatial import cKDTree

from depthpose.tracker.voting import cloud_to_mesh_distance, mesh_to_cloud_distance, vote


def test_mesh_to_cloud_is_the_truncated_mean_distance_of_the_facing_vertices():
    cloud = np.array([[0.0, 0.0, 2.0], [1.0, 0.0, 2.0]])
    facing = np.array([[0.0, 0.0, 2.1], [1.0, 0.0, 2.3]])
    distances, _ = cKDTree(cloud).query(facing, distance_upper_bound=0.5)
    assert mesh_to_cloud_distance(distances) == pytest.approx((0.1 + 0.3) / 2)
    # Truncation: a wild vertex (beyond the query bound: inf) counts at most truncate_m.
    distances, _ = cKDTree(cloud).query([[0.0, 0.0, 2.1], [1.0, 0.0, 9.0]], distance_upper_bound=0.5)
    assert mesh_to_cloud_distance(distances, truncate_m=0.5) == pytest.approx(0.3)
    assert mesh_to_cloud_distance(np.zeros(0), truncate_m=0.5) == 0.5  # nothing faces the camera


def test_cloud_to_mesh_is_the_mean_distance_of_the_extrema_to_the_mesh():
    mesh = np.array([[0.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    extrema = np.array([[0.0, 0.2, 0.0], [0.0, 1.0, 0.4], [3.0, 0.0, 0.0]])
    assert cloud_to_mesh_distance(extrema, mesh, truncate_m=1.0) == pytest.approx((0.2 + 0.4 + 1.0) / 3)
    assert cloud_to_mesh_distance(np.zeros((0, 3)), mesh) == 0.0


def test_vote_takes_the_smaller_sum():
    assert vote({"local": (0.02, 0.05), "database": (0.03, 0.01)}) == "database"
    assert vote({"local": (0.02, 0.01), "database": (0.03, 0.01)}) == "local"
