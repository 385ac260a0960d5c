"""Drawing (depth colours, skeletons, labelled points), `depthpose show`, `depthpose import skeltrack`."""

from __future__ import annotations

import argparse
import json

import cv2
import numpy as np
import numpy.testing as npt
import pytest

from depthpose import draw
from depthpose.camera import KINECT, SR4000
from depthpose.cli import CommandError
from depthpose.commands import importer, show
from depthpose.datasets.skeltrack import read_skeltrack
from depthpose.recording import Recording, RecordingError
from depthpose.skeleton import JOINT_INDEX, JOINT_NAMES


def run_command(module, argv: list[str]) -> int:
    """Parse ``argv`` with only ``module``'s sub-commands and run it, as depthpose.cli does."""
    parser = argparse.ArgumentParser()
    module.register(parser.add_subparsers(dest="command"))
    args = parser.parse_args(argv)
    return args.func(args)


def read_png(path) -> np.ndarray:
    image = cv2.imread(str(path), cv2.IMREAD_COLOR)
    assert image is not None, f"{path} is not a readable image"
    return cv2.cvtColor(image, cv2.COLOR_BGR2RGB)


def standing_joints(distance_m=3.0) -> np.ndarray:
    """(20, 3) camera-frame joints of a person facing the camera, arms out.

    Facing the camera, the person's left side is on the camera's right (-X).
    """
    y = {
        "HipCenter": 0.0,
        "Spine": 0.2,
        "ShoulderCenter": 0.5,
        "Head": 0.7,
        "Shoulder": 0.45,
        "Elbow": 0.45,
        "Wrist": 0.45,
        "Hand": 0.45,
        "Hip": -0.05,
        "Knee": -0.45,
        "Ankle": -0.8,
        "Foot": -0.95,
    }
    x = {
        "Shoulder": 0.2,
        "Elbow": 0.45,
        "Wrist": 0.65,
        "Hand": 0.8,
        "Hip": 0.1,
        "Knee": 0.12,
        "Ankle": 0.12,
        "Foot": 0.25,
    }
    joints = np.zeros((20, 3))
    for j, name in enumerate(JOINT_NAMES):
        base = name.removesuffix("Left").removesuffix("Right")
        side = -1.0 if name.endswith("Left") else 1.0
        joints[j] = (side * x.get(base, 0.0) if base in x else 0.0, y[base], distance_m)
    return joints


def synthetic_recording(n=3, joints=True) -> Recording:
    rng = np.random.default_rng(0)
    depth = rng.integers(2000, 4000, size=(n,) + SR4000.shape, dtype=np.uint16)
    depth[:, :10] = 0
    truth = np.repeat(standing_joints()[None], n, axis=0).astype(np.float32) if joints else None
    return Recording(
        depth=depth, timestamps=np.arange(n) / 30.0, intrinsics=SR4000, joints=truth, meta={"camera": "sr4000"}
    )


def colour_count(image, color) -> int:
    return int(np.all(image == np.array(color, dtype=np.uint8), axis=-1).sum())


# ----------------------------------------------------------------------------- draw


def test_depth_colours_near_red_far_blue_missing_black():
    depth = np.array([[0, 1000, 2000, 3000]], dtype=np.uint16)
    rgb = draw.depth_to_rgb(depth, near_mm=1000, far_mm=3000)
    assert rgb.shape == (1, 4, 3) and rgb.dtype == np.uint8
    npt.assert_array_equal(rgb[0, 0], draw.NO_READING_COLOR)
    near, far = rgb[0, 1].astype(int), rgb[0, 3].astype(int)
    assert near[0] > near[2] + 50 and far[2] > far[0] + 20  # red vs blue end of turbo
    # Defaults: the percentiles of the valid readings, so a depth shift keeps the colours.
    npt.assert_array_equal(draw.depth_to_rgb(depth + np.uint16(500) * (depth > 0)), draw.depth_to_rgb(depth))
    with pytest.raises(ValueError, match="`depth_mm` must be"):
        draw.depth_to_rgb(depth.astype(np.float32))


def test_upscale_makes_blocks():
    image = np.arange(6, dtype=np.uint8).reshape(2, 3)[..., None].repeat(3, axis=2)
    big = draw.upscale(image, 3)
    assert big.shape == (6, 9, 3)
    assert np.all(big[3:6, 6:9] == image[1, 2]) and np.all(big[:3, :3] == image[0, 0])
    with pytest.raises(ValueError):
        draw.upscale(image, 0)


def test_skeleton_sides_in_their_colours_at_the_projected_joints():
    scale = 3
    image = np.zeros((144 * scale, 176 * scale, 3), dtype=np.uint8)
    joints_px = SR4000.project(standing_joints())
    draw.draw_skeleton(image, joints_px, scale=scale)
    assert colour_count(image, draw.LEFT_COLOR) > 200 and colour_count(image, draw.RIGHT_COLOR) > 200
    # The left hand is drawn left-coloured at its projection (seen from the camera, on the right).
    u, v = (joints_px[JOINT_INDEX["HandLeft"]] + 0.5) * scale - 0.5
    npt.assert_array_equal(image[int(round(v)), int(round(u))], draw.LEFT_COLOR)
    assert u > image.shape[1] / 2
    u, v = (joints_px[JOINT_INDEX["Head"]] + 0.5) * scale - 0.5
    npt.assert_array_equal(image[int(round(v)), int(round(u))], draw.CENTRE_COLOR)


def test_hidden_and_unknown_joints_are_not_drawn():
    joints_px = SR4000.project(standing_joints())
    joints_px[JOINT_INDEX["HandRight"]] = np.nan
    visible = np.ones(20, dtype=bool)
    visible[JOINT_INDEX["FootLeft"]] = False
    image = np.zeros((144, 176, 3), dtype=np.uint8)
    draw.draw_skeleton(image, joints_px, visible=visible, radius=2, thickness=1)
    for name in ("HandRight", "FootLeft"):
        u, v = np.rint(SR4000.project(standing_joints())[JOINT_INDEX[name]]).astype(int)
        assert image[v - 1 : v + 2, u - 1 : u + 2].max() < 40, name  # at most anti-aliasing
    with pytest.raises(ValueError, match="`joints_px` must be"):
        draw.draw_skeleton(image, joints_px[:5])


def test_labelled_points():
    image = np.zeros((100, 100, 3), dtype=np.uint8)
    draw.draw_points(
        image, [[20.0, 20.0], [70.0, 60.0], [np.nan, 5.0]], labels=["e1", "e2", "e3"], color=(255, 255, 0), radius=5
    )
    ring = image[15:26, 15:26]
    assert colour_count(ring, (255, 255, 0)) > 10
    assert colour_count(image[60:90, 60:100], (255, 255, 0)) > 20  # marker and label
    with pytest.raises(ValueError, match="one entry per point"):
        draw.draw_points(image, [[1.0, 1.0]], labels=["a", "b"])


def test_png_round_trip(tmp_path):
    image = np.zeros((4, 5, 3), dtype=np.uint8)
    image[1, 2] = (255, 10, 0)
    path = draw.save_png(tmp_path / "x.png", image)
    npt.assert_array_equal(read_png(path), image)


# ----------------------------------------------------------------------------- show


def test_show_writes_an_enlarged_frame_with_the_skeleton(tmp_path, capsys):
    rec_path = synthetic_recording().save(tmp_path / "rec.npz")
    out = tmp_path / "frame.png"
    assert run_command(show, ["show", str(rec_path), "--frame", "1", "--out", str(out)]) == 0
    image = read_png(out)
    assert image.shape == (432, 528, 3)  # 176x144 enlarged 3 times
    assert colour_count(image, draw.LEFT_COLOR) > 100 and colour_count(image, draw.RIGHT_COLOR) > 100
    assert "528x432, frame 1, with skeleton" in capsys.readouterr().out
    plain = tmp_path / "plain.png"
    run_command(show, ["show", str(rec_path), "--frame", "-1", "--out", str(plain), "--no-skeleton", "--scale", "2"])
    image = read_png(plain)
    assert image.shape == (288, 352, 3) and colour_count(image, draw.LEFT_COLOR) == 0


def test_show_without_ground_truth(tmp_path):
    rec_path = synthetic_recording(joints=False).save(tmp_path / "rec.npz")
    out = tmp_path / "frame.png"
    run_command(show, ["show", str(rec_path), "--out", str(out)])
    assert colour_count(read_png(out), draw.LEFT_COLOR) == 0


def test_show_frame_out_of_range(tmp_path):
    rec_path = synthetic_recording(n=3).save(tmp_path / "rec.npz")
    with pytest.raises(CommandError, match=r"--frame 3 is out of range: .*rec.npz has 3 frames \(0..2\)"):
        run_command(show, ["show", str(rec_path), "--frame", "3", "--out", str(tmp_path / "f.png")])
    assert not (tmp_path / "f.png").exists()


def test_show_missing_recording(tmp_path):
    with pytest.raises(CommandError, match="nope.npz: no such file"):
        run_command(show, ["show", str(tmp_path / "nope.npz"), "--out", str(tmp_path / "f.png")])


def test_show_unwritable_output(tmp_path):
    rec_path = synthetic_recording().save(tmp_path / "rec.npz")
    with pytest.raises(CommandError, match="the directory .*missing does not exist"):
        run_command(show, ["show", str(rec_path), "--out", str(tmp_path / "missing" / "f.png")])


# ----------------------------------------------------------------------------- import skeltrack


def test_import_skeltrack_frames(data_dir, tmp_path, capsys):
    source = data_dir / "skeltrack-kinect"
    out = tmp_path / "skeltrack.npz"
    assert run_command(importer, ["import", "skeltrack", str(source), "--out", str(out)]) == 0
    assert "12 frames 640x480" in capsys.readouterr().out
    rec = Recording.load(out)
    assert len(rec) == 12 and rec.shape == (480, 640)
    assert rec.intrinsics == KINECT
    npt.assert_allclose(rec.timestamps, np.arange(12) / 30.0)
    assert rec.background is None and rec.joints is None
    assert rec.meta["licence"] == "LGPL-3.0" and "Skeltrack" in rec.meta["source"]
    numbers = [int(name.rsplit("-", 1)[1]) for name in rec.meta["files"]]
    assert numbers == sorted(numbers) and numbers[0] == 82823944  # numeric, not lexicographic order
    first = np.fromfile(source / rec.meta["files"][0], dtype="<u2").reshape(480, 640)
    npt.assert_array_equal(rec.depth[0], first)
    readings = rec.depth[rec.depth > 0]
    assert 700 <= readings.min() and readings.max() <= 2000  # the person, 0.72-1.99 m away


def test_import_skeltrack_default_directory_and_fps(data_dir, tmp_path, monkeypatch):
    monkeypatch.setenv("DEPTHPOSE_DATA", str(data_dir))
    out = tmp_path / "s.npz"
    run_command(importer, ["import", "skeltrack", "--out", str(out), "--fps", "10"])
    npt.assert_allclose(Recording.load(out).timestamps[:3], [0.0, 0.1, 0.2])


def test_import_skeltrack_errors(tmp_path):
    out = str(tmp_path / "out.npz")
    with pytest.raises(CommandError, match="no-dir: no such directory"):
        run_command(importer, ["import", "skeltrack", str(tmp_path / "no-dir"), "--out", out])
    empty = tmp_path / "empty"
    empty.mkdir()
    (empty / "COPYING").write_text("licence")
    (empty / "depth-data-x1").write_bytes(b"\0" * 614400)  # not a number: ignored
    with pytest.raises(CommandError, match="empty: no depth-data-<number> files"):
        run_command(importer, ["import", "skeltrack", str(empty), "--out", out])
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "depth-data-1").write_bytes(b"\0" * 614400)
    (bad / "depth-data-2").write_bytes(b"\0" * 1000)
    with pytest.raises(CommandError, match=r"depth-data-2: 1000 bytes, expected 614400 \(640x480 uint16\)"):
        run_command(importer, ["import", "skeltrack", str(bad), "--out", out])
    with pytest.raises(CommandError, match="--fps must be positive"):
        run_command(importer, ["import", "skeltrack", str(bad), "--out", out, "--fps", "0"])
    assert not (tmp_path / "out.npz").exists()


def test_read_skeltrack_sorts_by_number(tmp_path):
    for number, value in ((100, 3), (9, 1), (20, 2)):
        np.full((480, 640), value, dtype="<u2").tofile(tmp_path / f"depth-data-{number}")
    rec = read_skeltrack(tmp_path, fps=30.0)
    npt.assert_array_equal(rec.depth[:, 0, 0], [1, 2, 3])
    with pytest.raises(RecordingError):
        read_skeltrack(tmp_path / "missing")


# ----------------------------------------------------------------------------- bench render


def test_bench_render_reports_every_stage(tmp_path, capsys):
    from depthpose.commands import bench

    assert (
        run_command(
            bench, ["bench", "render", "--frames", "2", "--presets", "sr4000", "--stand-in", "--out", str(tmp_path)]
        )
        == 0
    )
    assert "sr4000" in capsys.readouterr().out
    report = json.loads((tmp_path / "render.json").read_text())
    assert report["benchmark"] == "render" and report["machine"]["cpu_count"] >= 1
    (row,) = report["results"]["presets"]
    assert (row["width"], row["height"], row["vertices"], row["faces"]) == (176, 144, 1554, 3080)
    assert row["actor_pixels"] > 2000
    for stage in ("rasterise", "sensor", "frame"):
        assert row[stage]["n"] == 2 and row[stage]["median_ms"] > 0
    with pytest.raises(CommandError, match="--distance must be in"):
        run_command(bench, ["bench", "render", "--distance", "9", "--out", str(tmp_path)])


def test_bench_render_poses_the_body_model(tmp_path, data_dir, capsys):
    from depthpose.commands import bench

    assert (
        run_command(
            bench,
            [
                "bench",
                "render",
                "--frames",
                "2",
                "--presets",
                "sr4000",
                "--data",
                str(data_dir),
                "--out",
                str(tmp_path),
            ],
        )
        == 0
    )
    assert "skinning (1591 vertices)" in capsys.readouterr().out
    report = json.loads((tmp_path / "render.json").read_text())
    (row,) = report["results"]["presets"]
    assert (row["vertices"], row["faces"]) == (1591, 3140) and row["actor_pixels"] > 1500
    assert report["results"]["mesh"] == "male1591 posed by 02_05"
    with pytest.raises(CommandError, match="no CMU clip"):
        run_command(bench, ["bench", "render", "--motion", "99_01", "--data", str(data_dir), "--out", str(tmp_path)])
