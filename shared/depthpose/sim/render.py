"""Z-buffer rasterisation of triangle meshes into depth images (the simulator's camera).

The simulator stands in for the paper's depth camera (Baak et al. 2011, Sect. 2): a
body mesh in the camera frame is rendered to the depth the sensor would measure
before noise, see :mod:`depthpose.sim.sensor` for the noise and :mod:`depthpose.sim.scene`
for the static background.

Conventions (see :mod:`depthpose.camera`): +X is the camera's left, +Y up, +Z forward,
``u = cx - fx X / Z``, ``v = cy - fy Y / Z``; pixel (row v, column u) has its centre at
the integer coordinates (u, v).  A depth value is the Z coordinate (not the ray length)
of the nearest surface through the pixel centre.
"""

from __future__ import annotations

import numpy as np

from depthpose._jit import njit
from depthpose.camera import Intrinsics

#: Triangles with a vertex nearer than this (metres, camera Z) are skipped, not clipped:
#: an actor that close to a depth camera is far inside its minimum range anyway.
NEAR_M = 0.05


@njit(cache=True)
def _edge(ua, va, ub, vb, pu, pv):
    """Twice the signed area of (a, b, p): > 0 when p is left of a->b in (u, v)."""
    return (ub - ua) * (pv - va) - (vb - va) * (pu - ua)


@njit(cache=True)
def _canonical_edge(ia, ib, us, vs, pu, pv):
    """``_edge`` evaluated in the order of the vertex indices.

    Two triangles sharing an edge evaluate it from the same endpoint, so they get
    exactly opposite values and no pixel centre on a shared edge falls in a crack.
    """
    if ia < ib:
        return _edge(us[ia], vs[ia], us[ib], vs[ib], pu, pv)
    return -_edge(us[ib], vs[ib], us[ia], vs[ia], pu, pv)


@njit(cache=True)
def _rasterise(vertices, faces, fx, fy, cx, cy, near, depth, face_index, track_faces):
    height, width = depth.shape
    n = vertices.shape[0]
    us = np.empty(n)
    vs = np.empty(n)
    inv_z = np.empty(n)
    for i in range(n):
        z = vertices[i, 2]
        if z < near:
            inv_z[i] = -1.0  # marks a vertex in front of the near plane
            us[i] = 0.0
            vs[i] = 0.0
        else:
            inv_z[i] = 1.0 / z
            us[i] = cx - fx * vertices[i, 0] / z
            vs[i] = cy - fy * vertices[i, 1] / z
    for f in range(faces.shape[0]):
        i0 = faces[f, 0]
        i1 = faces[f, 1]
        i2 = faces[f, 2]
        if inv_z[i0] < 0.0 or inv_z[i1] < 0.0 or inv_z[i2] < 0.0:
            continue
        if _edge(us[i0], vs[i0], us[i1], vs[i1], us[i2], vs[i2]) == 0.0:
            continue  # degenerate in the image: seen edge-on, covers no area
        umin = max(0, int(np.ceil(min(us[i0], us[i1], us[i2]))))
        umax = min(width - 1, int(np.floor(max(us[i0], us[i1], us[i2]))))
        vmin = max(0, int(np.ceil(min(vs[i0], vs[i1], vs[i2]))))
        vmax = min(height - 1, int(np.floor(max(vs[i0], vs[i1], vs[i2]))))
        for v in range(vmin, vmax + 1):
            pv = float(v)
            for u in range(umin, umax + 1):
                pu = float(u)
                w0 = _canonical_edge(i1, i2, us, vs, pu, pv)
                w1 = _canonical_edge(i2, i0, us, vs, pu, pv)
                w2 = _canonical_edge(i0, i1, us, vs, pu, pv)
                inside = (w0 >= 0.0 and w1 >= 0.0 and w2 >= 0.0) or (w0 <= 0.0 and w1 <= 0.0 and w2 <= 0.0)
                total = w0 + w1 + w2
                if not inside or total == 0.0:
                    continue
                # 1/Z is affine in screen space over a planar triangle.
                iz = (w0 * inv_z[i0] + w1 * inv_z[i1] + w2 * inv_z[i2]) / total
                z = 1.0 / iz
                if z < depth[v, u]:
                    depth[v, u] = z
                    if track_faces:
                        face_index[v, u] = f


def render_depth(
    vertices: np.ndarray,
    faces: np.ndarray,
    intrinsics: Intrinsics,
    *,
    out: np.ndarray | None = None,
    return_face_index: bool = False,
    near_m: float = NEAR_M,
):
    """Depth image of a triangle mesh by z-buffer rasterisation.

    Every triangle is drawn whatever its winding (no back-face culling).  A pixel is
    covered when its centre lies inside or on the border of the projected triangle;
    its depth is 1/Z interpolated linearly in screen space, which equals the Z of the
    ray-triangle intersection for a planar triangle.  Triangles with a vertex nearer
    than ``near_m`` are skipped (not clipped).

    Parameters
    ----------
    vertices : (n, 3) float
        Mesh vertices in the camera frame, metres.
    faces : (m, 3) int
        Vertex indices of each triangle.
    intrinsics : Intrinsics
        The camera; the image is ``intrinsics.shape``.
    out : (H, W) float32, optional
        C-contiguous buffer to render into; it is overwritten (reset to ``inf`` first).
    return_face_index : bool
        Also return the index of the triangle seen at each pixel.
    near_m : float
        Near plane, metres.

    Returns
    -------
    depth : (H, W) float32
        Z of the nearest surface, metres; ``inf`` where no triangle covers the pixel.
    face_index : (H, W) int32
        Only with ``return_face_index``: the triangle seen at each pixel, -1 for none
        (a ground-truth silhouette is ``face_index >= 0``).

    Examples
    --------
    >>> from depthpose.camera import SR4000
    >>> v = np.array([[-1.0, -1.0, 2.0], [1.0, -1.0, 2.0], [0.0, 1.0, 2.0]])
    >>> depth = render_depth(v, np.array([[0, 1, 2]]), SR4000)
    >>> float(depth[71, 87])
    2.0
    """
    vertices = np.ascontiguousarray(vertices, dtype=np.float64)
    if vertices.ndim != 2 or vertices.shape[1] != 3:
        raise ValueError(f"`vertices` must be (n, 3), got {vertices.shape}")
    if not np.all(np.isfinite(vertices)):
        raise ValueError("`vertices` must be finite")
    faces = np.asarray(faces)
    if faces.ndim != 2 or faces.shape[1] != 3 or not np.issubdtype(faces.dtype, np.integer):
        raise ValueError(f"`faces` must be (m, 3) integer, got {faces.shape} {faces.dtype}")
    faces = np.ascontiguousarray(faces, dtype=np.int64)
    if faces.size and (faces.min() < 0 or faces.max() >= len(vertices)):
        raise ValueError(f"`faces` index vertices 0..{len(vertices) - 1}, got {faces.min()}..{faces.max()}")
    if not near_m > 0:
        raise ValueError(f"`near_m` must be positive, got {near_m!r}")
    shape = intrinsics.shape
    if out is None:
        out = np.empty(shape, dtype=np.float32)
    elif out.shape != shape or out.dtype != np.float32 or not out.flags.c_contiguous:
        raise ValueError(f"`out` must be a C-contiguous {shape} float32 array, got {out.shape} {out.dtype}")
    out.fill(np.inf)
    face_index = np.full(shape if return_face_index else (0, 0), -1, dtype=np.int32)
    _rasterise(
        vertices,
        faces,
        float(intrinsics.fx),
        float(intrinsics.fy),
        float(intrinsics.cx),
        float(intrinsics.cy),
        float(near_m),
        out,
        face_index,
        return_face_index,
    )
    if return_face_index:
        return out, face_index
    return out
