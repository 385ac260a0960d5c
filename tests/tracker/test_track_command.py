"""`depthpose track`: per-frame results, the summary line, recordings without a background
frame, frames with the legs out of view, and clear errors (paper Sect. 3, issue interface)."""

import argparse
import dataclasses
import json

import numpy as np
import pytest

from depthpose.body import load_body_model
from depthpose.camera import SR4000
from depthpose.cli import CommandError
from depthpose.commands import track
from depthpose.motion.files import load_motion
from depthpose.recording import Recording
from depthpose.sim.sensor import sensor_preset
from depthpose.sim.simulate import simulate_clip
from depthpose.skeleton import JOINT_INDEX, JOINT_NAMES, TRACKING_STATES
from depthpose.tracker.tracker import N_LOOKUP_EXTREMA, N_VOTING_EXTREMA, STAGES


def run_track(argv: list[str]) -> int:
    """Parse ``argv`` with only the track command, as depthpose.cli does, and run it."""
    parser = argparse.ArgumentParser()
    track.register(parser.add_subparsers(dest="command"))
    args = parser.parse_args(["track", *argv])
    return args.func(args)


@pytest.fixture(scope="module")
def walk(data_dir, tmp_path_factory):
    """One second of the held-out walk 02_01, simulated on the SR4000, saved."""
    body = load_body_model(data_dir)
    motion = load_motion("02_01", body.rest_joints, data_dir=data_dir, fps=30).slice_time(0.0, 1.0)
    recording = simulate_clip(motion, body, SR4000, sensor_preset("sr4000"), seed=3)
    path = recording.save(tmp_path_factory.mktemp("track") / "walk.npz")
    return recording, path


def test_track_writes_every_frame_and_prints_the_error(walk, data_dir, tmp_path, capsys):
    recording, path = walk
    out = tmp_path / "result.json"
    assert run_track([str(path), "--out", str(out), "--data", str(data_dir)]) == 0
    line = capsys.readouterr().out
    assert "mean joint error" in line and str(out) in line

    result = json.loads(out.read_text())
    assert result["mode"] == "hybrid" and result["joint_names"] == list(JOINT_NAMES)
    assert len(result["frames"]) == len(recording)
    for frame in result["frames"]:
        assert frame["has_person"] and frame["winner"] in ("local", "database")
        assert np.isfinite(np.array(frame["joints"], dtype=float)).all()
        assert np.shape(frame["joints"]) == (20, 3)
        assert set(frame["states"]) <= set(TRACKING_STATES)
        assert set(STAGES) | {"total"} <= set(frame["timings_ms"])
        assert len(frame["extrema5"]) == N_LOOKUP_EXTREMA and len(frame["extrema20"]) == N_VOTING_EXTREMA
    # The joint errors are those of the written joints against the recording's ground truth.
    joints = np.array([f["joints"] for f in result["frames"]], dtype=float)
    errors_mm = 1000 * np.linalg.norm(joints - recording.joints, axis=2)
    summary = result["summary"]
    assert summary["mean_joint_error_mm"] == pytest.approx(errors_mm.mean(), abs=0.1)
    assert summary["mean_joint_error_mm"] < 80.0  # a held-out walk: ~35 mm
    assert f"{summary['mean_joint_error_mm']:.1f} mm" in line
    assert result["frames"][3]["mean_joint_error_mm"] == pytest.approx(errors_mm[3].mean(), abs=0.1)


def test_track_without_a_background_frame(walk, data_dir, tmp_path):
    """Background already removed (0 = no data), no background frame: the body is tracked."""
    recording, _ = walk
    body_only = np.where(recording.depth + 60 < recording.background[None], recording.depth, 0).astype(np.uint16)
    bare = dataclasses.replace(recording, depth=body_only, background=None)
    path = bare.save(tmp_path / "bare.npz")
    out = tmp_path / "bare.json"
    assert run_track([str(path), "--out", str(out), "--data", str(data_dir)]) == 0
    summary = json.loads(out.read_text())["summary"]
    assert summary["frames_with_person"] == len(recording)
    assert summary["mean_joint_error_mm"] < 100.0


def test_track_with_the_legs_out_of_view(walk, data_dir, tmp_path):
    """The image cut off at the knees (the lower legs and feet never in view): every frame
    still gives a pose, the upper body where it is, and no geodesic extremum lies on the cut
    (the border rule)."""
    recording, _ = walk
    knee_rows = [
        SR4000.fy * -j[JOINT_INDEX["KneeLeft"], 1] / j[JOINT_INDEX["KneeLeft"], 2] + SR4000.cy for j in recording.joints
    ]
    height = int(min(knee_rows))
    camera = dataclasses.replace(SR4000, height=height)
    cut = Recording(
        depth=np.ascontiguousarray(recording.depth[:, :height]),
        timestamps=recording.timestamps,
        intrinsics=camera,
        background=np.ascontiguousarray(recording.background[:height]),
        joints=recording.joints,
        meta=recording.meta,
    )
    path = cut.save(tmp_path / "cut.npz")
    out = tmp_path / "cut.json"
    assert run_track([str(path), "--out", str(out), "--data", str(data_dir)]) == 0
    frames = json.loads(out.read_text())["frames"]
    assert all(f["has_person"] for f in frames)
    for f in frames:
        assert np.isfinite(np.array(f["joints"], dtype=float)).all()
        extrema = np.array(f["extrema20"], dtype=float)
        rows = SR4000.fy * -extrema[:, 1] / extrema[:, 2] + SR4000.cy
        assert rows.max() < height - 2, "an extremum on the image's bottom edge"
    upper = [JOINT_INDEX[n] for n in ("HipCenter", "Spine", "ShoulderCenter", "Head", "ShoulderLeft", "ShoulderRight")]
    errors = np.array([f["joint_error_mm"] for f in frames], dtype=float)[:, upper]
    assert np.nanmean(errors) < 80.0  # measured: 33 mm
    # The unseen legs are left alone rather than pulled up into view (localopt.cut_edges):
    # all 20 joints 118 mm (158 mm when vertices below the image still sought the cloud).
    every = np.array([f["joint_error_mm"] for f in frames], dtype=float)
    assert np.nanmean(every) < 140.0


def test_track_errors_are_clear(tmp_path, data_dir):
    with pytest.raises(CommandError, match="missing.npz"):
        run_track([str(tmp_path / "missing.npz"), "--out", str(tmp_path / "r.json"), "--data", str(data_dir)])
    broken = tmp_path / "broken.npz"
    broken.write_bytes(b"not a recording")
    with pytest.raises(CommandError):
        run_track([str(broken), "--out", str(tmp_path / "r.json"), "--data", str(data_dir)])
    with pytest.raises(SystemExit):
        run_track([str(broken), "--mode", "nosuchmode", "--out", str(tmp_path / "r.json")])


def test_track_follows_several_people_as_the_services_do(data_dir, tmp_path, capsys):
    """`depthpose simulate --add-actor` then `depthpose track --max-people 2`: each frame names its
    people, each tracked person's pose, and each true person's error against the one matched."""
    from depthpose.cli import main

    rec = tmp_path / "two.npz"
    argv = ["--data", str(data_dir), "simulate", "--motion", "02_05", "--frames", "8", "--lateral", "0.5"]
    argv += ["--add-actor", "motion=02_01,actor=base,distance=3.6,lateral=-0.5", "--out", str(rec)]
    assert main(argv) == 0
    out = tmp_path / "two.json"
    assert main(["--data", str(data_dir), "track", str(rec), "--max-people", "2", "--out", str(out)]) == 0
    frames = json.loads(out.read_text())["frames"]
    assert len(frames) == 8
    for frame in frames:
        assert sorted(p["state"] for p in frame["people"]) == ["tracked", "tracked"]
        assert sorted(frame["poses"]) == ["1", "2"] and frame["person"] == 1  # the nearer, first seen
        assert frame["joints"] == frame["poses"]["1"]["joints"]  # the frame's own fields: the nearest's
        assert [t["id"] for t in frame["true_people"]] == [1, 2]  # the first actor (3.2 m) is the nearer
        assert all(t["mean_joint_error_mm"] < 250 for t in frame["true_people"])
    assert [e["kind"] for e in frames[0]["events"]] == ["appeared", "appeared", "tracked", "tracked"]
    assert main(["--data", str(data_dir), "track", str(rec), "--max-people", "9", "--out", str(out)]) == 1
    assert "--max-people must be 1-6, got 9" in capsys.readouterr().err
    assert (
        main(["--data", str(data_dir), "track", str(rec), "--max-people", "2", "--person", "0", "--out", str(out)]) == 1
    )
    assert "give --person or --max-people, not both" in capsys.readouterr().err
