"""Azure Kinect recordings through PyAV: the reference recording's depth and calibration as PyAV
shows them, the Azure Kinect SDK's projection against OpenCV's with our coefficients, and the
errors (no SDK for a live device, no PyAV, an unreadable file) as one line."""

from __future__ import annotations

import json
import sys

import numpy as np
import pytest

from depthpose.cli import main
from depthpose.sources.base import SourceError
from depthpose.sources.k4a import K4aRecordingSource, depth_calibration
from depthpose.sources.spec import open_source


@pytest.fixture(scope="module")
def mkv(data_dir):
    return data_dir / "azure-kinect" / "recording.mkv"


def _pyav_depth_and_calibration(path):
    """What PyAV itself shows: the DEPTH track's frames (gray16be) and the calibration attachment."""
    import av

    with av.open(str(path)) as container:
        (stream,) = [s for s in container.streams.video if s.metadata.get("title") == "DEPTH"]
        (attachment,) = [s for s in container.streams if s.type == "attachment"]
        calibration = json.loads(bytes(attachment.data))
        frames = [f.to_ndarray() for packet in container.demux(stream) for f in packet.decode()]
    return frames, calibration


def test_the_recording_gives_its_640x576_depth_frames_and_calibration(mkv):
    expected, calibration = _pyav_depth_and_calibration(mkv)
    raw = list(K4aRecordingSource(mkv, undistort=False).frames())
    assert len(raw) == len(expected) == 1
    assert raw[0].depth.shape == (576, 640) and raw[0].depth.dtype == np.uint16
    np.testing.assert_array_equal(raw[0].depth, expected[0])  # millimetres, as PyAV decodes them
    assert 0 < raw[0].depth.max() <= 3690

    # The intrinsics of NFOV_UNBINNED from the attachment, as the Azure Kinect SDK derives them:
    # normalised to the 1024x1024 sensor, cropped by (192, 180), shifted to pixel centres.
    (depth_camera,) = [
        c for c in calibration["CalibrationInformation"]["Cameras"] if c["Purpose"] == "CALIBRATION_CameraPurposeDepth"
    ]
    cx, cy, fx, fy, k1, k2, k3, k4, k5, k6, _, _, p2, p1 = depth_camera["Intrinsics"]["ModelParameters"][:14]
    source = open_source(f"k4a:{mkv}")
    got = source.intrinsics
    assert (got.width, got.height) == (640, 576)
    assert got.fx == pytest.approx(fx * 1024) and got.fy == pytest.approx(fy * 1024)
    assert got.cx == pytest.approx(cx * 1024 - 192 - 0.5) and got.cy == pytest.approx(cy * 1024 - 180 - 0.5)
    np.testing.assert_allclose(source.distortion, [k1, k2, p1, p2, k3, k4, k5, k6])
    assert source.metric_radius == pytest.approx(depth_camera["MetricRadius"])
    assert source.meta["depth_mode"] == "NFOV_UNBINNED" and source.meta["serial"] == "001514394512"

    # Undistorted by nearest neighbour: no depth that the file does not hold (nothing blended).
    (frame,) = list(source.frames())
    assert frame.depth.shape == (576, 640)
    assert set(np.unique(frame.depth)) <= set(np.unique(expected[0]))
    assert (frame.depth > 0).mean() > 0.7


def _k4a_project(points: np.ndarray, params: list[float], width_scale: float, crop: tuple[float, float]) -> np.ndarray:
    """The Azure Kinect SDK's projection (transformation_project_internal, Brown-Conrady), written out."""
    cx, cy, fx, fy, k1, k2, k3, k4, k5, k6, codx, cody, p2, p1 = params[:14]
    x, y = points[:, 0] / points[:, 2] - codx, points[:, 1] / points[:, 2] - cody
    rs = x * x + y * y
    d = (1 + k1 * rs + k2 * rs**2 + k3 * rs**3) / (1 + k4 * rs + k5 * rs**2 + k6 * rs**3)
    xd = x * d + (rs + 2 * x * x) * p2 + 2 * x * y * p1 + codx
    yd = y * d + (rs + 2 * y * y) * p1 + 2 * x * y * p2 + cody
    u = xd * fx * width_scale + cx * width_scale - crop[0] - 0.5
    v = yd * fy * width_scale + cy * width_scale - crop[1] - 0.5
    return np.stack([u, v], axis=1)


def test_our_opencv_coefficients_project_as_the_azure_kinect_sdk_does(mkv):
    import cv2

    _, calibration = _pyav_depth_and_calibration(mkv)
    (depth_camera,) = [
        c for c in calibration["CalibrationInformation"]["Cameras"] if c["Purpose"] == "CALIBRATION_CameraPurposeDepth"
    ]
    intrinsics, coefficients, radius = depth_calibration(json.dumps(calibration), "NFOV_UNBINNED")
    rng = np.random.default_rng(0)
    points = np.column_stack([rng.uniform(-1.0, 1.0, (500, 2)), np.ones(500)]) * rng.uniform(0.5, 4.0, (500, 1))
    points = points[np.hypot(points[:, 0] / points[:, 2], points[:, 1] / points[:, 2]) < radius]
    matrix = np.array([[intrinsics.fx, 0, intrinsics.cx], [0, intrinsics.fy, intrinsics.cy], [0, 0, 1.0]])
    ours, _ = cv2.projectPoints(points, np.zeros(3), np.zeros(3), matrix, coefficients)
    sdk = _k4a_project(points, depth_camera["Intrinsics"]["ModelParameters"], 1024, (192, 180))
    np.testing.assert_allclose(ours.reshape(-1, 2), sdk, atol=1e-3)  # pixels


def _one_line_error(argv: list[str], capsys) -> str:
    assert main(argv) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("depthpose: error: ") and "Traceback" not in err, err
    return err


def test_a_live_azure_kinect_without_its_sdk_fails_in_one_line(capsys, tmp_path):
    with pytest.raises(SourceError, match="Azure Kinect SDK and pyk4a"):
        open_source("k4a")
    err = _one_line_error(["record", "--source", "k4a", "--seconds", "1", "--out", str(tmp_path / "r.npz")], capsys)
    assert "k4a:FILE.mkv" in err


def test_without_pyav_and_with_an_unreadable_file_the_errors_are_one_line(monkeypatch, capsys, tmp_path, mkv):
    garbage = tmp_path / "garbage.mkv"
    garbage.write_bytes(b"\x1a\x45\xdf\xa3 not matroska" * 50)
    with pytest.raises(SourceError, match="garbage.mkv"):
        open_source(f"k4a:{garbage}")
    err = _one_line_error(["track", f"k4a:{garbage}", "--out", str(tmp_path / "r.json")], capsys)
    assert "garbage.mkv" in err
    monkeypatch.setitem(sys.modules, "av", None)  # `import av` fails
    err = _one_line_error(["track", f"k4a:{mkv}", "--out", str(tmp_path / "r.json")], capsys)
    assert "needs the k4a extra: pip install 'depthpose[k4a]'" in err
