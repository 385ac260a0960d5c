"""BVH takes of tracked results (`depthpose export bvh`), read back by an independent reader.

The round trip reads the BVH with the `bvh` package (PyPI; a parser only) and does the forward
kinematics here with scipy's Euler angles, so nothing of depthpose reads its own output.
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

import numpy as np
import pytest

from bvh_harness import bvh_joint_positions
from depthpose.cli import CommandError
from depthpose.commands import export, track
from depthpose.orientations import Orientations, rotate
from depthpose.skeleton import JOINT_NAMES, PARENTS

#: The take's joints lie this close to the result's (metres): the issue's target.
ROUND_TRIP_M = 0.005


def run(module, argv: list[str]) -> int:
    parser = argparse.ArgumentParser()
    module.register(parser.add_subparsers(dest="command"))
    args = parser.parse_args(argv)
    return args.func(args)


@pytest.fixture(scope="module")
def result(data_dir, tmp_path_factory):
    """One second of the boxing clip 02_05 on the SR4000, tracked by `depthpose track`."""
    from depthpose.body import load_body_model
    from depthpose.camera import SR4000
    from depthpose.motion.files import load_motion
    from depthpose.sim.sensor import sensor_preset
    from depthpose.sim.simulate import simulate_clip

    folder = tmp_path_factory.mktemp("takes")
    body = load_body_model(data_dir)
    motion = load_motion("02_05", body.rest_joints, data_dir=data_dir, fps=30).slice_time(0.0, 1.0)
    recording = simulate_clip(motion, body, SR4000, sensor_preset("sr4000"), seed=5)
    path = recording.save(folder / "boxing.npz")
    out = folder / "boxing.json"
    assert run(track, ["track", str(path), "--out", str(out), "--data", str(data_dir)]) == 0
    return out


def test_track_results_carry_orientations_that_give_their_joints(result):
    """Forward kinematics of the written orientations with the person's bone lengths gives the
    written joints (< 1 mm; the file rounds to 1e-9), and every quaternion is unit."""
    document = json.loads(result.read_text())
    assert document["format"] == 2
    worst = 0.0
    for frame in document["frames"]:
        assert frame["has_person"]
        o = Orientations.from_dict(frame["orientations"])
        for name in ("absolute", "hierarchical"):
            assert np.abs(np.linalg.norm(frame["orientations"][name], axis=1) - 1).max() < 1e-8
        worst = max(worst, float(np.abs(o.joints() - np.array(frame["joints"])).max()))
    assert worst < 1e-3
    # The person's bones, not the tracking model's: personalisation changed some.
    first, last = (np.array(document["frames"][k]["orientations"]["bone_lengths"]) for k in (0, -1))
    assert np.abs(last - first).max() > 1e-4


def test_a_bvh_take_reads_back_to_the_result_within_5_mm(result, tmp_path, capsys):
    out = tmp_path / "take.bvh"
    assert run(export, ["export", "bvh", str(result), "--out", str(out)]) == 0
    assert f"wrote {out}: 30 frames at 30 fps" in capsys.readouterr().out
    text = out.read_text()
    positions, frame_time, mocap = bvh_joint_positions(text)
    assert frame_time == pytest.approx(1 / 30, rel=1e-6) and mocap.nframes == 30
    assert set(JOINT_NAMES) <= set(positions) and len(positions) == 26
    assert mocap.joint_channels("HipCenter") == [
        "Xposition",
        "Yposition",
        "Zposition",
        "Zrotation",
        "Xrotation",
        "Yrotation",
    ]
    assert mocap.joint_channels("ElbowLeft") == ["Zrotation", "Xrotation", "Yrotation"]
    document = json.loads(result.read_text())
    orientations = [Orientations.from_dict(f["orientations"]) for f in document["frames"]]
    lengths = orientations[-1].bone_lengths  # the take's skeleton: the settled shape
    # The person's bone offsets in the HIERARCHY (centimetres): each bone's length.
    for j in range(1, 20):
        offset = np.array(mocap.joint_offset(JOINT_NAMES[j]), dtype=float)
        assert np.linalg.norm(offset) * 0.01 == pytest.approx(lengths[j], abs=1e-8)
    bvh = np.stack([positions[n] for n in JOINT_NAMES], axis=1)  # (T, 20, 3)
    # 1. The take is the result's orientations with the take's bones, exactly (to the digits written).
    same_bones = [
        Orientations(o.root_position, o.absolute, o.hierarchical, lengths, o.joint_offsets).pivots()
        for o in orientations
    ]
    lossless = np.abs(bvh - np.stack(same_bones)).max()
    assert lossless < 1e-5
    # 2. The result's own joints: the take's joints plus the Kinect SDK's offsets.  Within 5 mm on
    # every frame tracked with the person's settled bones (the take's skeleton).  While the tracker
    # still learns the person's shape (the first frames) its bones differ from the settled ones,
    # and a rigid skeleton cannot follow: there a joint is off by at most the change of the bones
    # between it and the root.
    joints = np.array([f["joints"] for f in document["frames"]])
    offsets = np.stack([rotate(o.absolute, o.joint_offsets) for o in orientations])
    error = np.linalg.norm(bvh + offsets - joints, axis=2)  # (T, 20)
    settled = np.array([np.abs(o.bone_lengths - lengths).max() < 1e-9 for o in orientations])
    change = np.stack([_chain_sum(np.abs(o.bone_lengths - lengths)) for o in orientations])
    print(
        f"BVH round trip: {settled.sum()} of {len(settled)} frames on the settled bones, max "
        f"{1000 * error[settled].max():.3f} mm there; learning frames max {1000 * error.max():.1f} mm "
        f"(bone change {1000 * change.max():.1f} mm); lossless part {lossless:.1e} m"
    )
    assert settled[-1]
    assert error[settled].max() < ROUND_TRIP_M
    assert (error <= change + 1e-5).all()
    # Our own reader (depthpose.motion.bvh) reads the file to the same joints.
    from depthpose.motion.bvh import load_bvh

    motion = load_bvh(out)
    assert motion.fps == pytest.approx(30.0) and motion.bone_names[0] == "HipCenter"
    heads = motion.heads[:, [motion.bone_names.index(n) for n in JOINT_NAMES]]
    np.testing.assert_allclose(heads, bvh, atol=1e-6)


def test_a_take_with_per_frame_bones_reads_back_within_5_mm_on_every_frame(result, tmp_path, capsys):
    """``--per-frame-bones``: every joint's position channels hold the bones of its frame, so the
    take gives the result's joints on every frame, the learning ones too."""
    out = tmp_path / "take.bvh"
    assert run(export, ["export", "bvh", str(result), "--out", str(out), "--per-frame-bones"]) == 0
    positions, _, mocap = bvh_joint_positions(out.read_text())
    assert mocap.joint_channels("ElbowLeft")[:3] == ["Xposition", "Yposition", "Zposition"]
    assert mocap.joint_channels("HipCenterToSpine") == ["Zrotation", "Xrotation", "Yrotation"]  # no bone of its own
    document = json.loads(result.read_text())
    orientations = [Orientations.from_dict(f["orientations"]) for f in document["frames"]]
    bvh = np.stack([positions[n] for n in JOINT_NAMES], axis=1)
    offsets = np.stack([rotate(o.absolute, o.joint_offsets) for o in orientations])
    error = np.linalg.norm(bvh + offsets - np.array([f["joints"] for f in document["frames"]]), axis=2)
    print(f"BVH round trip with per-frame bones: max {1000 * error.max():.4f} mm over {len(error)} frames")
    assert error.max() < ROUND_TRIP_M


def _chain_sum(values: np.ndarray) -> np.ndarray:
    """(20,) per joint the sum of ``values`` over the joints from it up to the root."""
    out = np.array(values, dtype=np.float64)
    for j in range(1, len(out)):
        out[j] += out[PARENTS[j]]
    return out


def test_export_errors_are_one_line(result, tmp_path):
    out = tmp_path / "take.bvh"
    with pytest.raises(CommandError, match=r"missing\.json: no such file"):
        run(export, ["export", "bvh", str(tmp_path / "missing.json"), "--out", str(out)])
    document = json.loads(result.read_text())
    empty = tmp_path / "empty.json"
    for frame in document["frames"]:
        frame.update(has_person=False, orientations=None)
    empty.write_text(json.dumps(document))
    with pytest.raises(CommandError, match="no poses to export: no frame has a person"):
        run(export, ["export", "bvh", str(empty), "--out", str(out)])
    old = tmp_path / "old.json"
    document = json.loads(result.read_text())
    for frame in document["frames"]:
        del frame["orientations"]
    old.write_text(json.dumps(document))
    with pytest.raises(CommandError, match="no frame has orientations .*track it again"):
        run(export, ["export", "bvh", str(old), "--out", str(out)])
    (tmp_path / "text.json").write_text("not json")
    with pytest.raises(CommandError, match="not a depthpose track result"):
        run(export, ["export", "bvh", str(tmp_path / "text.json"), "--out", str(out)])
    with pytest.raises(CommandError, match="--out .*nowhere.* does not exist") as caught:
        run(export, ["export", "bvh", str(result), "--out", str(tmp_path / "nowhere" / "take.bvh")])
    assert caught.value.code == 2
    # A directory this process cannot write in (root ignores permission bits: /sys).
    locked = Path("/sys") if os.geteuid() == 0 else tmp_path / "locked"
    locked.mkdir(mode=0o500, exist_ok=True)
    with pytest.raises(CommandError, match="cannot write there") as caught:
        run(export, ["export", "bvh", str(result), "--out", str(locked / "take.bvh")])
    assert caught.value.code == 2
    assert not out.exists()
