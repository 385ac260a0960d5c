"""Point Cloud Library files (PCD v0.7) as depth recordings.

A PCD file is a text header (``VERSION``, ``FIELDS``, ``SIZE``, ``TYPE``, ``COUNT``, ``WIDTH``,
``HEIGHT``, ``VIEWPOINT``, ``POINTS``, ``DATA``) followed by the points in one of three
encodings: ``ascii`` (one point per line), ``binary`` (the points one after another, the fields of
each point together) and ``binary_compressed`` (two little-endian uint32, the compressed and the
uncompressed size, then one LZF block holding the fields one after another: every x, then every
y, ...).  LZF (Marc Lehmann's liblzf) is decoded here (:func:`lzf_decompress`).

An *organised* cloud (``HEIGHT`` > 1) is a depth image: point ``(row, col)`` is pixel
``(row, col)``, NaN where the sensor read nothing.  :func:`pcd_to_recording` makes it a one-frame
:class:`~depthpose.recording.Recording`: the depth is each point's Z, and the pinhole intrinsics
are fitted to the points (``col = cx + fx x / z``, ``row = cy + fy y / z`` by least squares),
since a PCD file carries none.  PCL's camera frame has +X right and +Y down; depthpose's has +X to
the sensor's left and +Y up (docs/recording-format.md): the same pinhole, the axes flipped.

References
----------
Point Cloud Library, "The PCD (Point Cloud Data) file format", pointclouds.org documentation.
M. Lehmann, liblzf (the LZF format: literal runs and back references).
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from depthpose._jit import njit
from depthpose.camera import Intrinsics
from depthpose.recording import Recording, RecordingError

#: PCD ``TYPE`` and ``SIZE`` -> numpy dtype (little-endian, as PCL writes them).
_DTYPES = {
    ("F", 4): "<f4",
    ("F", 8): "<f8",
    ("U", 1): "u1",
    ("U", 2): "<u2",
    ("U", 4): "<u4",
    ("U", 8): "<u8",
    ("I", 1): "i1",
    ("I", 2): "<i2",
    ("I", 4): "<i4",
    ("I", 8): "<i8",
}
_HEADER_KEYS = ("VERSION", "FIELDS", "SIZE", "TYPE", "COUNT", "WIDTH", "HEIGHT", "VIEWPOINT", "POINTS", "DATA")
#: The largest cloud read (points): a Kinect-class sensor has 0.3-1 million; a header asking for
#: more is taken for a damaged file rather than allocated.
MAX_POINTS = 50_000_000


@dataclass(frozen=True)
class PointCloud:
    """The points of a PCD file.

    Attributes
    ----------
    fields : dict of str -> ndarray
        Each field's values, (height, width) or (height, width, count), in the file's dtype.
    width, height : int
        The cloud's organisation (``height`` 1: unorganised).
    viewpoint : (7,) float64
        The acquisition viewpoint (translation, then a quaternion w x y z).
    data : str
        The encoding read: ``ascii``, ``binary`` or ``binary_compressed``.
    """

    fields: dict[str, np.ndarray]
    width: int
    height: int
    viewpoint: np.ndarray = field(default_factory=lambda: np.array([0, 0, 0, 1, 0, 0, 0], float))
    data: str = "binary"

    @property
    def organised(self) -> bool:
        return self.height > 1

    def xyz(self) -> np.ndarray:
        """(height, width, 3) float64 points, metres, PCL's frame; NaN where none was read."""
        missing = [name for name in "xyz" if name not in self.fields]
        if missing:
            raise RecordingError(f"the cloud has no field {', '.join(missing)} (fields: {', '.join(self.fields)})")
        return np.stack([self.fields[name].astype(np.float64) for name in "xyz"], axis=-1)


def read_pcd(path: str | os.PathLike) -> PointCloud:
    """The cloud of a PCD v0.7 file (``ascii``, ``binary`` or ``binary_compressed``).

    Raises
    ------
    RecordingError
        A missing or unreadable file, a header that is not PCD's (which key, which value), data
        shorter than the header says, a damaged LZF block.
    """
    path = Path(path)
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise RecordingError(f"{path}: no such file") from None
    except OSError as exc:
        raise RecordingError(f"{path}: cannot read it: {exc.strerror or exc}") from None
    header, offset = _header(raw, path)
    names = header["FIELDS"]
    n = len(names)
    sizes = [int(v) for v in header.get("SIZE", ["4"] * n)]
    types = header.get("TYPE", ["F"] * n)
    counts = [int(v) for v in header.get("COUNT", ["1"] * n)]
    if not len(sizes) == len(types) == len(counts) == n:
        raise RecordingError(
            f"{path}: FIELDS, SIZE, TYPE and COUNT name {n}, {len(sizes)}, {len(types)}, {len(counts)} fields"
        )
    try:
        dtypes = [np.dtype(_DTYPES[(t, s)]) for t, s in zip(types, sizes)]
    except KeyError as exc:
        raise RecordingError(
            f"{path}: a field of TYPE {exc.args[0][0]} and SIZE {exc.args[0][1]} is not PCD's"
        ) from None
    width, height = _positive(header, "WIDTH", path), _positive(header, "HEIGHT", path)
    points = _positive(header, "POINTS", path) if "POINTS" in header else width * height
    if points != width * height:
        raise RecordingError(f"{path}: POINTS {points} is not WIDTH x HEIGHT ({width} x {height})")
    if points > MAX_POINTS:
        raise RecordingError(f"{path}: {points} points, more than {MAX_POINTS} (a damaged header?)")
    data = header["DATA"][0].lower()
    body = raw[offset:]
    if data == "ascii":
        columns = _ascii(body, sum(counts), points, path)
    elif data == "binary":
        record = np.dtype([(f"f{k}", dt, (c,)) for k, (dt, c) in enumerate(zip(dtypes, counts))])
        if len(body) < points * record.itemsize:
            raise RecordingError(f"{path}: {len(body)} bytes of binary data, {points * record.itemsize} expected")
        table = np.frombuffer(body, dtype=record, count=points)
        columns = [table[f"f{k}"] for k in range(n)]
    elif data == "binary_compressed":
        columns = _compressed(body, dtypes, counts, points, path)
    else:
        raise RecordingError(f"{path}: DATA {header['DATA'][0]!r} is not ascii, binary or binary_compressed")
    fields: dict[str, np.ndarray] = {}
    for name, dt, count, column in zip(names, dtypes, counts, columns):
        values = np.asarray(column).astype(dt, copy=False).reshape(height, width, count)
        fields[name] = values[..., 0] if count == 1 else values
    viewpoint = np.array([float(v) for v in header.get("VIEWPOINT", ["0", "0", "0", "1", "0", "0", "0"])])
    if viewpoint.shape != (7,):
        raise RecordingError(f"{path}: VIEWPOINT must hold 7 numbers, got {viewpoint.size}")
    return PointCloud(fields=fields, width=width, height=height, viewpoint=viewpoint, data=data)


def pcd_to_recording(cloud: PointCloud, *, source: str = "") -> Recording:
    """A one-frame recording of an organised cloud: its Z as the depth (millimetres, 0 where NaN
    or beyond 65.5 m) and pinhole intrinsics fitted to its points; no background, no joints.

    Raises
    ------
    RecordingError
        An unorganised cloud, one without x, y, z, or too few points to fit a camera to.
    """
    if not cloud.organised:
        raise RecordingError(
            f"the cloud is not organised ({cloud.width} x {cloud.height} points): a depth image needs rows"
        )
    xyz = cloud.xyz()
    intrinsics, residual = fit_intrinsics(xyz)
    z = xyz[..., 2]
    with np.errstate(invalid="ignore"):
        depth = np.where(np.isfinite(z) & (z > 0) & (z < 65.535), np.rint(z * 1000.0), 0).astype(np.uint16)
    meta = {
        "source": "pcd",
        "file": source,
        "pcd_data": cloud.data,
        "intrinsics_fitted": {"rms_px": round(residual, 4)},
        "axes": "PCL's +X right, +Y down flipped to depthpose's +X left, +Y up (the depth is the same)",
    }
    return Recording(
        depth=depth[None],
        timestamps=np.zeros(1),
        intrinsics=intrinsics,
        background=None,
        joints=None,
        meta=meta,
    )


def fit_intrinsics(xyz: np.ndarray) -> tuple[Intrinsics, float]:
    """The pinhole intrinsics of an organised cloud (PCL's frame, (H, W, 3)) and the fit's RMS
    residual in pixels: ``col = cx + fx x / z`` and ``row = cy + fy y / z``, least squares over
    the points read."""
    height, width = xyz.shape[:2]
    rows, cols = np.mgrid[0:height, 0:width]
    with np.errstate(invalid="ignore", divide="ignore"):
        ok = np.isfinite(xyz).all(axis=-1) & (xyz[..., 2] > 0)
    if ok.sum() < 100:
        raise RecordingError(f"only {int(ok.sum())} points with a reading: too few to fit a camera to")
    a, b = xyz[ok, 0] / xyz[ok, 2], xyz[ok, 1] / xyz[ok, 2]
    (fx, cx), res_u, *_ = np.linalg.lstsq(np.stack([a, np.ones_like(a)], 1), cols[ok], rcond=None)
    (fy, cy), res_v, *_ = np.linalg.lstsq(np.stack([b, np.ones_like(b)], 1), rows[ok], rcond=None)
    residual = float(np.sqrt((float(res_u[0]) + float(res_v[0])) / (2 * ok.sum()))) if len(res_u) else 0.0
    fx, fy, cx, cy = (round(float(v), 4) for v in (fx, fy, cx, cy))
    return Intrinsics(fx=fx, fy=fy, cx=cx, cy=cy, width=width, height=height), residual


def lzf_decompress(data: bytes | np.ndarray, size: int) -> np.ndarray:
    """(size,) uint8: the LZF block ``data`` decompressed (liblzf's format: a control byte
    below 32 starts a run of ``ctrl + 1`` literal bytes; above, a back reference of length
    ``(ctrl >> 5) + 2`` (7: plus the next byte) at distance ``((ctrl & 31) << 8) + next + 1``).

    Raises
    ------
    RecordingError
        A block that reads or writes out of bounds, or does not fill ``size`` bytes exactly.
    """
    source = np.frombuffer(data, dtype=np.uint8) if isinstance(data, bytes | bytearray | memoryview) else data
    out = np.empty(int(size), dtype=np.uint8)
    written = _lzf(np.ascontiguousarray(source, dtype=np.uint8), out)
    if written != size:
        what = "reads past its end or refers before the start" if written < 0 else f"gives {written} bytes"
        raise RecordingError(f"a damaged LZF block: it {what}, {size} expected")
    return out


@njit(cache=True)
def _lzf(source: np.ndarray, out: np.ndarray) -> int:
    """Decompresses ``source`` into ``out``; the bytes written, or -1 on a damaged block."""
    i, o, n, m = 0, 0, source.shape[0], out.shape[0]
    while i < n:
        ctrl = int(source[i])
        i += 1
        if ctrl < 32:  # a literal run
            length = ctrl + 1
            if i + length > n or o + length > m:
                return -1
            out[o : o + length] = source[i : i + length]
            i += length
            o += length
        else:  # a back reference
            length = ctrl >> 5
            if length == 7:
                if i >= n:
                    return -1
                length += int(source[i])
                i += 1
            if i >= n:
                return -1
            ref = o - ((ctrl & 31) << 8) - int(source[i]) - 1
            i += 1
            length += 2
            if ref < 0 or o + length > m:
                return -1
            for k in range(length):  # byte by byte: a reference may overlap what it writes
                out[o + k] = out[ref + k]
            o += length
    return o


def _header(raw: bytes, path: Path) -> tuple[dict[str, list[str]], int]:
    """The header's keys and values, and where the data begins."""
    header: dict[str, list[str]] = {}
    offset = 0
    while offset < len(raw):
        end = raw.find(b"\n", offset)
        if end < 0:
            raise RecordingError(f"{path}: the header ends before DATA (not a PCD file?)")
        line = raw[offset:end].decode("ascii", errors="replace").strip()
        offset = end + 1
        if not line or line.startswith("#"):
            continue
        key, *values = line.split()
        if key.upper() not in _HEADER_KEYS:
            raise RecordingError(f"{path}: {key!r} is no PCD header key (not a PCD file?)")
        header[key.upper()] = values
        if key.upper() == "DATA":
            break
    for key in ("FIELDS", "WIDTH", "HEIGHT", "DATA"):
        if not header.get(key):
            raise RecordingError(f"{path}: the header has no {key} (not a PCD v0.7 file?)")
    return header, offset


def _positive(header: dict[str, list[str]], key: str, path: Path) -> int:
    try:
        value = int(header[key][0])
    except (ValueError, IndexError):
        raise RecordingError(f"{path}: {key} must be a whole number, got {' '.join(header[key])!r}") from None
    if value < 1:
        raise RecordingError(f"{path}: {key} must be positive, got {value}")
    return value


def _ascii(body: bytes, values_per_point: int, points: int, path: Path) -> list[np.ndarray]:
    text = body.decode("ascii", errors="replace").replace("nan", "NaN")
    try:
        table = np.array(text.split(), dtype=np.float64)
    except ValueError:
        raise RecordingError(f"{path}: ascii data with a value that is not a number") from None
    if table.size < points * values_per_point:
        raise RecordingError(f"{path}: {table.size} ascii values, {points * values_per_point} expected")
    table = table[: points * values_per_point].reshape(points, values_per_point)
    return [table[:, k] for k in range(values_per_point)]


def _compressed(body: bytes, dtypes: list[np.dtype], counts: list[int], points: int, path: Path) -> list[np.ndarray]:
    if len(body) < 8:
        raise RecordingError(f"{path}: binary_compressed data without its two sizes")
    compressed, size = (int(v) for v in np.frombuffer(body[:8], dtype="<u4"))
    expected = points * sum(dt.itemsize * c for dt, c in zip(dtypes, counts))
    if size != expected:
        raise RecordingError(f"{path}: the uncompressed size {size} is not the {expected} bytes of the header's points")
    if len(body) < 8 + compressed:
        raise RecordingError(f"{path}: {len(body) - 8} bytes of compressed data, {compressed} announced")
    try:
        plain = lzf_decompress(body[8 : 8 + compressed], size)
    except RecordingError as exc:
        raise RecordingError(f"{path}: {exc}") from None
    columns, at = [], 0
    for dt, count in zip(dtypes, counts):  # field after field, each all points
        nbytes = points * dt.itemsize * count
        columns.append(np.frombuffer(plain[at : at + nbytes].tobytes(), dtype=dt).reshape(points, count))
        at += nbytes
    return columns
