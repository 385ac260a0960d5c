"""Retargeting onto the 20-joint chain: exact directions, our bone lengths, source twists."""

from __future__ import annotations

import dataclasses

import numpy as np
import numpy.testing as npt
import pytest

from depthpose.geometry import matrix_to_rotvec, rotation_between, rotvec_to_matrix
from depthpose.kinematics import forward_kinematics
from depthpose.motion.asf import asf_amc_motion, load_asf_amc
from depthpose.motion.clip import MotionFormatError
from depthpose.motion.retarget import (
    OWN_DIRECTION_JOINTS,
    hip_height,
    map_joints,
    retarget,
    rotations_between,
    source_joints,
    source_rest_joints,
)
from depthpose.skeleton import JOINT_INDEX, JOINT_NAMES, N_JOINTS, PARENTS, descendants_mask

CHILD = np.arange(1, N_JOINTS)


def bones(joints: np.ndarray) -> np.ndarray:
    """(..., 19, 3) bone vectors parent(c) -> c."""
    return joints[..., CHILD, :] - joints[..., PARENTS[CHILD], :]


def angle_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Angle between vectors, stable near 0 (atan2 of |a x b| and a . b)."""
    return np.degrees(np.arctan2(np.linalg.norm(np.cross(a, b), axis=-1), np.sum(a * b, axis=-1)))


def test_rotations_between_matches_the_reference():
    rng = np.random.default_rng(1)
    a = rng.normal(size=(200, 3))
    b = rng.normal(size=(200, 3)) * rng.uniform(0.1, 3.0, size=(200, 1))
    b[:10] = a[:10] * 2.0  # parallel
    b[10:20] = -a[10:20]  # opposite: a pi turn about some axis
    a[20:23], b[20:23] = np.eye(3), -np.eye(3)  # opposite along the basis axes
    got = rotations_between(a, b)
    unit = lambda v: v / np.linalg.norm(v, axis=-1, keepdims=True)  # noqa: E731
    npt.assert_allclose((got @ unit(a)[..., None])[..., 0], unit(b), atol=1e-12)
    npt.assert_allclose(got @ np.swapaxes(got, -1, -2), np.broadcast_to(np.eye(3), got.shape), atol=1e-12)
    npt.assert_allclose(np.linalg.det(got), 1.0)
    for i in [*range(10), *range(23, 200)]:  # unique answers: as the reference
        npt.assert_allclose(got[i], rotation_between(a[i], b[i]), atol=1e-12)
    npt.assert_allclose(rotations_between(np.zeros(3), [1.0, 0, 0]), np.eye(3))


def test_the_cmu_joint_map():
    names = (
        "root",
        "lhipjoint",
        "lfemur",
        "ltibia",
        "lfoot",
        "ltoes",
        "rhipjoint",
        "rfemur",
        "rtibia",
        "rfoot",
        "rtoes",
        "lowerback",
        "upperback",
        "thorax",
        "lowerneck",
        "upperneck",
        "head",
        "lclavicle",
        "lhumerus",
        "lradius",
        "lwrist",
        "lhand",
        "lfingers",
        "lthumb",
        "rclavicle",
        "rhumerus",
        "rradius",
        "rwrist",
        "rhand",
        "rfingers",
        "rthumb",
    )
    idx = {n: i for i, n in enumerate(names)}
    parents = np.array(
        [
            -1,
            0,
            1,
            2,
            3,
            4,
            0,
            6,
            7,
            8,
            9,
            0,
            11,
            12,
            13,
            14,
            15,
            13,
            17,
            18,
            19,
            20,
            21,
            20,
            13,
            24,
            25,
            26,
            27,
            28,
            27,
        ]
    )
    jm = map_joints(names, parents)
    expect = {  # joint: (bone, fraction, twist bone)
        "HipCenter": ("root", 0.0, "root"),
        "Spine": ("lowerback", 1.0, "lowerback"),
        "ShoulderCenter": ("lowerneck", 0.0, "thorax"),
        "Head": ("head", 0.5, "head"),
        "ShoulderLeft": ("lhumerus", 0.0, "lclavicle"),
        "ElbowLeft": ("lradius", 0.0, "lhumerus"),
        "WristLeft": ("lhand", 0.0, "lwrist"),
        "HandLeft": ("lhand", 0.5, "lhand"),
        "HipLeft": ("lfemur", 0.0, "lhipjoint"),
        "KneeLeft": ("ltibia", 0.0, "lfemur"),
        "AnkleLeft": ("lfoot", 0.0, "ltibia"),
        "FootLeft": ("lfoot", 1.0, "lfoot"),
        "HandRight": ("rhand", 0.5, "rhand"),
        "FootRight": ("rfoot", 1.0, "rfoot"),
    }
    for joint, (bone, fraction, twist) in expect.items():
        c = JOINT_INDEX[joint]
        assert (jm.point_bone[c], jm.fraction[c], jm.twist_bone[c]) == (idx[bone], fraction, idx[twist]), joint


def test_bvh_name_conventions_resolve():
    # CMU topology with "collar" names: LeftShoulder is then the upper arm, LeftWrist the hand;
    # and a namespace prefix on every name.
    tree = [
        ("Hips", None),
        ("LeftHip", "Hips"),
        ("LeftKnee", "LeftHip"),
        ("LeftAnkle", "LeftKnee"),
        ("RightHip", "Hips"),
        ("RightKnee", "RightHip"),
        ("RightAnkle", "RightKnee"),
        ("LowerBack", "Hips"),
        ("Spine", "LowerBack"),
        ("Spine1", "Spine"),
        ("Neck", "Spine1"),
        ("Head", "Neck"),
        ("LeftCollar", "Spine1"),
        ("LeftShoulder", "LeftCollar"),
        ("LeftElbow", "LeftShoulder"),
        ("LeftWrist", "LeftElbow"),
        ("RightCollar", "Spine1"),
        ("RightShoulder", "RightCollar"),
        ("RightElbow", "RightShoulder"),
        ("RightWrist", "RightElbow"),
    ]
    names = tuple("rig:" + n for n, _ in tree)
    parents = np.array([-1 if p is None else [n for n, _ in tree].index(p) for _, p in tree])
    jm = map_joints(names, parents)
    assert jm.bone_names[JOINT_INDEX["ShoulderLeft"]] == "rig:LeftShoulder"
    assert jm.bone_names[JOINT_INDEX["WristRight"]] == "rig:RightWrist"
    assert names[jm.twist_bone[JOINT_INDEX["ShoulderLeft"]]] == "rig:LeftCollar"
    assert jm.bone_names[JOINT_INDEX["KneeLeft"]] == "rig:LeftKnee"


def test_map_joints_errors():
    with pytest.raises(MotionFormatError, match=r"^x.bvh: no bone for lowerback \(LowerBack\)"):
        map_joints(("Hips", "Spine"), np.array([-1, 0]), source="/data/x.bvh")
    # Every role present but the left hand hangs off the right forearm.
    tree = [("Hips", None), ("LowerBack", "Hips"), ("Spine1", "LowerBack"), ("Neck", "Spine1"), ("Head", "Neck")]
    for side in ("Left", "Right"):
        tree += [
            (f"{side}UpLeg", "Hips"),
            (f"{side}Leg", f"{side}UpLeg"),
            (f"{side}Foot", f"{side}Leg"),
            (f"{side}Shoulder", "Spine1"),
            (f"{side}Arm", f"{side}Shoulder"),
            (f"{side}ForeArm", f"{side}Arm"),
        ]
    tree += [("RightHand", "RightForeArm"), ("LeftHand", "RightForeArm")]
    order = [n for n, _ in tree]
    parents = np.array([-1 if p is None else order.index(p) for _, p in tree])
    with pytest.raises(MotionFormatError, match="WristLeft \\(on LeftHand\\) is not below LeftArm"):
        map_joints(tuple(order), parents)


def _below(names) -> np.ndarray:
    """(20,) bool: the named joints and every joint below them."""
    below = descendants_mask()
    return np.any([below[JOINT_INDEX[n]] for n in names], axis=0)


def test_retargeting_onto_the_source_rest_pose_reproduces_the_walk(walk):
    rest = source_rest_joints(walk)
    motion = retarget(walk, rest)
    assert motion.fps == walk.fps and motion.n_frames == walk.n_frames and motion.source == "02_01.amc"
    expected = source_joints(walk)
    npt.assert_array_equal(motion.joints, expected)
    npt.assert_allclose(motion.root_position, walk.heads[:, 0], atol=1e-12)  # root scale 1
    npt.assert_allclose(motion.rotations[:, 0], walk.rotations[:, 0], atol=1e-12)
    error = np.linalg.norm(motion.joint_positions(rest) - expected, axis=-1)
    # The arms hang off clavicles that turn with our upper spine, whose direction is
    # corrected onto the source's chord by a few degrees: millimetres at the shoulders.
    arms = _below(("ShoulderLeft", "ShoulderRight"))
    assert error[:, ~arms].max() < 1e-3, dict(zip(JOINT_NAMES, error.max(axis=0)))
    assert error[:, arms].max() < 0.01, dict(zip(JOINT_NAMES, error.max(axis=0)))


def test_rigid_segments_exact_flexible_ones_off_by_their_change_in_length(cmu_dir):
    # 02_06 bends the back and neck far more than the walk.  Our upper spine and neck bones
    # span several CMU bones whose chord changes length as they bend; ours are rigid.
    source = load_asf_amc(cmu_dir / "02.asf", cmu_dir / "02_06.amc")
    rest = source_rest_joints(source)
    motion = retarget(source, rest)
    got = motion.joint_positions(rest)
    change = np.abs(np.linalg.norm(bones(motion.joints), axis=-1) - np.linalg.norm(bones(rest), axis=-1))
    bound = np.zeros(motion.joints.shape[:2])
    for c in CHILD:
        bound[:, c] = bound[:, PARENTS[c]] + change[:, c - 1]
    error = np.linalg.norm(got - motion.joints, axis=-1)
    arms = _below(("ShoulderLeft", "ShoulderRight"))
    assert np.all(error[:, ~arms] <= bound[:, ~arms] + 1e-9)
    # See the walk test; 02_06 bends the back far more (measured: up to 2.2 cm more).
    assert np.all(error[:, arms] <= bound[:, arms] + 0.03), (error[:, arms] - bound[:, arms]).max()
    rigid = np.all(bound < 1e-9, axis=0)
    assert {JOINT_NAMES[c] for c in np.flatnonzero(rigid)} >= {
        "Spine",
        "HipLeft",
        "KneeLeft",
        "AnkleLeft",
        "FootLeft",
        "FootRight",
    }
    assert error[:, rigid].max() < 1e-9
    follow = np.array([c - 1 for c in CHILD if JOINT_NAMES[c] not in OWN_DIRECTION_JOINTS])
    assert np.all(angle_deg(bones(got)[:, follow], bones(motion.joints)[:, follow]) < 1e-6)


def _rest_variants(rest: np.ndarray) -> dict[str, np.ndarray]:
    """The source rest pose with random +-10 % bone scales, and the same with every bone also
    turned by a random rotation of about 20 degrees (a different rest posture)."""
    rng = np.random.default_rng(7)
    scales = rng.uniform(0.9, 1.1, N_JOINTS)
    turns = rotvec_to_matrix(rng.normal(size=(N_JOINTS, 3)) * np.radians(20) / np.sqrt(3))
    out = {}
    for name, turn in (("scaled", np.broadcast_to(np.eye(3), (N_JOINTS, 3, 3))), ("turned", turns)):
        variant = rest.copy()
        for c in CHILD:
            p = PARENTS[c]
            variant[c] = variant[p] + scales[c] * (turn[c] @ (rest[c] - rest[p]))
        out[name] = variant
    return out


@pytest.mark.parametrize("variant", ["scaled", "turned"])
def test_directions_follow_the_source_lengths_are_ours(walk, variant):
    rest = _rest_variants(source_rest_joints(walk))[variant]
    motion = retarget(walk, rest)
    got = motion.joint_positions(rest)
    follow = np.array([c - 1 for c in CHILD if JOINT_NAMES[c] not in OWN_DIRECTION_JOINTS])
    assert angle_deg(bones(got)[:, follow], bones(motion.joints)[:, follow]).max() < 1e-6  # brief: 0.5 degree
    lengths = np.linalg.norm(bones(got), axis=-1)
    npt.assert_allclose(lengths, np.broadcast_to(np.linalg.norm(bones(rest), axis=-1), lengths.shape), atol=1e-9)
    # The retargeted walk keeps its left on the walker's left.
    heading = got[-1, 0] - got[0, 0]
    left = np.cross([0.0, 1.0, 0.0], heading / np.linalg.norm(heading))
    assert np.all((got[:, JOINT_INDEX["HipLeft"]] - got[:, JOINT_INDEX["HipRight"]]) @ left > 0.05)


def test_proportion_offsets_keep_our_rest_direction(walk):
    """Hip sides stay rigid with the pelvis and clavicles only shrug, on any rest skeleton."""
    rest = _rest_variants(source_rest_joints(walk))["turned"]
    motion = retarget(walk, rest)
    for name in ("HipLeft", "HipRight"):
        npt.assert_allclose(
            motion.rotations[:, JOINT_INDEX[name]],
            np.broadcast_to(np.eye(3), (walk.n_frames, 3, 3)),
            atol=1e-9,
            err_msg=name,
        )
    for name in ("ShoulderLeft", "ShoulderRight"):
        angle = np.degrees(np.linalg.norm(matrix_to_rotvec(motion.rotations[:, JOINT_INDEX[name]]), axis=-1))
        assert angle.max() < 20.0, name  # a shrug, not the ~40 degree proportion offset


def test_single_bone_segments_take_the_source_bones_rotation(walk):
    # Where our bone is one source bone the correction is the identity: the bone's world
    # rotation, twist included, is the source bone's.
    rest = source_rest_joints(walk)
    motion = retarget(walk, rest)
    _, world = forward_kinematics(rest, motion.root_position, motion.rotations)
    for joint, bone in (
        ("ElbowLeft", "lhumerus"),
        ("WristLeft", "lwrist"),
        ("HandLeft", "lhand"),
        ("KneeRight", "rfemur"),
        ("FootLeft", "lfoot"),
    ):
        npt.assert_allclose(
            world[:, JOINT_INDEX[joint]], walk.rotations[:, walk.bone_index(bone)], atol=1e-9, err_msg=joint
        )
    # Our head bone spans lowerneck, upperneck and half the head: it follows the head's
    # rotation up to the small correction onto the chord.
    head = world[:, JOINT_INDEX["Head"]]
    off = matrix_to_rotvec(np.swapaxes(head, -1, -2) @ walk.rotations[:, walk.bone_index("head")])
    assert np.degrees(np.linalg.norm(off, axis=-1)).max() < 10.0


def test_a_forearm_twist_turns_our_forearm(skeleton02, walk_clip):
    # Add 60 degrees to lwrist's one dof (the forearm twist): our forearm bone turns 60 degrees
    # about itself, its direction unchanged, so the hand below it turns with it.
    twisted = dataclasses.replace(
        walk_clip, angles={**walk_clip.angles, "lwrist": walk_clip.angles["lwrist"] + np.radians(60)}
    )
    rest = source_rest_joints(asf_amc_motion(skeleton02, walk_clip))
    worlds = []
    for clip in (walk_clip, twisted):
        motion = retarget(asf_amc_motion(skeleton02, clip), rest)
        worlds.append(forward_kinematics(rest, motion.root_position, motion.rotations))
    (p0, w0), (p1, w1) = worlds
    wrist, elbow = JOINT_INDEX["WristLeft"], JOINT_INDEX["ElbowLeft"]
    npt.assert_allclose(p1[:, wrist], p0[:, wrist], atol=1e-9)
    rotvec = matrix_to_rotvec(w1[:, wrist] @ np.swapaxes(w0[:, wrist], -1, -2))
    forearm = p0[:, wrist] - p0[:, elbow]
    npt.assert_allclose(np.linalg.norm(rotvec, axis=-1), np.radians(60), atol=1e-9)
    npt.assert_allclose(np.abs(angle_deg(rotvec, forearm) - 90.0), 90.0, atol=1e-6)  # about the forearm
    npt.assert_allclose(w1[:, elbow], w0[:, elbow], atol=1e-12)  # the upper arm untouched


def test_root_scale_keeps_the_feet_on_the_floor(walk):
    rest = source_rest_joints(walk)
    small = rest * 0.9
    assert hip_height(small) == pytest.approx(0.9 * hip_height(rest))
    motion = retarget(walk, small)
    npt.assert_allclose(motion.root_position, 0.9 * walk.heads[:, 0], atol=1e-12)
    # A uniformly smaller body does the same walk 10 % smaller: feet on the same floor.
    same = retarget(walk, rest)
    npt.assert_allclose(motion.joint_positions(small), 0.9 * same.joint_positions(rest), atol=1e-9)
    explicit = retarget(walk, small, root_scale=1.0)
    npt.assert_allclose(explicit.root_position, walk.heads[:, 0], atol=1e-12)


def test_retarget_argument_errors(walk):
    rest = source_rest_joints(walk)
    with pytest.raises(ValueError, match=r"`rest_joints` must be \(20, 3\)"):
        retarget(walk, rest[:19])
    with pytest.raises(ValueError, match="`root_scale` must be > 0"):
        retarget(walk, rest, root_scale=0.0)
    with pytest.raises(ValueError, match="must be upright"):
        hip_height(-rest)
    upside_down = dataclasses.replace(walk, rest_heads=-walk.rest_heads, rest_tails=-walk.rest_tails)
    with pytest.raises(MotionFormatError, match="02_01.amc: the rest pose is not upright"):
        retarget(upside_down, rest)
