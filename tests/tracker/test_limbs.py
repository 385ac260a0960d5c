"""Late fusion per arm: the hanging arm, and the choice among the winner's, the other's and it."""

from __future__ import annotations

import numpy as np
import pytest

from depthpose.body import load_body_model
from depthpose.camera import camera_preset
from depthpose.geometry import rotvec_to_matrix
from depthpose.motion.clip import Motion
from depthpose.sim.scene import Scene
from depthpose.sim.sensor import sensor_preset
from depthpose.sim.simulate import Placement, place_motion, simulate_clip
from depthpose.skeleton import JOINT_INDEX, N_JOINTS
from depthpose.tracker.limbs import ARM_JOINTS, ArmChooser, arm_clash, hanging_arm, reaching_arm
from depthpose.tracker.localopt import CloudIndex, LocalOptimiser, Pose, torso_penetration
from depthpose.tracker.tracker import FeatureExtractor


@pytest.fixture(scope="module")
def body(data_dir):
    return load_body_model(data_dir)


def hanging_rotations(model) -> np.ndarray:
    rotations = np.tile(np.eye(3), (N_JOINTS, 1, 1))
    for side, joints in ARM_JOINTS.items():
        rotations[list(joints)] = hanging_arm(model, side)
    return rotations


def test_a_hanging_arm_hangs_at_the_side(body):
    joints = body.joint_positions(np.zeros(3), hanging_rotations(body))
    for side, sign in (("Left", 1.0), ("Right", -1.0)):
        shoulder, elbow, hand = (joints[JOINT_INDEX[f"{p}{side}"]] for p in ("Shoulder", "Elbow", "Hand"))
        upper = elbow - shoulder
        # The upper arm points down, 8 degrees out; the hand below the hip, at the body's side.
        assert np.degrees(np.arctan2(sign * upper[0], -upper[1])) == pytest.approx(8.0, abs=0.5)
        assert hand[1] < joints[JOINT_INDEX["HipCenter"], 1]
        assert sign * (hand[0] - joints[JOINT_INDEX[f"Hip{side}"], 0]) > 0.05
        # The forearm bends forward (+Z) by about 15 degrees from the upper arm's line.
        wrist = joints[JOINT_INDEX[f"Wrist{side}"]]
        forearm = wrist - elbow
        bend = np.degrees(np.arccos(forearm @ upper / np.linalg.norm(forearm) / np.linalg.norm(upper)))
        assert bend == pytest.approx(15.0, abs=1.0) and forearm[2] > 0


def test_the_hanging_arm_replaces_an_arm_folded_onto_the_chest(data_dir, body):
    """An actor (another mesh) stands with both arms hanging against the torso.  Given the
    true pose with the left arm folded in front of the chest instead, the chooser takes the
    hanging arm; given the true pose, it keeps it."""
    actor = load_body_model(data_dir, "female1605").scaled(1.0, height_m=1.66)
    rotations = hanging_rotations(actor)
    rotations[0] = np.diag([-1.0, 1.0, -1.0])  # facing the camera
    motion = Motion(fps=30.0, root_position=np.zeros((1, 3)), rotations=rotations[None], source="hanging arms")
    placement = Placement(distance_m=3.0)
    recording = simulate_clip(
        motion, actor, camera_preset("kinect-half"), sensor_preset("kinect-half"), placement=placement, seed=5
    )
    root, placed = place_motion(motion, actor, Scene(), placement)
    features = FeatureExtractor().extract(recording.depth[0], recording.intrinsics, recording.background)
    chooser = ArmChooser(LocalOptimiser(body))
    index = CloudIndex(features.cloud, features.intrinsics)
    truth = Pose(root[0], placed[0])
    folded = placed[0].copy()
    folded[JOINT_INDEX["ElbowLeft"]] = rotvec_to_matrix([-np.radians(70), 0.0, 0.0])
    folded[JOINT_INDEX["WristLeft"]] = rotvec_to_matrix([-np.radians(110), 0.0, 0.0])
    chosen = chooser.choose(Pose(root[0], folded), [], index, features.depth_m, features.silhouette)
    left = list(ARM_JOINTS["Left"])
    np.testing.assert_allclose(chosen.rotations[left], hanging_arm(body, "Left"), atol=1e-12)
    kept = chooser.choose(truth, [Pose(root[0], folded)], index, features.depth_m, features.silhouette)
    hand = JOINT_INDEX["HandLeft"]
    kept_hand = body.joint_positions(kept.root_position, kept.rotations)[hand]
    true_hand = actor.joint_positions(root[0], placed[0])[hand]
    assert np.linalg.norm(kept_hand - true_hand) < 0.10


def test_torso_penetration_is_the_depth_inside_the_spine_capsule():
    positions = np.zeros((N_JOINTS, 3))
    positions[JOINT_INDEX["Spine"]] = (0.0, 0.2, 0.0)
    positions[JOINT_INDEX["ShoulderCenter"]] = (0.0, 0.5, 0.0)
    points = np.array([[0.0, 0.3, 0.05], [0.25, 0.3, 0.0], [0.0, 0.8, 0.0]])
    assert torso_penetration(points, positions, [0], 0.19) == pytest.approx(0.14)
    assert torso_penetration(points, positions, [1, 2], 0.19) == 0.0
    assert torso_penetration(points, positions, [0, 1], 0.19) == pytest.approx(0.07)


def test_arm_clash_is_the_depth_inside_the_other_forearm_and_hand():
    positions = np.zeros((N_JOINTS, 3))
    positions[JOINT_INDEX["ElbowRight"]] = (0.0, 0.0, 2.0)
    positions[JOINT_INDEX["WristRight"]] = (0.3, 0.0, 2.0)  # the forearm along +X
    positions[JOINT_INDEX["HandRight"]] = (0.3, -0.1, 2.0)  # the hand down from the wrist
    points = np.array(
        [
            [0.15, 0.0, 2.0],  # on the forearm's axis: the full radius deep
            [0.15, 0.01, 2.0],  # 1 cm off it
            [0.3, -0.05, 2.03],  # 3 cm in front of the hand's axis
            [0.15, 0.2, 2.0],  # 20 cm away: outside
            [-0.02, 0.0, 2.0],  # 2 cm beyond the elbow, on the line
        ]
    )
    depth = [arm_clash(points, positions, [k], "Right", 0.04) for k in range(len(points))]
    np.testing.assert_allclose(depth, [0.04, 0.03, 0.01, 0.0, 0.02], atol=1e-12)
    assert arm_clash(points, positions, range(len(points)), "Right", 0.04) == pytest.approx(np.mean(depth))
    assert arm_clash(points, positions, [0, 2], "Right", 0.04) == pytest.approx(0.025)
    assert arm_clash(points, positions, range(len(points)), "Left", 0.04) == 0.0  # the left arm: far away
    assert arm_clash(points, positions, [], "Right", 0.04) == 0.0


def test_the_arm_chooser_refuses_a_bad_weight(body):
    for weight in (-1.0, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="torso_weight"):
            ArmChooser(LocalOptimiser(body), torso_weight=weight)
        with pytest.raises(ValueError, match="clash_weight"):
            ArmChooser(LocalOptimiser(body), clash_weight=weight)


def left_shoulder(body) -> np.ndarray:
    return body.joint_positions(np.zeros(3), hanging_rotations(body))[JOINT_INDEX["ShoulderLeft"]]


@pytest.mark.parametrize("offset", [(0.25, 0.0, 0.30), (0.05, -0.25, 0.35), (0.10, 0.30, 0.20), (-0.25, -0.1, 0.3)])
def test_a_reaching_arm_puts_its_hand_on_a_target_within_reach(body, offset):
    pose = Pose(np.zeros(3), hanging_rotations(body))
    target = left_shoulder(body) + np.array(offset)
    optimiser = LocalOptimiser(body)
    _, _, positions, glob = optimiser.subset_vertices(pose)
    reached = reaching_arm(pose, positions, glob, "Left", target)
    joints = body.joint_positions(reached.root_position, reached.rotations)
    before = body.joint_positions(pose.root_position, pose.rotations)
    hand, elbow = JOINT_INDEX["HandLeft"], JOINT_INDEX["ElbowLeft"]
    assert np.linalg.norm(joints[hand] - target) < 0.03
    # Bone lengths kept, the rest of the body untouched, the elbow below the shoulder-hand line.
    bones = [JOINT_INDEX[n] for n in ("ShoulderLeft", "ElbowLeft", "WristLeft", "HandLeft")]
    np.testing.assert_allclose(
        np.linalg.norm(np.diff(joints[bones], axis=0), axis=1),
        np.linalg.norm(np.diff(before[bones], axis=0), axis=1),
        atol=1e-9,
    )
    others = [j for j in range(N_JOINTS) if j not in ARM_JOINTS["Left"]]
    np.testing.assert_allclose(joints[others], before[others], atol=1e-9)
    shoulder = joints[JOINT_INDEX["ShoulderLeft"]]
    line = (joints[hand] - shoulder) / np.linalg.norm(joints[hand] - shoulder)
    off_line = (joints[elbow] - shoulder) - ((joints[elbow] - shoulder) @ line) * line
    assert off_line[1] < 0


def test_a_reaching_arm_points_straight_at_a_target_out_of_reach(body):
    pose = Pose(np.zeros(3), hanging_rotations(body))
    target = left_shoulder(body) + np.array([1.0, 0.2, 0.6])
    _, _, positions, glob = LocalOptimiser(body).subset_vertices(pose)
    reached = reaching_arm(pose, positions, glob, "Left", target)
    joints = body.joint_positions(reached.root_position, reached.rotations)
    shoulder, elbow, wrist = (joints[JOINT_INDEX[f"{p}Left"]] for p in ("Shoulder", "Elbow", "Wrist"))
    toward = (target - shoulder) / np.linalg.norm(target - shoulder)
    for point in (elbow, wrist):
        along = (point - shoulder) / np.linalg.norm(point - shoulder)
        assert np.degrees(np.arccos(min(1.0, along @ toward))) < 5.0


def test_reaching_candidates_skip_the_head_the_feet_the_own_hand_and_far_extrema(body):
    pose = Pose(np.zeros(3), hanging_rotations(body))
    joints = body.joint_positions(pose.root_position, pose.rotations)
    reachable = left_shoulder(body) + np.array([0.25, 0.0, 0.30])
    extrema = np.stack(
        [
            joints[JOINT_INDEX["Head"]],
            joints[JOINT_INDEX["FootLeft"]],
            joints[JOINT_INDEX["HandLeft"]] + 0.02,
            left_shoulder(body) + np.array([1.0, 0.0, 0.0]),
            reachable,
        ]
    )
    chooser = ArmChooser(LocalOptimiser(body))
    _, _, positions, glob = chooser.optimiser.subset_vertices(pose)
    (only,) = chooser.reaching(pose, positions, glob, "Left", extrema)
    hand = body.joint_positions(only.root_position, only.rotations)[JOINT_INDEX["HandLeft"]]
    assert np.linalg.norm(hand - reachable) < 0.03
    many = reachable + np.array([[0.0, 0.0, 0.02 * k] for k in range(6)])
    assert len(ArmChooser(LocalOptimiser(body), reach_candidates=2).reaching(pose, positions, glob, "Left", many)) == 2


@pytest.mark.parametrize("count", [-1, 1.5, True])
def test_the_arm_chooser_refuses_a_bad_reach_count(body, count):
    with pytest.raises(ValueError, match="reach_candidates"):
        ArmChooser(LocalOptimiser(body), reach_candidates=count)


def test_the_arm_scores_are_their_terms_summed(data_dir, body):
    """The scoring kernel against its definition term by term in numpy, for the arms of a
    simulated actor (its own, folded, hanging, reaching out, laid onto the other), both sides: facing C
    vertices in view to the cloud, off the silhouette, in front of the nearest surface, the
    unexplained samples to the arm, and the torso and clash terms (weights 2 and 5)."""
    from depthpose.tracker.limbs import (
        ARM_CLASH_RADIUS_M,
        ARM_FREE_SPACE_MARGIN_M,
        ARM_FREE_SPACE_WINDOW_PX,
        ARM_TORSO_RADIUS_M,
        ARM_TRUNCATE_M,
    )
    from depthpose.tracker.limbs import OTHER_SIDE as OTHER
    from depthpose.tracker.silhouette import nearest_surface
    from depthpose.tracker.voting import nearest_distances

    actor = load_body_model(data_dir, "female1605").scaled(1.0, height_m=1.66)
    rotations = hanging_rotations(actor)
    rotations[0] = np.diag([-1.0, 1.0, -1.0])
    motion = Motion(fps=30.0, root_position=np.zeros((1, 3)), rotations=rotations[None], source="hanging arms")
    recording = simulate_clip(
        motion, actor, camera_preset("kinect-half"), sensor_preset("kinect-half"), placement=Placement(3.0), seed=5
    )
    root, placed = place_motion(motion, actor, Scene(), Placement(3.0))
    features = FeatureExtractor().extract(recording.depth[0], recording.intrinsics, recording.background)
    index = CloudIndex(features.cloud, features.intrinsics)
    chooser = ArmChooser(LocalOptimiser(body))
    optimiser, silhouette, camera = chooser.optimiser, features.silhouette, features.intrinsics
    surface = nearest_surface(features.depth_m, ARM_FREE_SPACE_WINDOW_PX)
    segment = body.segment[optimiser.subset]
    clashes = []
    for side in ("Left", "Right"):
        arm_joints = list(ARM_JOINTS[side])
        pose = Pose(root[0], placed[0])
        folded = placed[0].copy()
        folded[arm_joints[0]] = rotvec_to_matrix([-np.radians(70), 0.0, 0.0])
        folded[arm_joints[1]] = rotvec_to_matrix([-np.radians(110), 0.0, 0.0])
        hanging = placed[0].copy()
        hanging[arm_joints] = hanging_arm(body, side)
        _, _, positions, glob = optimiser.subset_vertices(pose)
        target = positions[JOINT_INDEX[f"Shoulder{side}"]] + np.array([0.1, -0.2, -0.4])
        onto_other = positions[JOINT_INDEX[f"Hand{OTHER[side]}"]]  # laid onto the other arm: the clash term
        candidates = [placed[0], folded, hanging] + [
            reaching_arm(pose, positions, glob, side, t).rotations for t in (target, onto_other)
        ]
        x0 = optimiser.subset_vertices(pose)[0]
        samples = features.cloud[::7][nearest_distances(features.cloud[::7], x0[~np.isin(segment, arm_joints)]) > 0.05]
        got = chooser.scores(
            Pose(root[0], np.stack(candidates)), side, index, features.depth_m, silhouette, samples, surface
        )
        rows = np.flatnonzero(np.isin(segment, arm_joints))
        forearm = np.flatnonzero(np.isin(segment, arm_joints[1:]))
        for rotations_c, score in zip(candidates, got):
            candidate = Pose(root[0], rotations_c)
            x, _, joints, _ = optimiser.subset_vertices(candidate)
            _, distances = optimiser.facing_distances(
                candidate, index, distance_upper_bound=ARM_TRUNCATE_M, depth_m=features.depth_m, rows=rows
            )
            to_cloud = np.minimum(distances, ARM_TRUNCATE_M).mean() if len(distances) else ARM_TRUNCATE_M
            arm = x[rows]
            off = np.minimum(silhouette.outside_m(arm), ARM_TRUNCATE_M).mean()
            u, v = np.rint(camera.project(arm)).astype(int).T
            seen = surface[np.clip(v, 0, camera.height - 1), np.clip(u, 0, camera.width - 1)].astype(np.float64)
            seen[(u < 0) | (u >= camera.width) | (v < 0) | (v >= camera.height)] = 0.0
            front = np.where(seen > 0, np.clip(seen - ARM_FREE_SPACE_MARGIN_M - arm[:, 2], 0, ARM_TRUNCATE_M), 0).mean()
            to_model = np.minimum(nearest_distances(samples, arm), ARM_TRUNCATE_M).mean()
            inside = torso_penetration(x, joints, forearm, ARM_TORSO_RADIUS_M)
            clash = arm_clash(x, joints, forearm, OTHER[side], ARM_CLASH_RADIUS_M)
            want = to_cloud + off + front + to_model + 2.0 * inside + 5.0 * clash
            clashes.append(clash)
            assert score == pytest.approx(want, rel=1e-9, abs=1e-12), side
        assert got[1] > got[0] and got[4] > got[0]  # folded, laid onto the other: worse than the true arm
    assert max(clashes) > 0.0005  # the term was exercised
