"""Readers for the CC0 MakeHuman assets: the base mesh, proxy meshes and their
``.proxy`` bindings, the CMU-compatible ``cmu_mb`` rig and its skinning weights.

Units and axes as in the files: ``base.obj`` and the proxy ``.obj`` files are in
decimetres with +Y up and the body facing +Z (its left at +X).  Everything returned
here is converted to metres in that same frame.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

DECIMETRE = 0.1  # MakeHuman's OBJ unit in metres


class AssetError(ValueError):
    """A MakeHuman asset file is missing or malformed (names the file and the line)."""


@dataclass(frozen=True, slots=True)
class ObjMesh:
    """A polygon mesh read from an OBJ file (metres)."""

    vertices: np.ndarray  # (n, 3) float64
    triangles: np.ndarray  # (m, 3) int32, quads split in two
    groups: dict[str, np.ndarray]  # face group -> the vertex indices its faces use
    group_triangles: dict[str, np.ndarray]  # face group -> the indices of its triangles


def read_obj(path: Path) -> ObjMesh:
    """Read vertices, faces (triangulated fans) and face groups of an OBJ file."""
    path = Path(path)
    if not path.is_file():
        raise AssetError(f"{path}: file not found")
    vertices: list[list[float]] = []
    triangles: list[tuple[int, int, int]] = []
    groups: dict[str, set[int]] = {}
    group_triangles: dict[str, list[int]] = {}
    current: str | None = None
    with path.open() as fh:
        for lineno, line in enumerate(fh, 1):
            tag, _, rest = line.partition(" ")
            if tag == "v":
                parts = rest.split()
                try:
                    vertices.append([float(parts[0]), float(parts[1]), float(parts[2])])
                except (ValueError, IndexError):
                    raise AssetError(f"{path}:{lineno}: a vertex needs 3 numbers, got {rest.strip()!r}") from None
            elif tag == "g":
                current = rest.strip()
                groups.setdefault(current, set())
                group_triangles.setdefault(current, [])
            elif tag == "f":
                try:
                    idx = [int(tok.split("/")[0]) - 1 for tok in rest.split()]
                except ValueError:
                    raise AssetError(f"{path}:{lineno}: malformed face {rest.strip()!r}") from None
                if len(idx) < 3:
                    raise AssetError(f"{path}:{lineno}: a face needs at least 3 vertices")
                if current is not None:
                    groups[current].update(idx)
                    group_triangles[current].extend(range(len(triangles), len(triangles) + len(idx) - 2))
                for k in range(1, len(idx) - 1):
                    triangles.append((idx[0], idx[k], idx[k + 1]))
    if not vertices or not triangles:
        raise AssetError(f"{path}: no vertices or no faces")
    tri = np.asarray(triangles, dtype=np.int32)
    if tri.max() >= len(vertices) or tri.min() < 0:
        raise AssetError(f"{path}: a face refers to a vertex that does not exist")
    return ObjMesh(
        np.asarray(vertices) * DECIMETRE,
        tri,
        {name: np.array(sorted(ids), dtype=np.int64) for name, ids in groups.items()},
        {name: np.array(ids, dtype=np.int64) for name, ids in group_triangles.items()},
    )


@dataclass(frozen=True, slots=True)
class ProxyBinding:
    """How each proxy vertex hangs on the base mesh (MakeHuman's proxy fitting)."""

    refs: np.ndarray  # (n, 3) int64 base-mesh vertex indices
    weights: np.ndarray  # (n, 3) float64 barycentric weights
    offsets: np.ndarray  # (n, 3) float64 offsets, scaled per axis by `scale_refs`
    scale_refs: tuple[tuple[int, int, float], tuple[int, int, float], tuple[int, int, float]]

    def fit(self, base_vertices: np.ndarray) -> np.ndarray:
        """Proxy vertex positions on the (metric) base mesh: sum w * v + offset * scale.

        The scale of axis ``a`` is the distance between base vertices ``i`` and ``j`` along
        ``a`` divided by ``d``, all in MakeHuman units (decimetres); the result is in metres.
        """
        base_dm = base_vertices / DECIMETRE
        scale = np.array([abs(base_dm[i, a] - base_dm[j, a]) / d for a, (i, j, d) in enumerate(self.scale_refs)])
        fitted = np.einsum("nk,nkd->nd", self.weights, base_dm[self.refs]) + self.offsets * scale
        return fitted * DECIMETRE


def read_proxy(path: Path) -> ProxyBinding:
    """Read a MakeHuman ``.proxy`` file (the ``x/y/z_scale`` header and the ``verts`` block)."""
    path = Path(path)
    if not path.is_file():
        raise AssetError(f"{path}: file not found")
    scales: dict[str, tuple[int, int, float]] = {}
    rows: list[list[float]] = []
    in_verts = False
    with path.open() as fh:
        for lineno, line in enumerate(fh, 1):
            parts = line.split()
            if not parts or parts[0].startswith("#"):
                continue
            if in_verts:
                if not parts[0].lstrip("-").isdigit():
                    in_verts = False
                elif len(parts) == 9:
                    rows.append([float(p) for p in parts])
                    continue
                elif len(parts) == 1:
                    # A vertex bound to one base vertex exactly.
                    rows.append([float(parts[0]), float(parts[0]), float(parts[0]), 1.0, 0.0, 0.0, 0.0, 0.0, 0.0])
                    continue
                else:
                    raise AssetError(f"{path}:{lineno}: a proxy vertex needs 9 numbers, got {len(parts)}")
            if parts[0] in ("x_scale", "y_scale", "z_scale"):
                if len(parts) != 4:
                    raise AssetError(f"{path}:{lineno}: {parts[0]} needs 3 values")
                scales[parts[0][0]] = (int(parts[1]), int(parts[2]), float(parts[3]))
            elif parts[0] == "verts":
                in_verts = True
    missing = [a for a in "xyz" if a not in scales]
    if missing:
        raise AssetError(f"{path}: missing {', '.join(a + '_scale' for a in missing)}")
    if not rows:
        raise AssetError(f"{path}: no 'verts' block")
    table = np.asarray(rows)
    return ProxyBinding(
        table[:, :3].astype(np.int64), table[:, 3:6], table[:, 6:9], (scales["x"], scales["y"], scales["z"])
    )


@dataclass(frozen=True, slots=True)
class Rig:
    """The ``cmu_mb`` rig: bone heads/tails (metres, base-mesh frame) and parents."""

    names: tuple[str, ...]
    parents: dict[str, str]
    heads: dict[str, np.ndarray]
    tails: dict[str, np.ndarray]


def read_rig(path: Path, base: ObjMesh) -> Rig:
    """Read ``rig.cmu_mb.json``; joint positions are the centroids of the ``joint-*`` cubes
    of ``base.obj`` (strategy ``CUBE``), else the ``default_position`` (metres, Z up)."""
    path = Path(path)
    if not path.is_file():
        raise AssetError(f"{path}: file not found")
    try:
        bones = json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise AssetError(f"{path}:{exc.lineno}: not valid JSON ({exc.msg})") from None

    def position(bone: str, end: str) -> np.ndarray:
        spec = bones[bone].get(end)
        if not isinstance(spec, dict):
            raise AssetError(f"{path}: bone {bone!r} has no {end!r}")
        cube = spec.get("cube_name")
        if spec.get("strategy") == "CUBE" and cube in base.groups:
            return base.vertices[base.groups[cube]].mean(axis=0)
        if "default_position" in spec:
            x, y, z = spec["default_position"]  # Blender frame: Z up, -Y forward
            return np.array([x, z, -y], dtype=np.float64)
        raise AssetError(f"{path}: bone {bone!r} {end}: cube {cube!r} not in base mesh, no default")

    names = tuple(bones)
    return Rig(
        names,
        {n: bones[n].get("parent", "") for n in names},
        {n: position(n, "head") for n in names},
        {n: position(n, "tail") for n in names},
    )


def read_weights(path: Path, n_vertices: int) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Read ``weights.cmu_mb.json``: bone -> (base vertex indices, weights)."""
    path = Path(path)
    if not path.is_file():
        raise AssetError(f"{path}: file not found")
    try:
        table = json.loads(path.read_text())["weights"]
    except (json.JSONDecodeError, KeyError, TypeError) as exc:
        raise AssetError(f"{path}: not a MakeHuman weights file ({exc})") from None
    out = {}
    for bone, pairs in table.items():
        arr = np.asarray(pairs, dtype=np.float64).reshape(-1, 2)
        idx = arr[:, 0].astype(np.int64)
        if len(idx) and (idx.min() < 0 or idx.max() >= n_vertices):
            raise AssetError(f"{path}: bone {bone!r} weights a vertex outside the base mesh")
        out[bone] = (idx, arr[:, 1])
    return out
