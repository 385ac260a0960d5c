"""`depthpose import utd-mhad`: real Kinect v1 sequences with the Kinect SDK skeleton as recordings."""

from __future__ import annotations

import argparse
import shutil

import numpy as np
import pytest
import scipy.io

from depthpose.cli import CommandError
from depthpose.commands import importer
from depthpose.datasets import utd_mhad
from depthpose.recording import Recording, RecordingError
from depthpose.skeleton import JOINT_INDEX, JOINT_NAMES


def run_import(argv: list[str]) -> int:
    parser = argparse.ArgumentParser()
    importer.register(parser.add_subparsers(dest="command"))
    args = parser.parse_args(["import", "utd-mhad", *argv])
    return args.func(args)


@pytest.fixture(scope="module")
def utd_dir(data_dir):
    path = data_dir / "utd-mhad"
    if not path.is_dir():
        pytest.fail(f"{path} is missing: `depthpose data check` names the utd-mhad group")
    return path


@pytest.fixture(scope="module")
def throw(utd_dir):
    """Action 5 (throw), subject 1, trial 1, read through the importer."""
    return utd_mhad.read_sequence(utd_mhad.sequence_of(utd_dir / "Depth" / "a5_s1_t1_depth.mat"))


def on_body_share(rec: Recording) -> float:
    """Share of the known, in-image joints that project onto a pixel with a reading."""
    known = np.isfinite(rec.joints).all(axis=-1)
    uv = np.rint(np.nan_to_num(rec.intrinsics.project(rec.joints), nan=-1.0)).astype(int)
    t = np.broadcast_to(np.arange(len(rec))[:, None], uv.shape[:2])
    inside = (
        known
        & (uv[..., 0] >= 0)
        & (uv[..., 0] < rec.intrinsics.width)
        & (uv[..., 1] >= 0)
        & (uv[..., 1] < rec.intrinsics.height)
    )
    return float(np.mean(rec.depth[t[inside], uv[..., 1][inside], uv[..., 0][inside]] > 0))


def test_joints_land_on_the_body_after_the_flip(throw):
    assert throw.depth.shape == (68, 240, 320) and throw.depth.dtype == np.uint16
    assert on_body_share(throw) >= 0.90
    # Without the flip the same joints miss the body: the test can tell the two apart.
    mirrored = Recording(
        depth=throw.depth[:, :, ::-1].copy(),
        timestamps=throw.timestamps,
        intrinsics=throw.intrinsics,
        joints=throw.joints,
        meta=throw.meta,
    )
    assert on_body_share(mirrored) < 0.6


def test_joint_order_and_sides(throw):
    j = throw.joints[2]
    assert j[JOINT_INDEX["Head"], 1] > j[JOINT_INDEX["ShoulderCenter"], 1] > j[JOINT_INDEX["Spine"], 1]
    assert j[JOINT_INDEX["Spine"], 1] > j[JOINT_INDEX["HipCenter"], 1] > j[JOINT_INDEX["KneeLeft"], 1]
    # Facing the camera, the person's left is on the camera's right: -X in the camera frame.
    for part in ("Shoulder", "Hip", "Knee"):
        assert j[JOINT_INDEX[f"{part}Left"], 0] < j[JOINT_INDEX[f"{part}Right"], 0]
    # Row k of the file is FILE_JOINTS[k]: the first four reversed against JOINT_NAMES.
    assert utd_mhad.FILE_JOINTS[:4] == tuple(reversed(JOINT_NAMES[:4]))
    assert set(utd_mhad.FILE_JOINTS) == set(JOINT_NAMES)


def test_intrinsics_timestamps_and_meta(throw):
    c = throw.intrinsics
    assert (c.fx, c.fy, c.cx, c.cy, c.width, c.height) == (285.63, 285.63, 159.0, 120.0, 320, 240)
    np.testing.assert_allclose(np.diff(throw.timestamps), 1 / 30)
    assert throw.meta["joints"]["kind"] == "reference" and "not ground truth" in throw.meta["joints"]["note"]
    assert throw.meta["action_name"] == "throw" and throw.meta["subject"] == 1
    assert throw.background is None


def test_command_writes_one_recording_or_a_directory(utd_dir, tmp_path, capsys):
    out = tmp_path / "throw.npz"
    assert run_import([str(utd_dir / "Depth" / "a5_s1_t1_depth.mat"), "--out", str(out)]) == 0
    rec = Recording.load(out)
    assert len(rec) == 68 and rec.meta["sequence"] == "a5_s1_t1"
    assert run_import([str(utd_dir), "--action", "5", "--subject", "2", "--out", str(tmp_path / "many")]) == 0
    written = sorted(p.name for p in (tmp_path / "many").iterdir())
    assert written == [f"a5_s2_t{t}.npz" for t in (1, 2, 3, 4)]
    with pytest.raises(CommandError, match="give --out a directory"):
        run_import([str(utd_dir), "--action", "5", "--out", str(tmp_path / "one.npz")])
    assert "wrote" in capsys.readouterr().out


def test_skeleton_given_after_its_depth_file(utd_dir, tmp_path):
    depth = tmp_path / "a5_s1_t1_depth.mat"
    shutil.copy(utd_dir / "Depth" / depth.name, depth)
    skeleton = tmp_path / "elsewhere_skeleton.mat"
    shutil.copy(utd_dir / "Skeleton" / "a5_s1_t1_skeleton.mat", skeleton)
    (sequence,) = utd_mhad.find_sequences([depth, skeleton])
    assert sequence.skeleton_path == skeleton


def test_missing_skeleton_is_a_clear_error(utd_dir, tmp_path):
    depth = tmp_path / "a5_s1_t1_depth.mat"
    shutil.copy(utd_dir / "Depth" / depth.name, depth)
    with pytest.raises(RecordingError, match="no skeleton file beside it"):
        utd_mhad.sequence_of(depth)
    with pytest.raises(CommandError, match="no skeleton file"):
        run_import([str(depth), "--out", str(tmp_path / "x.npz")])


def test_mismatched_frame_counts_are_refused(tmp_path):
    depth = tmp_path / "a1_s1_t1_depth.mat"
    skeleton = tmp_path / "a1_s1_t1_skeleton.mat"
    scipy.io.savemat(depth, {"d_depth": np.full((240, 320, 5), 2000, dtype=np.uint16)})
    scipy.io.savemat(skeleton, {"d_skel": np.ones((20, 3, 4))})
    with pytest.raises(RecordingError, match="5 depth frames but 4 skeleton frames"):
        utd_mhad.read_sequence(utd_mhad.sequence_of(depth))


def test_frame_count_from_the_skeleton_alone(throw, utd_dir, tmp_path):
    assert utd_mhad.frame_count(utd_mhad.sequence_of(utd_dir / "Depth" / "a5_s1_t1_depth.mat")) == len(throw)
    depth = tmp_path / "a1_s1_t1_depth.mat"
    depth.write_text("never read")
    skeleton = tmp_path / "a1_s1_t1_skeleton.mat"
    scipy.io.savemat(skeleton, {"d_skel": np.ones((20, 3, 7))})
    assert utd_mhad.frame_count(utd_mhad.sequence_of(depth)) == 7
    scipy.io.savemat(skeleton, {"d_skel": np.ones((19, 3, 7))})
    with pytest.raises(RecordingError, match=r"d_skel must be \(20, 3, T\), got \(19, 3, 7\)"):
        utd_mhad.frame_count(utd_mhad.sequence_of(depth))


def test_not_a_mat_file_and_a_wrong_variable(tmp_path):
    depth = tmp_path / "a1_s1_t1_depth.mat"
    depth.write_text("this is not MATLAB")
    scipy.io.savemat(tmp_path / "a1_s1_t1_skeleton.mat", {"d_skel": np.ones((20, 3, 4))})
    with pytest.raises(RecordingError, match="not a readable MATLAB file"):
        utd_mhad.read_sequence(utd_mhad.sequence_of(depth))
    scipy.io.savemat(depth, {"something": np.ones(3)})
    with pytest.raises(RecordingError, match="no variable 'd_depth' \\(has something\\)"):
        utd_mhad.read_sequence(utd_mhad.sequence_of(depth))
    with pytest.raises(RecordingError, match="not a UTD-MHAD depth file"):
        utd_mhad.sequence_of(tmp_path / "a1_s1_t1_skeleton.mat")


def test_untracked_skeleton_frames_become_unknown(tmp_path):
    depth = tmp_path / "a2_s3_t1_depth.mat"
    skel = np.ones((20, 3, 3))
    skel[:, :, 1] = 0.0  # the SDK lost the person in frame 1
    scipy.io.savemat(depth, {"d_depth": np.full((240, 320, 3), 2000, dtype=np.uint16)})
    scipy.io.savemat(tmp_path / "a2_s3_t1_skeleton.mat", {"d_skel": skel})
    rec = utd_mhad.read_sequence(utd_mhad.sequence_of(depth), skeleton_lead_frames=0)
    assert np.isnan(rec.joints[1]).all() and np.isfinite(rec.joints[[0, 2]]).all()
    assert rec.meta["action_name"] == "swipe right" and rec.meta["subject"] == 3


def test_the_skeleton_is_interpolated_to_the_depths_instants(tmp_path):
    depth = tmp_path / "a2_s3_t1_depth.mat"
    skel = np.ones((20, 3, 5))
    skel[:, 0, :] = np.arange(5.0)  # x = the file's frame number
    skel[3, :, 3] = 0.0  # HipCenter untracked in the file's frame 3
    scipy.io.savemat(depth, {"d_depth": np.full((240, 320, 5), 2000, dtype=np.uint16)})
    scipy.io.savemat(tmp_path / "a2_s3_t1_skeleton.mat", {"d_skel": skel})
    rec = utd_mhad.read_sequence(utd_mhad.sequence_of(depth))
    head = rec.joints[:, JOINT_INDEX["Head"], 0]
    # Depth frame t holds the file's skeleton at t - 1.5; before the file's first frame: unknown.
    np.testing.assert_allclose(head, [np.nan, np.nan, 0.5, 1.5, 2.5])
    hip = rec.joints[:, JOINT_INDEX["HipCenter"], 0]
    assert np.isfinite(hip).tolist() == [False, False, True, True, False]  # an unknown neighbour spoils the blend
    assert "t - 1.5" in rec.meta["joints"]["aligned"]
    whole = utd_mhad.read_sequence(utd_mhad.sequence_of(depth), skeleton_lead_frames=-1)
    np.testing.assert_allclose(whole.joints[:, JOINT_INDEX["Head"], 0], [1, 2, 3, 4, np.nan])
    with pytest.raises(ValueError, match="within"):
        utd_mhad.read_sequence(utd_mhad.sequence_of(depth), skeleton_lead_frames=np.nan)


def test_the_measured_lead_of_the_skeleton(utd_dir):
    """The depth alone says the files' skeleton runs 1.5 frames ahead: the SDK's arm joints are
    nearest the depth surface there (swipes, throw, draw x: fast arms)."""
    leads = np.arange(0.0, 3.01, 0.5)
    names = ("a1_s1_t1", "a5_s2_t2", "a8_s1_t3", "a2_s2_t1")
    curves = np.array(
        [
            utd_mhad.surface_distance_by_lead(utd_mhad.sequence_of(utd_dir / "Depth" / f"{n}_depth.mat"), leads)
            for n in names
        ]
    )
    pooled = curves.mean(axis=0)
    assert 1.0 <= leads[np.argmin(pooled)] <= 2.0
    at = dict(zip(leads, pooled))
    assert at[utd_mhad.SKELETON_LEAD_FRAMES] < 0.8 * at[0.0]
    assert (curves[:, leads == 1.5][:, 0] < curves[:, 0]).all()


def test_a_bad_skeleton_lead_is_one_line(utd_dir, tmp_path):
    with pytest.raises(CommandError, match="--skeleton-lead must be within"):
        run_import(
            [str(utd_dir / "Depth" / "a5_s1_t1_depth.mat"), "--skeleton-lead", "inf", "--out", str(tmp_path / "x.npz")]
        )
