"""PCD v0.7 files (ascii, binary, binary_compressed with LZF) as depth recordings, and the real
Kinect frame of five people (depthpose.datasets.pcd, depthpose import pcd)."""

from __future__ import annotations

import numpy as np
import pytest

from depthpose.cli import main
from depthpose.datasets.pcd import fit_intrinsics, lzf_decompress, pcd_to_recording, read_pcd
from depthpose.paths import resolve_data_dir
from depthpose.recording import Recording, RecordingError

FIVE_PEOPLE = resolve_data_dir() / "pcl-people" / "five_people.pcd"


def organised_cloud(width=40, height=30, fx=50.0, cx=19.5, cy=14.5, seed=0):
    """(H, W, 3) float32 points of a pinhole camera (PCL's frame: +X right, +Y down), NaN holes."""
    rng = np.random.default_rng(seed)
    rows, cols = np.mgrid[0:height, 0:width].astype(np.float64)
    z = 1.5 + rng.random((height, width))
    xyz = np.stack([(cols - cx) / fx * z, (rows - cy) / fx * z, z], axis=-1).astype(np.float32)
    xyz[rng.random((height, width)) < 0.1] = np.nan
    return xyz


def literal_lzf(data: bytes) -> bytes:
    """A valid LZF block of literal runs only (32 bytes at most each)."""
    out = bytearray()
    for k in range(0, len(data), 32):
        chunk = data[k : k + 32]
        out += bytes([len(chunk) - 1]) + chunk
    return bytes(out)


def write_pcd(path, xyz, encoding: str) -> None:
    height, width = xyz.shape[:2]
    rgba = np.arange(width * height, dtype=np.uint32)
    header = (
        "# .PCD v0.7 - Point Cloud Data file format\nVERSION 0.7\nFIELDS x y z rgba\nSIZE 4 4 4 4\n"
        f"TYPE F F F U\nCOUNT 1 1 1 1\nWIDTH {width}\nHEIGHT {height}\nVIEWPOINT 0 0 0 1 0 0 0\n"
        f"POINTS {width * height}\nDATA {encoding}\n"
    ).encode()
    flat = xyz.reshape(-1, 3)
    if encoding == "ascii":
        body = "\n".join(f"{x} {y} {z} {c}" for (x, y, z), c in zip(flat, rgba)).encode() + b"\n"
    elif encoding == "binary":
        record = np.zeros(len(flat), dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("rgba", "<u4")])
        record["x"], record["y"], record["z"], record["rgba"] = flat[:, 0], flat[:, 1], flat[:, 2], rgba
        body = record.tobytes()
    else:
        plain = b"".join(np.ascontiguousarray(a).tobytes() for a in (flat[:, 0], flat[:, 1], flat[:, 2], rgba))
        packed = literal_lzf(plain)
        body = np.array([len(packed), len(plain)], dtype="<u4").tobytes() + packed
    path.write_bytes(header + body)


@pytest.mark.parametrize("encoding", ["ascii", "binary", "binary_compressed"])
def test_each_encoding_reads_back_the_cloud_and_makes_a_depth_recording(tmp_path, encoding):
    xyz = organised_cloud()
    write_pcd(tmp_path / "c.pcd", xyz, encoding)
    cloud = read_pcd(tmp_path / "c.pcd")
    assert (cloud.width, cloud.height, cloud.data, list(cloud.fields)) == (40, 30, encoding, ["x", "y", "z", "rgba"])
    np.testing.assert_array_equal(cloud.xyz(), xyz.astype(np.float64))  # NaN where NaN
    np.testing.assert_array_equal(cloud.fields["rgba"].ravel(), np.arange(1200))
    rec = pcd_to_recording(cloud, source="c.pcd")
    c = rec.intrinsics
    assert (c.width, c.height) == (40, 30) and c.fx == pytest.approx(50.0, abs=1e-3)
    assert c.fy == pytest.approx(50.0, abs=1e-3) and (c.cx, c.cy) == pytest.approx((19.5, 14.5), abs=1e-3)
    expected = np.where(np.isfinite(xyz[..., 2]), np.rint(xyz[..., 2].astype(np.float64) * 1000), 0)
    np.testing.assert_array_equal(rec.depth[0], expected.astype(np.uint16))
    assert rec.background is None and rec.joints is None and rec.meta["source"] == "pcd"


def test_lzf_back_references_and_damaged_blocks():
    # "abc" literally, then a back reference of 7 bytes at distance 3 (overlapping what it writes)
    block = bytes([2]) + b"abc" + bytes([(5 << 5) | 0, 2])
    assert lzf_decompress(block, 10).tobytes() == b"abcabcabca"
    with pytest.raises(RecordingError, match="damaged LZF"):
        lzf_decompress(bytes([2]) + b"abc" + bytes([(5 << 5) | 0, 9]), 10)  # refers before the start
    with pytest.raises(RecordingError, match="damaged LZF"):
        lzf_decompress(bytes([5]) + b"abc", 6)  # a literal run past the end
    with pytest.raises(RecordingError, match="gives 3 bytes"):
        lzf_decompress(bytes([2]) + b"abc", 5)


def test_bad_files_are_one_clear_error(tmp_path):
    with pytest.raises(RecordingError, match="no such file"):
        read_pcd(tmp_path / "missing.pcd")
    (tmp_path / "text.pcd").write_text("hello world\n")
    with pytest.raises(RecordingError, match="no PCD header key"):
        read_pcd(tmp_path / "text.pcd")
    xyz = organised_cloud()
    write_pcd(tmp_path / "c.pcd", xyz, "binary")
    whole = (tmp_path / "c.pcd").read_bytes()
    (tmp_path / "short.pcd").write_bytes(whole[:-100])
    with pytest.raises(RecordingError, match="bytes of binary data"):
        read_pcd(tmp_path / "short.pcd")
    (tmp_path / "points.pcd").write_bytes(whole.replace(b"POINTS 1200", b"POINTS 1201"))
    with pytest.raises(RecordingError, match="POINTS 1201 is not WIDTH x HEIGHT"):
        read_pcd(tmp_path / "points.pcd")
    write_pcd(tmp_path / "flat.pcd", xyz.reshape(1, -1, 3), "binary")
    with pytest.raises(RecordingError, match="not organised"):
        pcd_to_recording(read_pcd(tmp_path / "flat.pcd"))
    with pytest.raises(RecordingError, match="too few"):
        fit_intrinsics(np.full((10, 10, 3), np.nan))


@pytest.mark.skipif(not FIVE_PEOPLE.is_file(), reason="reference data directory absent")
def test_the_real_frame_of_five_people_imports_as_a_kinect_frame(tmp_path, capsys):
    """PCL's five_people.pcd (binary_compressed): 640x480, about 78 % of the pixels read at
    1.8-9.8 m, and the Kinect v1's default camera (fx 525, principal point at the centre) fitted
    back exactly from the points."""
    out = tmp_path / "five.npz"
    assert main(["import", "pcd", str(FIVE_PEOPLE), "--out", str(out)]) == 0
    assert "1 frame 640x480" in capsys.readouterr().out
    rec = Recording.load(out)
    c = rec.intrinsics
    assert (c.width, c.height, c.fx, c.fy, c.cx, c.cy) == (640, 480, 525.0, 525.0, 319.5, 239.5)
    seen = rec.depth[0] > 0
    assert 0.75 < seen.mean() < 0.81 and 1700 < rec.depth[0][seen].min() and rec.depth[0].max() < 9800
    assert rec.meta["intrinsics_fitted"]["rms_px"] < 0.01
    assert main(["import", "pcd", str(tmp_path / "nope.pcd"), "--out", str(out)]) == 1
