"""Takes from pose messages (depthpose.takes.TakeRecorder): one per person, frames by seq, the
capture rate, held frames, file names per person; the BVH text read back by the `bvh` package."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from bvh_harness import bvh_joint_positions
from depthpose.messages import NO_PERSON, PersonInView, PoseMessage
from depthpose.orientations import Orientations
from depthpose.skeleton import JOINT_NAMES, N_JOINTS
from depthpose.takes import NODES, Take, TakeError, TakeRecorder, bvh_text, euler_zxy, take_paths

T0 = 1_700_000_000_000_000_000


def orientations(x: float) -> Orientations:
    """A pose standing at X = ``x`` with every bone along the camera's +Y, 0.25 m long."""
    return Orientations(
        root_position=np.array([x, 0.0, 2.5]),
        absolute=np.tile([1.0, 0, 0, 0], (N_JOINTS, 1)),
        hierarchical=np.tile([1.0, 0, 0, 0], (N_JOINTS, 1)),
        bone_lengths=np.r_[0.0, np.full(N_JOINTS - 1, 0.25)],
        joint_offsets=np.zeros((N_JOINTS, 3)),
    )


def message(
    camera: str, seq: int, *, stream: int = 1, person: bool = True, fps: float = 30.0, who: int = 1, tracked=(1,)
) -> PoseMessage:
    o = orientations(0.01 * seq) if person else None
    t = T0 + round(seq * 1e9 / fps)
    return PoseMessage(
        camera=camera,
        stream=stream,
        seq=seq,
        t_capture_ns=t,
        t_pose_ns=t + 20_000_000,
        latency_ms=20.0,
        has_person=person,
        joints=o.joints() if o is not None else np.full((N_JOINTS, 3), np.nan),
        states=("tracked" if person else "not_tracked",) * N_JOINTS,
        winner="local" if person else "none",
        local_only=False,
        carried=person,
        pose=None,
        view_angle=0.0 if person else math.nan,
        extrema=np.zeros((0, 3)),
        orientations=o,
        person=who if person else NO_PERSON,
        people=tuple(PersonInView(k, "tracked", (0.0, 0.0, 3.0)) for k in tracked) if person else (),
    )


def test_one_take_per_camera_frames_by_seq_at_the_capture_rate():
    recorder = TakeRecorder()
    for seq in (0, 1, 2, 4, 5):  # 3 dropped on the way
        recorder.add(message("cam0", seq))
    recorder.add(message("cam0", 6, person=False))  # the person stepped out
    for seq in range(3):
        recorder.add(message("cam1", seq, fps=15.0))
    recorder.add(message("cam1", 0, stream=2, fps=15.0))  # capture restarted: the take goes on
    cam0, cam1 = recorder.takes()
    assert (cam0.person, len(cam0.frames), cam0.held, cam0.fps) == ("cam0", 7, 2, pytest.approx(30.0))
    assert cam0.frames[3] is None and cam0.filled()[3] is cam0.frames[2]  # held
    assert (cam1.person, len(cam1.frames), cam1.fps) == ("cam1", 4, pytest.approx(15.0))
    assert take_paths("out/take.bvh", ["cam0", "cam1"]) == {
        "cam0": Path("out/take-cam0.bvh"),
        "cam1": Path("out/take-cam1.bvh"),
    }
    assert take_paths("take.bvh", ["cam0"]) == {"cam0": Path("take.bvh")}
    # A camera whose person never showed has no take; a take needs a pose.
    only_empty = TakeRecorder()
    only_empty.add(message("cam2", 0, person=False))
    assert only_empty.takes() == [] and only_empty.persons == ["cam2"]
    with pytest.raises(TakeError, match="no pose of cam2"):
        Take("cam2", 30.0, (None,))


def test_two_people_of_one_camera_are_two_takes():
    recorder = TakeRecorder()
    for seq in range(4):
        recorder.add(message("cam0", seq, who=3, tracked=(3, 5)))
        if seq != 1:  # person 5's pose of frame 1 lost on the way
            recorder.add(message("cam0", seq, who=5, tracked=(3, 5)))
    recorder.add(message("cam0", 4, person=False))  # both stepped out
    first, second = recorder.takes()
    assert (first.person, len(first.frames), first.held) == ("cam0", 5, 1)  # the first person keeps the name
    assert (second.person, len(second.frames), second.held) == ("cam0-5", 5, 2)
    assert second.frames[1] is None and second.frames[4] is None
    assert take_paths("take.bvh", recorder.persons) == {
        "cam0": Path("take-cam0.bvh"),
        "cam0-5": Path("take-cam0-5.bvh"),
    }


def test_the_bvh_of_a_take_reads_back(tmp_path):
    recorder = TakeRecorder()
    for seq in range(4):
        recorder.add(message("cam0", seq))
    (take,) = recorder.takes()
    positions, frame_time, mocap = bvh_joint_positions(bvh_text(take))
    assert mocap.nframes == 4 and frame_time == pytest.approx(1 / 30)
    assert mocap.get_joints_names() == [n.name for n in NODES] and len(NODES) == 26
    for k in range(4):  # every bone straight up from the root: Spine 0.25 m above HipCenter, ...
        expected = take.frames[k].pivots()
        got = np.stack([positions[n][k] for n in JOINT_NAMES])
        np.testing.assert_allclose(got, expected, atol=1e-7)


def test_euler_zxy_is_the_product_rz_rx_ry():
    from scipy.spatial.transform import Rotation

    r = Rotation.random(200, random_state=3)
    angles = euler_zxy(r.as_matrix())
    np.testing.assert_allclose(Rotation.from_euler("ZXY", angles).as_matrix(), r.as_matrix(), atol=1e-12)
    locked = Rotation.from_euler("ZXY", [0.3, math.pi / 2, 0.2]).as_matrix()  # gimbal lock: y folded into z
    np.testing.assert_allclose(Rotation.from_euler("ZXY", euler_zxy(locked)).as_matrix(), locked, atol=1e-9)
