"""Late fusion by two sparse Hausdorff distances (paper Sect. 3.4).

Each hypothesis (the locally optimised previous pose, the refined database pose) is
scored by ``d(mesh -> cloud)``, the distances from the posed vertex subset C that faces
the camera to their closest cloud points, plus ``d(cloud -> mesh)``, the distances from
the first 20 geodesic extrema of the cloud to their closest posed mesh vertex.  The
hypothesis with the smaller sum wins.

Both terms are means (not sums) so that a hypothesis is not rewarded for hiding vertices
from the camera, and each distance is truncated at ``truncate_m`` so that one wild
correspondence cannot decide the vote.
"""

from __future__ import annotations

import numpy as np

from depthpose._jit import njit

TRUNCATE_M = 0.3  # a distance counts at most this much (metres)


def mesh_to_cloud_distance(distances: np.ndarray, *, truncate_m: float = TRUNCATE_M) -> float:
    """Sparse d(mesh -> cloud): the mean of the camera-facing C vertices' distances to the cloud.

    Parameters
    ----------
    distances : (k,) float
        Distance of each posed C vertex that faces the camera to its nearest cloud point
        (``inf`` beyond the query bound), e.g. from ``cKDTree.query``; none facing counts as
        the truncation distance.
    """
    distances = np.asarray(distances, dtype=np.float64)
    if distances.size == 0:
        return truncate_m
    return float(np.minimum(distances, truncate_m).mean())


def cloud_to_mesh_distance(extrema: np.ndarray, mesh_vertices: np.ndarray, *, truncate_m: float = TRUNCATE_M) -> float:
    """Sparse d(cloud -> mesh): mean distance from the geodesic extrema to the posed mesh.

    Parameters
    ----------
    extrema : (e, 3) float
        The first 20 geodesic extrema of the cloud (camera frame).
    mesh_vertices : (n, 3) float
        All posed mesh vertices.
    """
    if len(extrema) == 0:
        return 0.0
    nearest = _nearest_distances(
        np.ascontiguousarray(extrema, dtype=np.float64), np.ascontiguousarray(mesh_vertices, dtype=np.float64)
    )
    return float(np.minimum(nearest, truncate_m).mean())


def nearest_distances(points: np.ndarray, targets: np.ndarray) -> np.ndarray:
    """(n,) distance of each of ``points`` (n, 3) to its nearest of ``targets`` (m, 3), by
    exhaustive search (for a few hundred of each)."""
    return _nearest_distances(
        np.ascontiguousarray(points, dtype=np.float64), np.ascontiguousarray(targets, dtype=np.float64)
    )


@njit(cache=True)
def _nearest_distances(points, targets):
    """Distance of each point to its nearest target, by exhaustive search (20 x ~1,600)."""
    out = np.empty(points.shape[0])
    for i in range(points.shape[0]):
        best = np.inf
        for j in range(targets.shape[0]):
            dx = points[i, 0] - targets[j, 0]
            dy = points[i, 1] - targets[j, 1]
            dz = points[i, 2] - targets[j, 2]
            d = dx * dx + dy * dy + dz * dz
            if d < best:
                best = d
        out[i] = np.sqrt(best)
    return out


def vote(scores: dict[str, tuple[float, float]]) -> str:
    """The hypothesis whose two distances sum to the least (ties go to the first)."""
    return min(scores, key=lambda name: sum(scores[name]))
