"""numba kernels of the local optimisation (paper Sect. 3.1); see :mod:`depthpose.tracker.localopt`.

A whole fit runs here (`_fit`), in float64, on contiguous arrays: per iteration forward
kinematics and blended skinning of the subset C (`_posed_subset`), the occlusion test
(`_unoccluded`), the nearest cloud points of the visible vertices through the camera image
(`_nearest_points`, over the buckets of `_bucket_cloud`), the correspondences
(`_correspondences`), the normal equations (`_normal_equations`), the damped solve
(`_damped_step`), the update of the pose (`_apply_step`) and the joint limits
(`_clamp_to_limits`); `_gauss_newton_step` chains the last five.  The public wrappers are
:class:`depthpose.tracker.localopt.LocalOptimiser` and
:class:`depthpose.tracker.localopt.CloudIndex`; tests/tracker/test_localopt.py holds the
numpy reference of every kernel (cKDTree for the nearest points).

Strategy: the Jacobian row block of a correspondence depends only on its C vertex, so the
pairs are first summed per vertex (total weight ``W_v``, weighted residual ``R_v``) and
``J^T W J = sum_v W_v J_v^T J_v``, ``J^T W r = sum_v J_v^T R_v``.  A vertex moves only with
the translation and the joints ``k`` of nonzero subtree weight ``s_k`` (its ancestors), so
only those blocks are touched; with ``u_k = s_k (x - q_k)`` the rotation columns are
``J_k = -[u_k]_x`` and the blocks have the closed forms
``J_k^T J_l = (u_k . u_l) I - u_l u_k^T``, ``J_t^T J_k = -[u_k]_x``, ``J_k^T R = u_k x R``.
The damped system is solved by a Cholesky factorisation that eliminates the leaf joints
first, so the factor stays within each row's envelope (see `_damped_step`).
"""

from __future__ import annotations

import numpy as np

from depthpose._jit import njit
from depthpose.tracker.silhouette import silhouette_target

_EPS = 1e-12  # as depthpose.geometry: guards the division by the angle
_SMALL_SIN = 1e-6  # as depthpose.geometry.matrix_to_rotvec: sin(angle) below this is 0 or pi
_MIN_CORRESPONDENCES = 6  # fewer model -> cloud pairs: the step is not attempted
#: Points nearer the camera plane than this (metres) are not projected: they spill (the
#: index scans them for every query), and a query sphere reaching this near searches the
#: whole image.
_MIN_DEPTH = 1e-6
#: Half-width (pixels) of the first window searched around a query's own pixel.
_SEED_RADIUS = 1
#: A pixel box is widened by this (pixels) against rounding in the projection.
_BOX_SLACK_PX = 1e-6


@njit(cache=True)
def _rotvec_to_matrix(rv, out):
    """Rodrigues' formula for one (3,) rotation vector into the (3, 3) ``out``."""
    theta = np.sqrt(rv[0] * rv[0] + rv[1] * rv[1] + rv[2] * rv[2])
    scale = max(theta, _EPS)
    kx, ky, kz = rv[0] / scale, rv[1] / scale, rv[2] / scale
    s, c = np.sin(theta), 1.0 - np.cos(theta)
    kk = kx * kx + ky * ky + kz * kz  # K @ K = k k^T - |k|^2 I
    out[0, 0] = 1.0 + c * (kx * kx - kk)
    out[0, 1] = -s * kz + c * kx * ky
    out[0, 2] = s * ky + c * kx * kz
    out[1, 0] = s * kz + c * ky * kx
    out[1, 1] = 1.0 + c * (ky * ky - kk)
    out[1, 2] = -s * kx + c * ky * kz
    out[2, 0] = -s * ky + c * kz * kx
    out[2, 1] = s * kx + c * kz * ky
    out[2, 2] = 1.0 + c * (kz * kz - kk)


@njit(cache=True)
def _matrix_to_rotvec(m, out):
    """One (3, 3) rotation matrix to its (3,) rotation vector, angle in [0, pi]."""
    cos = min(max((m[0, 0] + m[1, 1] + m[2, 2] - 1.0) / 2.0, -1.0), 1.0)
    theta = np.arccos(cos)
    ax, ay, az = m[2, 1] - m[1, 2], m[0, 2] - m[2, 0], m[1, 0] - m[0, 1]
    sin = np.sin(theta)
    if sin >= _SMALL_SIN:
        f = theta / max(2.0 * sin, _EPS)
        out[0], out[1], out[2] = ax * f, ay * f, az * f
    elif cos >= 0.0:
        out[0], out[1], out[2] = 0.5 * ax, 0.5 * ay, 0.5 * az
    else:
        # Near pi the antisymmetric part vanishes: the axis is a row of (M + I) / 2.
        best, best_root = 0, -1.0
        for i in range(3):
            root = np.sqrt(max((m[i, i] + 1.0) / 2.0, 0.0))
            if root > best_root:
                best, best_root = i, root
        f = theta / max(best_root, _EPS)
        for a in range(3):
            out[a] = (m[best, a] + (1.0 if a == best else 0.0)) / 2.0 * f


@njit(cache=True)
def _forward_kinematics(parents, offsets, root, rotations):
    """Joint positions (20, 3) and global rotations (20, 3, 3) (see depthpose.kinematics);
    ``offsets`` are the rest bones, each joint's rest position less its parent's."""
    nj = rotations.shape[0]
    positions = np.empty((nj, 3))
    glob = np.empty((nj, 3, 3))
    glob[0] = rotations[0]
    positions[0] = root
    for c in range(1, nj):
        p = parents[c]
        for a in range(3):
            for b in range(3):
                glob[c, a, b] = (
                    glob[p, a, 0] * rotations[c, 0, b]
                    + glob[p, a, 1] * rotations[c, 1, b]
                    + glob[p, a, 2] * rotations[c, 2, b]
                )
            positions[c, a] = positions[p, a] + (
                glob[c, a, 0] * offsets[c, 0] + glob[c, a, 1] * offsets[c, 1] + glob[c, a, 2] * offsets[c, 2]
            )
    return positions, glob


@njit(cache=True)
def _posed_subset(
    parents,
    offsets,
    pivot_joint,
    pivot_rest,
    weight_joint,
    weight_value,
    n_weights,
    rest,
    rest_normals,
    root,
    rotations,
):
    """Forward kinematics and linear blend skinning of the subset C (paper Sect. 2, 3.1).

    Returns joint positions (20, 3), global rotations (20, 3, 3), vertices (k, 3),
    normals (k, 3) and the rows of the vertices facing the camera at the origin.
    """
    nj = rotations.shape[0]
    positions, glob = _forward_kinematics(parents, offsets, root, rotations)
    # Each joint's affine map v -> G_j v + b_j turns its segment about its pivot joint.
    shift = np.empty((nj, 3))
    for j in range(nj):
        q = pivot_joint[j]
        for a in range(3):
            shift[j, a] = positions[q, a] - (
                glob[j, a, 0] * pivot_rest[j, 0] + glob[j, a, 1] * pivot_rest[j, 1] + glob[j, a, 2] * pivot_rest[j, 2]
            )
    k = rest.shape[0]
    x = np.empty((k, 3))
    normals = np.empty((k, 3))
    visible = np.empty(k, dtype=np.int64)
    n_visible = 0
    blend = np.empty((3, 3))
    t = np.empty(3)
    for v in range(k):
        blend[:] = 0.0
        t[:] = 0.0
        for i in range(n_weights[v]):
            j, w = weight_joint[v, i], weight_value[v, i]
            for a in range(3):
                t[a] += w * shift[j, a]
                for b in range(3):
                    blend[a, b] += w * glob[j, a, b]
        facing = 0.0
        for a in range(3):
            x[v, a] = blend[a, 0] * rest[v, 0] + blend[a, 1] * rest[v, 1] + blend[a, 2] * rest[v, 2] + t[a]
            normals[v, a] = (
                blend[a, 0] * rest_normals[v, 0] + blend[a, 1] * rest_normals[v, 1] + blend[a, 2] * rest_normals[v, 2]
            )
            facing += normals[v, a] * x[v, a]
        if facing < 0.0:
            visible[n_visible] = v
            n_visible += 1
    return positions, glob, x, normals, visible[:n_visible]


_COVER_CELL_PX = 4


@njit(cache=True)
def _uncovered_samples(x, samples, camera, height, width, spacing, reach):
    """Which cloud samples no model vertex covers in the image, and the vertex nearest in the image.

    A sample is covered when some C vertex (facing or not: the body's silhouette is all of
    it) projects within ``spacing`` (metres at the sample's depth; about the spacing of C)
    of the sample's pixel.  For an uncovered one, the vertex projecting nearest to it within
    ``reach`` metres, or -1.  Strategy: the vertices filed in a grid of 4-pixel cells.
    Returns ``nearest`` (s,) int64: -2 for a covered sample, else the vertex or -1.
    """
    fx, fy, cx, cy = camera
    gw, gh = width // _COVER_CELL_PX + 1, height // _COVER_CELL_PX + 1
    k = x.shape[0]
    u = np.empty(k)
    v = np.empty(k)
    cell = np.full(k, -1, dtype=np.int64)
    start = np.zeros(gw * gh + 1, dtype=np.int64)
    for i in range(k):
        if x[i, 2] > _MIN_DEPTH:
            u[i] = cx - fx * x[i, 0] / x[i, 2]
            v[i] = cy - fy * x[i, 1] / x[i, 2]
            gu, gv = int(np.floor(u[i] / _COVER_CELL_PX)), int(np.floor(v[i] / _COVER_CELL_PX))
            if 0 <= gu < gw and 0 <= gv < gh:
                cell[i] = gv * gw + gu
                start[cell[i] + 1] += 1
    for c in range(gw * gh):
        start[c + 1] += start[c]
    fill = start[:-1].copy()
    order = np.empty(start[-1], dtype=np.int64)
    for i in range(k):
        if cell[i] >= 0:
            order[fill[cell[i]]] = i
            fill[cell[i]] += 1
    out = np.full(samples.shape[0], -2, dtype=np.int64)
    for m in range(samples.shape[0]):
        z = samples[m, 2]
        if not z > _MIN_DEPTH:
            continue
        su, sv = cx - fx * samples[m, 0] / z, cy - fy * samples[m, 1] / z
        radius = fx * spacing / z
        gu0, gv0 = int(np.floor(su / _COVER_CELL_PX)), int(np.floor(sv / _COVER_CELL_PX))
        # Covered: some vertex within the spacing (the cells it can reach).
        if _covered(u, v, order, start, gw, gh, su, sv, gu0, gv0, int(np.ceil(radius / _COVER_CELL_PX)), radius):
            continue
        # Uncovered: the vertex projecting nearest, within ``reach``.
        limit = fx * reach / z
        out[m] = _nearest_in_rings(
            u, v, order, start, gw, gh, su, sv, gu0, gv0, int(np.ceil(limit / _COVER_CELL_PX)), limit * limit
        )
    return out


@njit(cache=True, inline="always")
def _covered(u, v, order, start, gw, gh, su, sv, gu0, gv0, ring, radius):
    """Whether some vertex projects within ``radius`` of (su, sv), among the cells ``ring``
    about cell (gu0, gv0)."""
    bound2 = radius * radius
    for gv in range(max(gv0 - ring, 0), min(gv0 + ring + 1, gh)):
        for gu in range(max(gu0 - ring, 0), min(gu0 + ring + 1, gw)):
            c = gv * gw + gu
            for q in range(start[c], start[c + 1]):
                i = order[q]
                if (u[i] - su) ** 2 + (v[i] - sv) ** 2 < bound2:
                    return True
    return False


@njit(cache=True, inline="always")
def _nearest_in_rings(u, v, order, start, gw, gh, su, sv, gu0, gv0, rings, bound2):
    """The vertex projecting nearest to (su, sv) within ``bound2`` among the cells ``rings``
    about cell (gu0, gv0), -1 when none: ring by ring outwards, until the next ring lies
    farther than the best found (a cell r rings out is at least ``(r - 1) * cell`` away)."""
    best, best_d2 = -1, bound2
    for r in range(rings + 1):
        reach = (r - 1) * _COVER_CELL_PX
        if r > 1 and best >= 0 and reach * reach >= best_d2:
            break
        for gv in range(max(gv0 - r, 0), min(gv0 + r + 1, gh)):
            edge = gv == gv0 - r or gv == gv0 + r
            step = 1 if edge else 2 * r
            gu = gu0 - r
            while gu <= gu0 + r:
                if 0 <= gu < gw:
                    c = gv * gw + gu
                    for q in range(start[c], start[c + 1]):
                        i = order[q]
                        d2 = (u[i] - su) ** 2 + (v[i] - sv) ** 2
                        if d2 < best_d2:
                            best, best_d2 = i, d2
                gu += max(step, 1)
    return best


@njit(cache=True)
def _correspondences(
    x,
    visible,
    dist,
    idx,
    cloud,
    samples,
    max_distance,
    robust_scale,
    cloud_weight,
    uncovered,
    uncovered_weight,
    uncovered_scale,
):
    """Correspondence pairs summed per C vertex (paper Sect. 3.1).

    ``dist``, ``idx`` are the nearest-point answers for the vertices ``x[visible]`` (inf:
    none within ``max_distance``).  Each pair has a Cauchy weight ``w = 1 / (1 + (d /
    scale)^2)``; model -> cloud pairs are (vertex, its nearest cloud point), cloud -> model
    pairs are (the nearest visible vertex to a sample, the sample) with ``cloud_weight`` times
    that weight (the exact nearest visible vertex, by a sweep in y).  A sample that no model
    vertex covers in the image (``uncovered[s] >= -1``, see `_uncovered_samples`) pulls
    instead the vertex projecting nearest to it (if any), with ``uncovered_weight`` and the
    Cauchy scale ``uncovered_scale``: the body seen there must be explained by the model
    (Wei et al. 2012's silhouette term, the other way round).

    Returns
    -------
    vertex_weight : (k,) float64
        ``W_v``, the sum of the weights of vertex v's pairs.
    vertex_residual : (k, 3) float64
        ``R_v``, the weighted sum of its residuals (vertex - point).
    count : int
        Model -> cloud pairs.
    residual : float
        Their mean distance (inf when there are none).
    """
    k = x.shape[0]
    vertex_weight = np.zeros(k)
    vertex_residual = np.zeros((k, 3))
    count = 0
    total = 0.0
    for i in range(visible.shape[0]):
        d = dist[i]
        if not np.isfinite(d):
            continue
        v, c = visible[i], idx[i]
        w = 1.0 / (1.0 + (d / robust_scale) ** 2)
        vertex_weight[v] += w
        for a in range(3):
            vertex_residual[v, a] += w * (x[v, a] - cloud[c, a])
        count += 1
        total += d
    # Cloud -> model: the visible vertices sorted by y (the body's long axis).  From each
    # sample's place in that order (a pointer moved from the previous sample's: the samples
    # come in image rows, nearly sorted), walk up, then down, until the y gap alone exceeds
    # the best; the previous sample's vertex, usually near, starts the bound.
    nv = visible.shape[0]
    by_y = visible[np.argsort(x[visible, 1])]
    px, py, pz = x[by_y, 0].copy(), x[by_y, 1].copy(), x[by_y, 2].copy()
    bound = max_distance * max_distance
    hi = 0
    previous = -1
    for s in range(samples.shape[0]):
        sx, sy, sz = samples[s, 0], samples[s, 1], samples[s, 2]
        if uncovered[s] > -2:
            target = uncovered[s]
            if target >= 0:
                d2 = (x[target, 0] - sx) ** 2 + (x[target, 1] - sy) ** 2 + (x[target, 2] - sz) ** 2
                w = uncovered_weight / (1.0 + d2 / (uncovered_scale * uncovered_scale))
                vertex_weight[target] += w
                vertex_residual[target, 0] += w * (x[target, 0] - sx)
                vertex_residual[target, 1] += w * (x[target, 1] - sy)
                vertex_residual[target, 2] += w * (x[target, 2] - sz)
            continue
        best, best_d2 = -1, bound
        if previous >= 0:
            dx, dy, dz = px[previous] - sx, py[previous] - sy, pz[previous] - sz
            d2 = dx * dx + dy * dy + dz * dz
            if d2 < best_d2:
                best, best_d2 = previous, d2
        while hi < nv and py[hi] < sy:
            hi += 1
        while hi > 0 and py[hi - 1] >= sy:
            hi -= 1
        for i in range(hi, nv):
            gap = py[i] - sy
            if gap * gap >= best_d2:
                break  # every vertex above is farther in y alone
            dx, dz = px[i] - sx, pz[i] - sz
            d2 = dx * dx + gap * gap + dz * dz
            if d2 < best_d2:
                best, best_d2 = i, d2
        for i in range(hi - 1, -1, -1):
            gap = py[i] - sy
            if gap * gap >= best_d2:
                break
            dx, dz = px[i] - sx, pz[i] - sz
            d2 = dx * dx + gap * gap + dz * dz
            if d2 < best_d2:
                best, best_d2 = i, d2
        previous = best
        if best < 0:
            continue
        best = by_y[best]
        w = cloud_weight / (1.0 + (np.sqrt(best_d2) / robust_scale) ** 2)
        vertex_weight[best] += w
        for a in range(3):
            vertex_residual[best, a] += w * (x[best, a] - samples[s, a])
    return vertex_weight, vertex_residual, count, total / count if count else np.inf


@njit(cache=True)
def _normal_equations(x, vertex_weight, vertex_residual, pivots, active, n_active, subtree_weight):
    """``J^T W J`` (63, 63) and ``J^T W r`` (63,) over [translation, 20 world rotation vectors].

    ``active[v, :n_active[v]]`` are the joints (ascending) with nonzero subtree weight on v.
    """
    nj = pivots.shape[0]
    n = 3 + 3 * nj
    jtj = np.zeros((n, n))
    jtr = np.zeros(n)
    u = np.empty((active.shape[1], 3))
    for v in range(x.shape[0]):
        wv = vertex_weight[v]
        if wv == 0.0:
            continue
        rx, ry, rz = vertex_residual[v, 0], vertex_residual[v, 1], vertex_residual[v, 2]
        jtr[0] += rx
        jtr[1] += ry
        jtr[2] += rz
        for a in range(3):
            jtj[a, a] += wv
        na = n_active[v]
        for i in range(na):
            kj = active[v, i]
            s = subtree_weight[v, kj]
            ux = (x[v, 0] - pivots[kj, 0]) * s
            uy = (x[v, 1] - pivots[kj, 1]) * s
            uz = (x[v, 2] - pivots[kj, 2]) * s
            u[i, 0], u[i, 1], u[i, 2] = ux, uy, uz
            c = 3 + 3 * kj
            # J_k^T R = u x R
            jtr[c] += uy * rz - uz * ry
            jtr[c + 1] += uz * rx - ux * rz
            jtr[c + 2] += ux * ry - uy * rx
            # J_t^T J_k = -[u]_x, column a is e_a x u
            jtj[1, c] -= wv * uz
            jtj[2, c] += wv * uy
            jtj[0, c + 1] += wv * uz
            jtj[2, c + 1] -= wv * ux
            jtj[0, c + 2] -= wv * uy
            jtj[1, c + 2] += wv * ux
        for i in range(na):
            ci = 3 + 3 * active[v, i]
            for j in range(i, na):
                cj = 3 + 3 * active[v, j]
                # J_i^T J_j = (u_i . u_j) I - u_j u_i^T
                ix, iy, iz = wv * u[i, 0], wv * u[i, 1], wv * u[i, 2]
                jx, jy, jz = u[j, 0], u[j, 1], u[j, 2]
                dot = ix * jx + iy * jy + iz * jz
                jtj[ci, cj] += dot - jx * ix
                jtj[ci, cj + 1] -= jx * iy
                jtj[ci, cj + 2] -= jx * iz
                jtj[ci + 1, cj] -= jy * ix
                jtj[ci + 1, cj + 1] += dot - jy * iy
                jtj[ci + 1, cj + 2] -= jy * iz
                jtj[ci + 2, cj] -= jz * ix
                jtj[ci + 2, cj + 1] -= jz * iy
                jtj[ci + 2, cj + 2] += dot - jz * iz
    for a in range(n):  # only blocks (i <= j) were summed: mirror them
        for b in range(a + 1, n):
            jtj[b, a] = jtj[a, b]
    return jtj, jtr


@njit(cache=True)
def _shape_normal_equations(
    x,
    vertex_weight,
    vertex_residual,
    glob,
    pivots,
    active,
    n_active,
    subtree_weight,
    weight_joint,
    weight_value,
    n_weights,
    rest,
    pivot_rest,
    offsets,
    group_of_joint,
):
    """The shape blocks of the normal equations (:mod:`depthpose.tracker.personalise`).

    Parameters are log group scales: bone ``c`` (parent -> c) of group ``g`` scaled by
    ``exp(t_g)``, lengths only (:func:`depthpose.tracker.personalise.personal_body`).  At the
    current shape a C vertex moves by ``w_c G_c a o_c + (s_c - w_c) G_c o_c`` per unit of
    bone ``c``'s log scale: its flesh on segment ``c`` stretched along the bone ``o_c``
    (``a o_c`` the part of ``v - q_c`` along it, ``q_c`` the pivot at rest), and everything
    below joint ``c`` carried along the bone (``s_c`` the vertex's subtree weight, ``w_c``
    its own weight, ``G_c`` the joint's global rotation).

    Returns
    -------
    coupling : (63, G)
        ``J_pose^T W J_shape`` (the pose columns as in `_normal_equations`).
    shape : (G, G)
        ``J_shape^T W J_shape``.
    gradient : (G,)
        ``J_shape^T W r``.
    """
    nj = pivots.shape[0]
    n_groups = group_of_joint.shape[1]
    coupling = np.zeros((3 + 3 * nj, n_groups))
    shape = np.zeros((n_groups, n_groups))
    gradient = np.zeros(n_groups)
    js = np.empty((3, n_groups))
    own = np.zeros(nj)
    for v in range(x.shape[0]):
        wv = vertex_weight[v]
        if wv == 0.0:
            continue
        js[:] = 0.0
        for i in range(n_weights[v]):
            own[weight_joint[v, i]] = weight_value[v, i]
        for i in range(n_active[v]):
            c = active[v, i]
            if c == 0:
                continue  # the root has no bone
            wc = own[c]
            carried = subtree_weight[v, c] - wc
            # the flesh of segment c stretched along its bone only
            ox, oy, oz = offsets[c, 0], offsets[c, 1], offsets[c, 2]
            length2 = ox * ox + oy * oy + oz * oz
            along = (
                0.0
                if length2 <= 0.0
                else (
                    (rest[v, 0] - pivot_rest[c, 0]) * ox
                    + (rest[v, 1] - pivot_rest[c, 1]) * oy
                    + (rest[v, 2] - pivot_rest[c, 2]) * oz
                )
                / length2
            )
            fx, fy, fz = along * ox, along * oy, along * oz
            vx = wc * fx + carried * offsets[c, 0]
            vy = wc * fy + carried * offsets[c, 1]
            vz = wc * fz + carried * offsets[c, 2]
            dx = glob[c, 0, 0] * vx + glob[c, 0, 1] * vy + glob[c, 0, 2] * vz
            dy = glob[c, 1, 0] * vx + glob[c, 1, 1] * vy + glob[c, 1, 2] * vz
            dz = glob[c, 2, 0] * vx + glob[c, 2, 1] * vy + glob[c, 2, 2] * vz
            for g in range(n_groups):
                m = group_of_joint[c, g]
                if m != 0.0:
                    js[0, g] += m * dx
                    js[1, g] += m * dy
                    js[2, g] += m * dz
        for i in range(n_weights[v]):
            own[weight_joint[v, i]] = 0.0
        rx, ry, rz = vertex_residual[v, 0], vertex_residual[v, 1], vertex_residual[v, 2]
        for g in range(n_groups):
            gx, gy, gz = js[0, g], js[1, g], js[2, g]
            gradient[g] += gx * rx + gy * ry + gz * rz
            for h in range(g, n_groups):
                shape[g, h] += wv * (gx * js[0, h] + gy * js[1, h] + gz * js[2, h])
            coupling[0, g] += wv * gx
            coupling[1, g] += wv * gy
            coupling[2, g] += wv * gz
            for i in range(n_active[v]):
                k = active[v, i]
                sk = subtree_weight[v, k]
                ux = (x[v, 0] - pivots[k, 0]) * sk
                uy = (x[v, 1] - pivots[k, 1]) * sk
                uz = (x[v, 2] - pivots[k, 2]) * sk
                col = 3 + 3 * k
                # J_k^T J_s with J_k = -[u]_x: (u x j_s)
                coupling[col, g] += wv * (uy * gz - uz * gy)
                coupling[col + 1, g] += wv * (uz * gx - ux * gz)
                coupling[col + 2, g] += wv * (ux * gy - uy * gx)
    for g in range(n_groups):
        for h in range(g + 1, n_groups):
            shape[h, g] = shape[g, h]
    return coupling, shape, gradient


@njit(cache=True)
def _shape_information(
    root,
    rotations,
    skinning,
    model,
    index,
    samples,
    depth_m,
    silhouette,
    collision,
    camera,
    options,
    group_of_joint,
    shape_vertices,
):
    """The shape's information and gradient at a pose with the pose eliminated (Schur
    complement): ``S = C - B^T A^-1 B``, ``g = g_s - B^T A^-1 g_p`` over the pairs of
    `_pairs`, ``A`` the damped pose block of `_damped_factor`; (G, G) zeros and (G,) zeros
    when fewer than 6 vertices correspond."""
    parents, pivot_joint, active, n_active, subtree_weight, order, first, frames, limits = model
    offsets, pivot_rest, weight_joint, weight_value, n_weights, rest = (
        skinning[1],
        skinning[3],
        skinning[4],
        skinning[5],
        skinning[6],
        skinning[7],
    )
    n_groups = group_of_joint.shape[1]
    seeds = np.full(rest.shape[0], -1, dtype=np.int64)
    positions, glob, x, vertex_weight, vertex_residual, count, _ = _pairs(
        root, rotations, skinning, index, samples, depth_m, silhouette, collision, camera, options, seeds
    )
    if count < _MIN_CORRESPONDENCES:
        return np.zeros((n_groups, n_groups)), np.zeros(n_groups)
    pivots = positions[pivot_joint]
    jtj, jtr = _normal_equations(x, vertex_weight, vertex_residual, pivots, active, n_active, subtree_weight)
    # Thin parts (hands, feet) mostly vanish in the contour removal: their pairs pull the
    # shape in and are left out of its information.
    for v in range(x.shape[0]):
        if not shape_vertices[v]:
            vertex_weight[v] = 0.0
            vertex_residual[v, 0] = vertex_residual[v, 1] = vertex_residual[v, 2] = 0.0
    coupling, shape, gradient = _shape_normal_equations(
        x,
        vertex_weight,
        vertex_residual,
        glob,
        pivots,
        active,
        n_active,
        subtree_weight,
        weight_joint,
        weight_value,
        n_weights,
        rest,
        pivot_rest,
        offsets,
        group_of_joint,
    )
    low, _ = _damped_factor(jtj, options[3], 0.0, order, first)
    pose_gradient = _factor_solve(low, jtr, order, first)  # A^-1 g_p
    by_group = np.ascontiguousarray(coupling.T)  # rows B_g: contiguous for the dot products
    for g in range(n_groups):
        column = _factor_solve(low, by_group[g].copy(), order, first)  # A^-1 B_g
        for h in range(n_groups):
            shape[h, g] -= np.dot(by_group[h], column)
        gradient[g] -= np.dot(by_group[g], pose_gradient)
    return 0.5 * (shape + shape.T), gradient


@njit(cache=True)
def _rotation_offsets(rotations, start, glob, parents, out):
    """World rotation vectors from the start pose to the current one, joint k in out[3+3k:6+3k]."""
    rel = np.empty((3, 3))
    world = np.empty((3, 3))
    for j in range(rotations.shape[0]):
        for a in range(3):  # rel = R S^T
            for b in range(3):
                rel[a, b] = (
                    rotations[j, a, 0] * start[j, b, 0]
                    + rotations[j, a, 1] * start[j, b, 1]
                    + rotations[j, a, 2] * start[j, b, 2]
                )
        if parents[j] < 0:
            world[:] = rel
        else:  # world = P rel P^T
            p = glob[parents[j]]
            tmp = p @ rel
            for a in range(3):
                for b in range(3):
                    world[a, b] = tmp[a, 0] * p[b, 0] + tmp[a, 1] * p[b, 1] + tmp[a, 2] * p[b, 2]
        _matrix_to_rotvec(world, out[3 + 3 * j : 6 + 3 * j])


@njit(cache=True)
def _damped_step(jtj, jtr, damping, stiffness, rotations, start, glob, parents, order, first):
    """The Levenberg-Marquardt step ``(J^T J + diag(lam + prior)) step = -J^T r - prior * offset``.

    ``lam = damping * mean(diag)``; ``prior`` is ``stiffness * mean(diag)`` on the 19 bone
    rotations, pulling each towards the start pose (see `_damped_factor` for the solve).
    """
    low, stiff = _damped_factor(jtj, damping, stiffness, order, first)
    rhs = -jtr
    if stiff != 0.0:
        offset = np.zeros(jtr.shape[0])
        _rotation_offsets(rotations, start, glob, parents, offset)
        for a in range(6, jtr.shape[0]):
            rhs[a] -= stiff * offset[a]
    return _factor_solve(low, rhs, order, first)


@njit(cache=True)
def _damped_factor(jtj, damping, stiffness, order, first):
    """The Cholesky factor of ``J^T J + diag(lam + prior)`` and ``prior`` (see `_damped_step`).

    ``lam = damping * mean(diag)``, ``prior = stiffness * mean(diag)`` on the bone rotations.
    The matrix is symmetric positive definite: Cholesky, with the parameters taken in
    ``order`` (leaf joints first, the translation last), where row ``i`` of the factor is
    zero left of ``first[i]``: a joint couples only with its ancestors and descendants, so
    eliminating leaves first fills nothing in and every row's envelope is its subtree.
    """
    n = jtj.shape[0]
    mean_diag = 0.0
    for a in range(n):
        mean_diag += jtj[a, a]
    mean_diag = max(mean_diag / n, 1e-9)
    lam = damping * mean_diag
    stiff = stiffness * mean_diag
    low = np.zeros((n, n))  # the factor L, rows and columns in `order`
    for i in range(n):
        oi = order[i]
        for j in range(first[i], i + 1):
            low[i, j] = jtj[oi, order[j]]
        low[i, i] += (lam + (stiff if oi >= 6 else 0.0)) + 1e-12
    for i in range(n):
        fi = first[i]
        for j in range(fi, i):
            low[i, j] = (low[i, j] - _row_dot(low, i, j, max(fi, first[j]), j)) / low[j, j]
        low[i, i] = np.sqrt(low[i, i] - _row_dot(low, i, i, fi, i))
    return low, stiff


@njit(cache=True)
def _factor_solve(low, rhs, order, first):
    """``x`` with ``L L^T x = rhs`` for the factor of `_damped_factor` (in parameter order)."""
    n = rhs.shape[0]
    b = np.empty(n)
    for i in range(n):
        b[i] = rhs[order[i]]
    for i in range(n):  # L y = b
        b[i] = (b[i] - _row_dot_vector(low, i, b, first[i], i)) / low[i, i]
    for i in range(n - 1, -1, -1):  # L^T x = y, by columns of L^T
        b[i] /= low[i, i]
        for m in range(first[i], i):
            b[m] -= low[i, m] * b[i]
    step = np.empty(n)
    for i in range(n):
        step[order[i]] = b[i]
    return step


@njit(cache=True, inline="always")
def _row_dot(a, i, j, lo, hi):
    """``a[i, lo:hi] . a[j, lo:hi]`` in four partial sums (independent additions pipeline)."""
    s0 = s1 = s2 = s3 = 0.0
    m = lo
    while m + 4 <= hi:
        s0 += a[i, m] * a[j, m]
        s1 += a[i, m + 1] * a[j, m + 1]
        s2 += a[i, m + 2] * a[j, m + 2]
        s3 += a[i, m + 3] * a[j, m + 3]
        m += 4
    while m < hi:
        s0 += a[i, m] * a[j, m]
        m += 1
    return (s0 + s1) + (s2 + s3)


@njit(cache=True, inline="always")
def _row_dot_vector(a, i, b, lo, hi):
    """``a[i, lo:hi] . b[lo:hi]``."""
    s = 0.0
    for m in range(lo, hi):
        s += a[i, m] * b[m]
    return s


@njit(cache=True)
def _apply_step(root, rotations, glob, parents, step):
    """In place: ``root += step[:3]``, ``R_k <- P_k^T exp(w_k) P_k R_k`` (P_k: parent's global),
    each ``R_k`` then made orthonormal again (`_orthonormalise`)."""
    for a in range(3):
        root[a] += step[a]
    turn = np.empty((3, 3))
    world = np.empty((3, 3))
    previous = np.empty((3, 3))
    eye = np.eye(3)
    for j in range(rotations.shape[0]):
        _rotvec_to_matrix(step[3 + 3 * j : 6 + 3 * j], turn)
        _sandwich(eye if parents[j] < 0 else glob[parents[j]], turn, world, True)  # P^T turn P
        previous[:] = rotations[j]
        _matmul_into(world, previous, rotations[j])
        _orthonormalise(rotations[j])


@njit(cache=True, inline="always")
def _orthonormalise(m):
    """In place: the 3x3 ``m`` made a rotation by Gram-Schmidt on its columns.  The update
    uses ``P^T`` as ``P``'s inverse, so a rotation a little off orthonormal (a float32 pose of
    the database) shrinks its children by ``det(P)^2`` per step: over a few hundred steps of
    local tracking the hands' matrices fell to a determinant of 0.0001 and the joints flew
    kilometres away."""
    n = np.sqrt(m[0, 0] ** 2 + m[1, 0] ** 2 + m[2, 0] ** 2)
    for r in range(3):
        m[r, 0] /= n
    d = m[0, 0] * m[0, 1] + m[1, 0] * m[1, 1] + m[2, 0] * m[2, 1]
    for r in range(3):
        m[r, 1] -= d * m[r, 0]
    n = np.sqrt(m[0, 1] ** 2 + m[1, 1] ** 2 + m[2, 1] ** 2)
    for r in range(3):
        m[r, 1] /= n
    m[0, 2] = m[1, 0] * m[2, 1] - m[2, 0] * m[1, 1]
    m[1, 2] = m[2, 0] * m[0, 1] - m[0, 0] * m[2, 1]
    m[2, 2] = m[0, 0] * m[1, 1] - m[1, 0] * m[0, 1]


@njit(cache=True)
def _clamp_to_limits(frames, limits, rotations):
    """In place: every non-root joint's rotation vector, in its frame, clipped to its limits."""
    rv = np.empty(3)
    local = np.empty((3, 3))
    fixed = np.empty((3, 3))
    for j in range(1, rotations.shape[0]):
        _sandwich(frames[j], rotations[j], local, True)  # F^T R F
        _matrix_to_rotvec(local, rv)
        changed = False
        for a in range(3):
            clipped = min(max(rv[a], limits[j, a, 0]), limits[j, a, 1])
            changed |= clipped != rv[a]
            rv[a] = clipped
        if changed:
            _rotvec_to_matrix(rv, fixed)
            _sandwich(frames[j], fixed, rotations[j], False)  # F fixed F^T


@njit(cache=True, inline="always")
def _matmul_into(a, b, out):
    """``out = a @ b`` for 3x3 matrices (``out`` must not alias ``b``)."""
    for r in range(3):
        for c in range(3):
            out[r, c] = a[r, 0] * b[0, c] + a[r, 1] * b[1, c] + a[r, 2] * b[2, c]


@njit(cache=True, inline="always")
def _sandwich(f, m, out, transpose_first):
    """``out = f^T m f`` (``transpose_first``) or ``f m f^T`` for 3x3 matrices."""
    for r in range(3):
        for c in range(3):
            s = 0.0
            for a in range(3):
                for b in range(3):
                    if transpose_first:
                        s += f[a, r] * m[a, b] * f[b, c]
                    else:
                        s += f[r, a] * m[a, b] * f[c, b]
            out[r, c] = s


@njit(cache=True)
def _silhouette_pairs(x, nearest, frame, camera, weight, scale, vertex_weight, vertex_residual):
    """Adds the silhouette pairs of the C vertices (Wei et al. 2012's 2-D term): a vertex that
    projects off the silhouette is paired with the ray through its nearest silhouette pixel
    at its depth, with the Cauchy weight of scale ``scale`` times ``weight``.  Returns the
    number of such vertices.

    The other half of the free space, a vertex projecting onto the body in front of the
    measured surface (Ganapathi et al. 2012), has no pair here: pushed back along its ray, an
    arm held in front of the chest a few centimetres off the real one is pressed into the
    chest, where the fit then keeps it (see ``LocalOptParams.silhouette_weight``).
    """
    fx, fy, cx, cy = camera
    count = 0
    for v in range(x.shape[0]):
        px, py, pz = x[v, 0], x[v, 1], x[v, 2]
        tx, ty, tz, outside = silhouette_target(px, py, pz, nearest, frame, fx, fy, cx, cy)
        if not outside:
            continue
        rx, ry, rz = px - tx, py - ty, pz - tz
        w = weight / (1.0 + (rx * rx + ry * ry + rz * rz) / (scale * scale))
        vertex_weight[v] += w
        vertex_residual[v, 0] += w * rx
        vertex_residual[v, 1] += w * ry
        vertex_residual[v, 2] += w * rz
        count += 1
    return count


@njit(cache=True, inline="always")
def _axis_distance(px, py, pz, axis):
    """Distance of a point to the polyline ``axis`` ((m, 3) joint positions, e.g. the torso's
    HipCenter - Spine - ShoulderCenter) and the axis point nearest to it."""
    best, bx, by, bz = np.inf, 0.0, 0.0, 0.0
    for s in range(axis.shape[0] - 1):
        ax, ay, az = axis[s, 0], axis[s, 1], axis[s, 2]
        dx, dy, dz = axis[s + 1, 0] - ax, axis[s + 1, 1] - ay, axis[s + 1, 2] - az
        length2 = dx * dx + dy * dy + dz * dz
        t = 0.0 if length2 <= 0.0 else min(max(((px - ax) * dx + (py - ay) * dy + (pz - az) * dz) / length2, 0.0), 1.0)
        qx, qy, qz = ax + t * dx, ay + t * dy, az + t * dz
        d = np.sqrt((px - qx) ** 2 + (py - qy) ** 2 + (pz - qz) ** 2)
        if d < best:
            best, bx, by, bz = d, qx, qy, qz
    return best, bx, by, bz


@njit(cache=True)
def _penetration_pairs(x, positions, rows, radius, weight, vertex_weight, vertex_residual):
    """Adds, per forearm or hand vertex (``rows`` of C) inside the torso (within ``radius`` of
    its axis), the pair (vertex, its radial projection onto the torso's surface) with
    ``weight``: a hand may lie on the belly, not in it.  Returns the number of such vertices."""
    count = 0
    axis = positions[:3]  # HipCenter, Spine, ShoulderCenter
    for m in range(rows.shape[0]):
        v = rows[m]
        d, qx, qy, qz = _axis_distance(x[v, 0], x[v, 1], x[v, 2], axis)
        if d >= radius:
            continue
        scale = radius / max(d, 1e-6)
        rx = x[v, 0] - (qx + (x[v, 0] - qx) * scale)
        ry = x[v, 1] - (qy + (x[v, 1] - qy) * scale)
        rz = x[v, 2] - (qz + (x[v, 2] - qz) * scale)
        vertex_weight[v] += weight
        vertex_residual[v, 0] += weight * rx
        vertex_residual[v, 1] += weight * ry
        vertex_residual[v, 2] += weight * rz
        count += 1
    return count


@njit(cache=True)
def _penetration_depth(x, axis, rows, radius):
    """Mean over ``rows`` of x of how deep each lies inside the capsule of ``radius`` about the
    polyline ``axis`` (``radius`` less its distance to the axis, 0 outside), metres."""
    total = 0.0
    for m in range(rows.shape[0]):
        v = rows[m]
        d, _, _, _ = _axis_distance(x[v, 0], x[v, 1], x[v, 2], axis)
        total += max(radius - d, 0.0)
    return total / max(rows.shape[0], 1)


@njit(cache=True)
def _pairs(root, rotations, skinning, index, samples, depth_m, silhouette, collision, camera, options, seeds):
    """The correspondence pairs of the posed subset C at one pose, summed per vertex (paper
    Sect. 3.1, with the silhouette and torso terms).

    The posed subset C (`_posed_subset`); its facing vertices less those hidden behind
    nearer readings of ``depth_m`` or out of view beyond the image edges that cut the body
    (`_unoccluded`, skipped when ``depth_m`` is empty); their nearest cloud points
    (`_nearest_points`, warm-started from and updating ``seeds``); the model <-> cloud pairs
    (`_correspondences`); the silhouette pairs (`_silhouette_pairs`) when ``silhouette``
    (nearest, frame, camera: a :class:`~depthpose.tracker.silhouette.Silhouette`'s map, frame
    and camera) holds one; the torso pairs
    (`_penetration_pairs`) from ``collision`` (rows, torso radius, weight).

    Returns
    -------
    positions, glob, x : the joints, global rotations and C vertices of the pose
    vertex_weight, vertex_residual : ``W_v`` and ``R_v`` (see `_correspondences`)
    count, residual : the model -> cloud pairs and their mean distance (0 and inf when fewer
        than 6 vertices are in view)
    """
    (
        max_distance,
        robust_scale,
        cloud_weight,
        _,
        _,
        margin,
        _,
        silhouette_weight,
        silhouette_scale,
        uncovered_weight,
        uncovered_scale,
        cover_spacing,
    ) = options
    fx, fy, cx, cy = camera
    nearest, frame, _ = silhouette
    cut = frame[4:]
    parents, offsets, pivot_joint, pivot_rest, weight_joint, weight_value, n_weights, rest, rest_normals = skinning
    positions, glob, x, _, visible = _posed_subset(
        parents,
        offsets,
        pivot_joint,
        pivot_rest,
        weight_joint,
        weight_value,
        n_weights,
        rest,
        rest_normals,
        root,
        rotations,
    )
    if depth_m.size > 0:
        visible = _unoccluded(x, visible, depth_m, fx, fy, cx, cy, margin, cut)
    if visible.shape[0] < _MIN_CORRESPONDENCES:
        return positions, glob, x, np.zeros(x.shape[0]), np.zeros(x.shape), 0, np.inf
    dist = np.empty(visible.shape[0])
    idx = np.empty(visible.shape[0], dtype=np.int64)
    _nearest_points(x, visible, index, max_distance, dist, idx, seeds)
    if uncovered_weight > 0.0 and depth_m.size > 0:
        uncovered = _uncovered_samples(
            x, samples, camera, depth_m.shape[0], depth_m.shape[1], cover_spacing, max_distance
        )
    else:
        uncovered = np.full(samples.shape[0], -2, dtype=np.int64)
    vertex_weight, vertex_residual, count, residual = _correspondences(
        x,
        visible,
        dist,
        idx,
        index[0],
        samples,
        max_distance,
        robust_scale,
        cloud_weight,
        uncovered,
        uncovered_weight,
        uncovered_scale,
    )
    if nearest[0, 0, 0] >= 0 and silhouette_weight > 0.0:
        _silhouette_pairs(
            x,
            nearest,
            frame,
            silhouette[2],
            silhouette_weight,
            silhouette_scale,
            vertex_weight,
            vertex_residual,
        )
    limb_rows, torso_radius, penetration_weight = collision
    if penetration_weight > 0.0:
        _penetration_pairs(x, positions, limb_rows, torso_radius, penetration_weight, vertex_weight, vertex_residual)
    return positions, glob, x, vertex_weight, vertex_residual, count, residual


@njit(cache=True)
def _gauss_newton_step(
    x, vertex_weight, vertex_residual, positions, glob, root, rotations, start, model, damping, stiffness
):
    """One damped Gauss-Newton step from the pairs of `_pairs`, updating root and rotations in
    place.  ``model`` is (parents, pivot_joint, active, n_active, subtree_weight, order, first,
    frames, limits)."""
    parents, pivot_joint, active, n_active, subtree_weight, order, first, frames, limits = model
    pivots = positions[pivot_joint]
    jtj, jtr = _normal_equations(x, vertex_weight, vertex_residual, pivots, active, n_active, subtree_weight)
    step = _damped_step(jtj, jtr, damping, stiffness, rotations, start, glob, parents, order, first)
    _apply_step(root, rotations, glob, parents, step)
    _clamp_to_limits(frames, limits, rotations)


# --- Nearest cloud points through the camera image ----------------------------------------
#
# Strategy: every cloud point is filed under the pixel it projects to (CSR buckets over the
# image, the points copied in bucket order; points off the image or behind the camera
# "spill" and are scanned for every query).  A query scans the pixels about its own
# projection, growing the window until it holds a point; the best distance ``r`` found
# bounds the answer: every point within ``r`` lies in the cube of half-side ``r`` about the
# query, whose projection is an axis-aligned pixel box (from its corners' extreme ratios
# X/Z, Y/Z; a pixel is ``rint`` of the projection, which keeps the order).  Scanning the
# box's rows, the box shrinking as ``r`` does, makes the answer exact.  On a prepared frame
# each pixel holds one point and a vertex 2 cm from the surface scans ~25 pixels.


@njit(cache=True)
def _bucket_cloud(cloud, fx, fy, cx, cy, width, height):
    """The cloud filed by pixel (row-major).

    Returns ``start`` (width * height + 1,): the points of pixel ``b`` are rows
    ``start[b]:start[b + 1]`` of ``filed`` (m, 3), cloud rows ``order`` (m,); and ``spill``
    (n - m,), the cloud rows off the image or behind the camera.
    """
    n = cloud.shape[0]
    n_pixels = width * height
    bucket = np.empty(n, dtype=np.int64)
    start = np.zeros(n_pixels + 1, dtype=np.int64)
    n_spill = 0
    for i in range(n):
        b = _pixel_of(cloud[i, 0], cloud[i, 1], cloud[i, 2], fx, fy, cx, cy, width, height)
        bucket[i] = b
        if b < 0:
            n_spill += 1
        else:
            start[b + 1] += 1
    for b in range(n_pixels):
        start[b + 1] += start[b]
    fill = start[:-1].copy()
    order = np.empty(n - n_spill, dtype=np.int64)
    filed = np.empty((n - n_spill, 3))
    spill = np.empty(n_spill, dtype=np.int64)
    s = 0
    for i in range(n):
        b = bucket[i]
        if b < 0:
            spill[s] = i
            s += 1
        else:
            order[fill[b]] = i
            filed[fill[b]] = cloud[i]
            fill[b] += 1
    return start, filed, order, spill


@njit(cache=True, inline="always")
def _pixel_of(x, y, z, fx, fy, cx, cy, width, height):
    """Row-major pixel a point projects to (``rint`` of u, v), -1 off the image or behind it."""
    if not z > _MIN_DEPTH:
        return -1
    u = np.rint(cx - fx * x / z)
    v = np.rint(cy - fy * y / z)
    if not (0.0 <= u < width and 0.0 <= v < height):
        return -1
    return int(v) * width + int(u)


@njit(cache=True)
def _in_front_depth(points, depth_m, camera, margin, truncate):
    """Mean over ``points`` of how far each lies in front of the surface measured at its pixel,
    less ``margin`` (0 where none is measured or off the image), each truncated at ``truncate``."""
    fx, fy, cx, cy = camera
    height, width = depth_m.shape
    flat = depth_m.ravel()
    total = 0.0
    for k in range(points.shape[0]):
        z = points[k, 2]
        pixel = _pixel_of(points[k, 0], points[k, 1], z, fx, fy, cx, cy, width, height)
        if pixel >= 0 and flat[pixel] > 0.0:
            total += min(max(flat[pixel] - margin - z, 0.0), truncate)
    return total / max(points.shape[0], 1)


@njit(cache=True, inline="always")
def _clip_index(value, size):
    """``value`` (float) clipped to [0, size - 1] as an int."""
    return int(min(max(value, 0.0), size - 1.0))


@njit(cache=True)
def _sphere_box(qx, qy, qz, radius, fx, fy, cx, cy, width, height):
    """(row0, row1, col0, col1), inclusive and clipped: every pixel a point within ``radius``
    of the query can project to (the whole image when the ball reaches the camera plane)."""
    near = qz - radius
    if not (near > _MIN_DEPTH and radius < np.inf):
        return 0, height - 1, 0, width - 1
    far = qz + radius
    a_max = (qx + radius) / (near if qx + radius > 0.0 else far)  # extremes of X / Z on the cube
    a_min = (qx - radius) / (far if qx - radius > 0.0 else near)
    b_max = (qy + radius) / (near if qy + radius > 0.0 else far)
    b_min = (qy - radius) / (far if qy - radius > 0.0 else near)
    # u = cx - fx X / Z falls as X / Z grows; rint keeps the order (the slack: rounding).
    col0 = _clip_index(np.rint(cx - fx * a_max - _BOX_SLACK_PX), width)
    col1 = _clip_index(np.rint(cx - fx * a_min + _BOX_SLACK_PX), width)
    row0 = _clip_index(np.rint(cy - fy * b_max - _BOX_SLACK_PX), height)
    row1 = _clip_index(np.rint(cy - fy * b_min + _BOX_SLACK_PX), height)
    return row0, row1, col0, col1


@njit(cache=True, inline="always")
def _scan_points(qx, qy, qz, points, lo, hi, best, best_d2):
    """The nearest of ``points[lo:hi]`` to the query if nearer than ``best_d2`` (squared)."""
    for m in range(lo, hi):
        dx, dy, dz = points[m, 0] - qx, points[m, 1] - qy, points[m, 2] - qz
        d2 = dx * dx + dy * dy + dz * dz
        if d2 < best_d2:
            best, best_d2 = m, d2
    return best, best_d2


@njit(cache=True, inline="always")
def _scan_row(qx, qy, qz, filed, start, width, row, col0, col1, best, best_d2):
    base = row * width
    return _scan_points(qx, qy, qz, filed, start[base + col0], start[base + col1 + 1], best, best_d2)


@njit(cache=True, inline="always")
def _nearest_point(qx, qy, qz, index, bound2, seed):
    """The cloud point nearest to the query strictly within ``bound2`` (squared metres):
    (cloud row, squared distance), (-1, bound2) when there is none.  ``index`` is
    (cloud, start, filed, order, spill, fx, fy, cx, cy, width, height); ``seed`` a cloud row
    likely near (the answer of the previous iteration) or -1: its distance starts the bound."""
    cloud, start, filed, order, spill, fx, fy, cx, cy, width, height = index
    best, best_d2 = -1, bound2
    if seed >= 0:
        dx, dy, dz = cloud[seed, 0] - qx, cloud[seed, 1] - qy, cloud[seed, 2] - qz
        d2 = dx * dx + dy * dy + dz * dz
        if d2 < best_d2:
            best, best_d2 = seed, d2
    for m in range(spill.shape[0]):
        i = spill[m]
        dx, dy, dz = cloud[i, 0] - qx, cloud[i, 1] - qy, cloud[i, 2] - qz
        d2 = dx * dx + dy * dy + dz * dz
        if d2 < best_d2:
            best, best_d2 = i, d2
    if filed.shape[0] == 0:
        return best, best_d2
    row0, row1, col0, col1 = _sphere_box(qx, qy, qz, np.sqrt(best_d2), fx, fy, cx, cy, width, height)
    if qz > _MIN_DEPTH:
        uc = np.rint(min(max(cx - fx * qx / qz, -1e9), 1e9))
        vc = np.rint(min(max(cy - fy * qy / qz, -1e9), 1e9))
    else:
        uc, vc = 0.5 * (col0 + col1), 0.5 * (row0 + row1)
    found = -1
    if best < 0:
        # Grow a window about the query's pixel, within the bound's box, until it holds a point.
        w = float(_SEED_RADIUS)
        while found < 0:
            r0, r1 = int(max(vc - w, row0)), int(min(vc + w, row1))
            c0, c1 = int(max(uc - w, col0)), int(min(uc + w, col1))
            if c0 <= c1:
                for r in range(r0, r1 + 1):
                    found, best_d2 = _scan_row(qx, qy, qz, filed, start, width, r, c0, c1, found, best_d2)
            if found < 0 and r0 == row0 and r1 == row1 and c0 == col0 and c1 == col1:
                return best, best_d2  # nothing nearer than the bound
            w = 2.0 * w + 1.0
        row0, row1, col0, col1 = _sphere_box(qx, qy, qz, np.sqrt(best_d2), fx, fy, cx, cy, width, height)
    # The box's rows in order, the box shrinking with the best distance.
    r = row0
    while r <= row1:
        previous = best_d2
        found, best_d2 = _scan_row(qx, qy, qz, filed, start, width, r, col0, col1, found, best_d2)
        if best_d2 < previous:
            row0, row1, col0, col1 = _sphere_box(qx, qy, qz, np.sqrt(best_d2), fx, fy, cx, cy, width, height)
            r = max(r, row0 - 1)
        r += 1
    if found >= 0:
        best = order[found]
    return best, best_d2


@njit(cache=True)
def _nearest_points(points, rows, index, bound, dist, idx, seeds):
    """For ``points[rows]``: distance to the nearest cloud point and its index into ``dist``,
    ``idx`` (cKDTree's answer: inf and the cloud size when none is within ``bound``).
    ``seeds[v]`` (cloud row or -1) starts the search of ``points[v]`` and is updated."""
    n = index[0].shape[0]
    bound2 = bound * bound
    for m in range(rows.shape[0]):
        v = rows[m]
        best, best_d2 = _nearest_point(points[v, 0], points[v, 1], points[v, 2], index, bound2, seeds[v])
        seeds[v] = best
        if best < 0:
            dist[m], idx[m] = np.inf, n
        else:
            dist[m], idx[m] = np.sqrt(best_d2), best


@njit(cache=True)
def _unoccluded(x, rows, depth_m, fx, fy, cx, cy, margin, cut):
    """The ``rows`` of ``x`` that may be seen: whose pixel of ``depth_m`` holds no reading
    nearer than the vertex by more than ``margin``.  Off the image, a vertex beyond an edge
    that cuts the body (``cut``: top, bottom, left, right) is out of view and dropped; one
    beyond another edge, or behind the camera, is kept (the cloud pulls a stray limb back)."""
    height, width = depth_m.shape
    out = np.empty(rows.shape[0], dtype=np.int64)
    n = 0
    for m in range(rows.shape[0]):
        v = rows[m]
        b = _pixel_of(x[v, 0], x[v, 1], x[v, 2], fx, fy, cx, cy, width, height)
        if b >= 0:
            seen = depth_m[b // width, b % width]
            if seen > 0.0 and seen < x[v, 2] - margin:
                continue
        elif x[v, 2] > _MIN_DEPTH:
            col = np.rint(cx - fx * x[v, 0] / x[v, 2])
            row = np.rint(cy - fy * x[v, 1] / x[v, 2])
            if (row < 0 and cut[0]) or (row >= height and cut[1]) or (col < 0 and cut[2]) or (col >= width and cut[3]):
                continue
        out[n] = v
        n += 1
    return out[:n]


@njit(cache=True)
def _fit(root, rotations, skinning, model, index, samples, depth_m, silhouette, collision, camera, iterations, options):
    """Damped Gauss-Newton iterations of the local optimisation (paper Sect. 3.1), in place.

    Per iteration the pairs at the current pose (`_pairs`) and one step
    (`_gauss_newton_step`).  Stops after ``iterations``, when fewer than 6 vertices
    correspond, or when an iteration improved the mean correspondence distance by less than
    the tolerance.  ``camera`` is (fx, fy, cx, cy) of ``depth_m``; ``silhouette`` and
    ``collision`` as `_pairs` takes them; ``options`` is (max_distance, robust_scale,
    cloud_weight, damping, stiffness, occlusion_margin, tolerance, silhouette_weight,
    silhouette_scale, uncovered_weight, uncovered_scale, cover_spacing).
    Returns the mean model -> cloud distance before the last step (inf: none was taken).
    """
    damping, stiffness, tolerance = options[3], options[4], options[6]
    start = rotations.copy()
    residual = np.inf
    seeds = np.full(skinning[7].shape[0], -1, dtype=np.int64)  # per C vertex, its last cloud point
    for _ in range(iterations):
        positions, glob, x, vertex_weight, vertex_residual, count, step_residual = _pairs(
            root, rotations, skinning, index, samples, depth_m, silhouette, collision, camera, options, seeds
        )
        if count < _MIN_CORRESPONDENCES:
            break
        _gauss_newton_step(
            x, vertex_weight, vertex_residual, positions, glob, root, rotations, start, model, damping, stiffness
        )
        improved = residual - step_residual
        residual = step_residual
        if improved < tolerance:
            break
    return residual
