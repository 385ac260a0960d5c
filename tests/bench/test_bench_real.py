"""``depthpose bench real``: the tracker on real Kinect v1 depth against the Kinect SDK's skeleton."""

from __future__ import annotations

import json

import numpy as np
import pytest

from depthpose.bench import real
from depthpose.camera import Intrinsics
from depthpose.cli import main
from depthpose.datasets import utd_mhad
from depthpose.skeleton import JOINT_INDEX, JOINT_NAMES, N_JOINTS


def run(sequence, subject, offset=(0.0, 0.0, 0.0), frames=10) -> real.SequenceRun:
    """A fake run: the reference a standing skeleton, the estimate it shifted by ``offset`` in
    the torso's frame (left, up, forward)."""
    rng = np.random.default_rng(subject)
    height = {
        "HipCenter": 0.0,
        "Spine": 0.2,
        "ShoulderCenter": 0.5,
        "Head": 0.7,
        "Shoulder": 0.45,
        "Elbow": 0.2,
        "Wrist": 0.0,
        "Hand": -0.1,
        "Hip": -0.05,
        "Knee": -0.45,
        "Ankle": -0.85,
        "Foot": -0.9,
    }
    reference = np.zeros((frames, N_JOINTS, 3))
    for name, j in JOINT_INDEX.items():
        side = -0.2 if name.endswith("Left") else 0.2 if name.endswith("Right") else 0.0
        reference[:, j] = [side, height[name.removesuffix("Left").removesuffix("Right")], 3.0]
    reference += rng.normal(scale=0.001, size=reference.shape)
    # Facing the camera: the body's left at -X, up +Y, forward -Z.
    estimated = reference - np.array([-offset[0], offset[1], -offset[2]])
    seq = utd_mhad.Sequence(action=sequence, subject=subject, trial=1, depth_path=None, skeleton_path=None)
    return real.SequenceRun(
        sequence=seq,
        mode="hybrid",
        estimated=estimated,
        reference=reference,
        ms_per_frame=np.full(frames, 5.0),
        global_rotations=np.tile(np.eye(3), (frames, N_JOINTS, 1, 1)),
    )


def test_offsets_come_from_the_other_subject_in_the_torso_frame():
    runs = [run(1, 1, (0.0, 0.1, 0.0)), run(2, 1, (0.0, 0.1, 0.0)), run(1, 2, (0.0, 0.1, 0.0))]
    offsets = real.cross_subject_offsets(runs)
    np.testing.assert_allclose(offsets[1][:, 1], 0.1, atol=0.005)  # subject 1's from subject 2's frames
    np.testing.assert_allclose(offsets[2][:, 1], 0.1, atol=0.005)
    corrected = real.corrected_distances(runs[0], offsets[1])
    assert np.nanmean(runs[0].raw) == pytest.approx(0.1, abs=0.005) and np.nanmean(corrected) < 0.01
    # Only one subject: no correction (nothing to estimate it on but the frames themselves).
    assert not real.cross_subject_offsets(runs[:2])[1].any()


def test_own_subject_offsets_leave_the_corrected_sequence_out():
    # Subject 1 is 10 cm low in sequences 1 and 2 but 30 cm low in sequence 3; subject 2 is 5 cm low.
    runs = [
        run(1, 1, (0.0, 0.1, 0.0)),
        run(2, 1, (0.0, 0.1, 0.0)),
        run(3, 1, (0.0, 0.3, 0.0)),
        run(1, 2, (0.0, 0.05, 0.0)),
    ]
    offsets = real.same_subject_offsets(runs)
    np.testing.assert_allclose(offsets[0][:, 1], 0.2, atol=0.005)  # sequences 2 and 3: (0.1 + 0.3) / 2
    np.testing.assert_allclose(offsets[2][:, 1], 0.1, atol=0.005)  # sequence 3 corrected by 1 and 2 only
    assert not offsets[3].any()  # subject 2 has no other sequence
    own = real.summarise(runs)["by_mode"]["hybrid"]["by_subject"]["1"]
    # Sequences 1, 2 left 10 cm off each, sequence 3 20 cm: mean 133 mm (the frames' own mean would give 0).
    assert own["corrected_own_mm"] == pytest.approx(1000 * (0.1 + 0.1 + 0.2) / 3, abs=3)


def test_implausible_reference_frames_are_flagged():
    r = run(1, 1)
    r.reference[3, JOINT_INDEX["HandLeft"]] += [0.0, -1.0, 0.0]  # a 1 m long hand
    flagged = real.implausible_reference([r])[r.sequence.name]
    assert flagged.tolist() == [k == 3 for k in range(10)]


def test_summary_and_markdown_name_the_reference():
    runs = [run(a, s, (0.02, 0.05, 0.0)) for a in (1, 5) for s in (1, 2)]
    results = real.summarise(runs)
    overall = results["by_mode"]["hybrid"]["overall"]
    assert overall["raw_mm"] == pytest.approx(1000 * np.hypot(0.02, 0.05), abs=3)
    assert overall["corrected_mm"] < 5 and overall["frames_per_second"] == 200.0
    assert set(results["by_mode"]["hybrid"]["by_action"]) == {"1", "5"}
    text = real.markdown(results)
    assert "not ground truth" in text and "swipe left" in text and "per joint" in text.lower()
    json.dumps(results, allow_nan=False)


@pytest.fixture(scope="module")
def quick_run(data_dir, tmp_path_factory):
    if not (data_dir / "utd-mhad").is_dir():
        pytest.fail("the utd-mhad data is missing (depthpose data check names it)")
    out = tmp_path_factory.mktemp("real")
    assert main(["bench", "real", "--quick", "--out", str(out)]) == 0
    return out, json.loads((out / "results.json").read_text())


def test_bench_real_quick_meets_its_limits(quick_run):
    """The quick variant (12 sequences of 6 actions, both subjects): limits with ~20 % margin
    over the figures measured on this machine on 2026-12-18 (hybrid 81 mm raw, 85 corrected,
    hands and wrists 172; the paper's method: ~140 mm raw); the
    hybrid the best of the three modes."""
    out, doc = quick_run
    utd = doc["utd_mhad"]
    assert utd["sequences"] == 2 * len(real.QUICK_ACTIONS)
    by_mode = {m: utd["by_mode"][m]["overall"] for m in utd["modes"]}
    hybrid = by_mode["hybrid"]
    assert hybrid["raw_mm"] < 100 and hybrid["corrected_mm"] < 105 and hybrid["hands_raw_mm"] < 210
    assert hybrid["raw_mm"] < min(by_mode["local"]["raw_mm"], by_mode["db"]["raw_mm"])
    assert all(set(o["per_joint_raw_mm"]) == set(JOINT_NAMES) for o in by_mode.values())
    skeltrack = doc["skeltrack"]
    # 9 measured 2026-12-22 (10 before nearest_surface saw nothing beyond the image).
    assert skeltrack["n_frames"] == 12 and skeltrack["frames_all_on_person"] >= 9
    for name in ("results.md", "real_bars.png", "skeltrack.png"):
        assert (out / name).stat().st_size > 1000


def test_on_person_tells_a_joint_on_the_surface_hidden_behind_a_nearer_part_and_off():
    # A torso 1.30 m away (columns 20-59) with a fist held at 0.77 m in front of it (40-47).
    intrinsics = Intrinsics(fx=100.0, fy=100.0, cx=40.0, cy=40.0, width=80, height=80)
    depth = np.zeros((80, 80), np.float32)
    depth[10:70, 20:60] = 1.30
    depth[40:48, 40:48] = 0.77

    def at(u, v, z):
        return [(intrinsics.cx - u) / intrinsics.fx * z, (intrinsics.cy - v) / intrinsics.fy * z, z]

    joints = np.array(
        [
            at(30, 30, 1.40),  # inside the torso
            at(44, 44, 0.85),  # inside the fist
            at(44, 44, 1.17),  # the elbow behind the fist, in front of the torso around it
            at(44, 44, 1.70),  # behind the fist and behind the torso: off
            at(30, 30, 1.00),  # 30 cm in front of the torso, in free space: off
            at(70, 30, 1.30),  # beside the body: off
            at(30, 30, 1.60),  # 30 cm behind the torso's surface: off
        ]
        + [at(30, 30, 1.40)] * (N_JOINTS - 7)
    )
    verdict = real.on_person(joints, depth, intrinsics)
    assert list(verdict[:7]) == [
        real.ON_SURFACE,
        real.ON_SURFACE,
        real.HIDDEN,
        real.OFF_PERSON,
        real.OFF_PERSON,
        real.OFF_PERSON,
        real.OFF_PERSON,
    ]
    assert (real.on_person(np.full((N_JOINTS, 3), np.nan), depth, intrinsics) == real.OFF_PERSON).all()


def test_still_frames_tracked_from_scratch_have_head_and_hands_on_the_person(data_dir):
    """Skeltrack frames 4 and 6, each tracked from scratch: with the paper's single pass the
    database pose's fit once left the head (frame 4) or a hand (frame 6) beside the person, and
    the second pass (the local fit from the first result, and the vote) put them on it. Since
    the local fit lost its in-front push and the arm choice's free-space test its 2 px of slack
    (2026-12-18, night), one pass puts them there as well (10 of 12 frames with head, shoulders,
    elbows and hands on the person for 1, 2 and 3 passes alike); the default must keep them."""
    from depthpose.body import load_body_model
    from depthpose.datasets.skeltrack import read_skeltrack
    from depthpose.tracker.database_build import load_or_build_default_database
    from depthpose.tracker.tracker import Tracker

    recording = read_skeltrack(data_dir / "skeltrack-kinect")
    body = load_body_model(data_dir)
    database = load_or_build_default_database(body, data_dir=data_dir)
    params = real.skeltrack_params(recording)
    tracker = Tracker(body, database, params=params)
    off = {}
    for k in (4, 6):
        tracker.reset()
        estimate = tracker.track(recording.depth[k], recording.intrinsics)
        prepared = real.prepare_frame(recording.depth[k], recording.intrinsics, params=params.prep)
        verdict = real.on_person(estimate.joints, prepared.depth_m, prepared.intrinsics)
        off[k] = [n for n in real.SKELTRACK_JOINTS if verdict[JOINT_INDEX[n]] == real.OFF_PERSON]
    assert off == {4: [], 6: []}, off
