"""BVH: parsing, channel orders, units, clear errors, and agreement with the ASF/AMC loader."""

from __future__ import annotations

import numpy as np
import numpy.testing as npt
import pytest
from scipy.spatial.transform import Rotation

from depthpose.motion.bvh import NOMINAL_FIGURE_SIZE_M, UNIT_CANDIDATES, guess_unit_scale, load_bvh
from depthpose.motion.clip import MotionFormatError, SourceMotion
from depthpose.motion.retarget import retarget, source_rest_joints

#: cgspeed's BVH names for the CMU ASF bones.
CGSPEED_NAMES = {
    "root": "Hips",
    "lowerback": "LowerBack",
    "upperback": "Spine",
    "thorax": "Spine1",
    "lowerneck": "Neck",
    "upperneck": "Neck1",
    "head": "Head",
    **{
        f"{s}{asf}": bvh.format(side=side, s=s.upper())
        for s, side in (("l", "Left"), ("r", "Right"))
        for asf, bvh in (
            ("hipjoint", "{s}HipJoint"),
            ("femur", "{side}UpLeg"),
            ("tibia", "{side}Leg"),
            ("foot", "{side}Foot"),
            ("toes", "{side}ToeBase"),
            ("clavicle", "{side}Shoulder"),
            ("humerus", "{side}Arm"),
            ("radius", "{side}ForeArm"),
            ("wrist", "{side}Hand"),
            ("hand", "{side}FingerBase"),
            ("fingers", "{side}HandIndex1"),
            ("thumb", "{s}Thumb"),
        )
    },
}


def write_bvh(
    path, source: SourceMotion, *, unit_m: float, names: dict[str, str] = CGSPEED_NAMES, frames: slice = slice(None)
) -> None:
    """Write ``source`` as a cgspeed-style BVH: one joint per bone, root XYZ position + ZYX
    rotation channels, ZYX rotations elsewhere, End Sites at the leaves, ``unit_m`` metres per unit."""
    heads, rotations = source.heads[frames], source.rotations[frames]
    n_frames, n_bones = heads.shape[:2]
    children = [[c for c in range(n_bones) if source.parents[c] == b] for b in range(n_bones)]
    lines = ["HIERARCHY"]
    order: list[int] = []

    def joint(b: int, depth: int) -> None:
        pad = "  " * depth
        p = source.parents[b]
        offset = source.rest_heads[b] - (source.rest_heads[p] if p >= 0 else 0.0)
        lines.append(f"{pad}{'ROOT' if p < 0 else 'JOINT'} {names[source.bone_names[b]]}")
        lines.append(f"{pad}{{")
        lines.append(f"{pad}  OFFSET " + " ".join(f"{v / unit_m:.6f}" for v in offset))
        channels = "Zrotation Yrotation Xrotation"
        lines.append(f"{pad}  CHANNELS " + ("6 Xposition Yposition Zposition " if p < 0 else "3 ") + channels)
        order.append(b)
        for c in children[b]:
            joint(c, depth + 1)
        if not children[b]:
            end = (source.rest_tails[b] - source.rest_heads[b]) / unit_m
            lines.extend(
                [
                    f"{pad}  End Site",
                    f"{pad}  {{",
                    f"{pad}    OFFSET " + " ".join(f"{v:.6f}" for v in end),
                    f"{pad}  }}",
                ]
            )
        lines.append(f"{pad}}}")

    joint(0, 0)
    parents = np.maximum(source.parents, 0)
    local = np.swapaxes(rotations[:, parents], -1, -2) @ rotations
    local[:, 0] = rotations[:, 0]
    angles = Rotation.from_matrix(local[:, order].reshape(-1, 3, 3)).as_euler("ZYX", degrees=True)
    angles = angles.reshape(n_frames, -1)
    lines += ["MOTION", f"Frames: {n_frames}", f"Frame Time: {1.0 / source.fps:.8f}"]
    for t in range(n_frames):
        values = np.concatenate([heads[t, 0] / unit_m, angles[t]])
        lines.append(" ".join(f"{v:.6f}" for v in values))
    path.write_text("\n".join(lines) + "\n")


def test_bvh_of_an_amc_clip_gives_the_same_bones(walk, tmp_path):
    path = tmp_path / "02_01.bvh"
    write_bvh(path, walk, unit_m=0.0254 / 0.45)
    bvh = load_bvh(path)  # unit guessed: cgspeed keeps the ASF unit
    assert bvh.bone_names == tuple(CGSPEED_NAMES[n] for n in walk.bone_names)
    assert bvh.n_frames == walk.n_frames
    assert bvh.fps == pytest.approx(120.0)
    npt.assert_array_equal(bvh.parents, walk.parents)
    npt.assert_allclose(bvh.rest_heads, walk.rest_heads, atol=1e-6)
    npt.assert_allclose(bvh.rest_tails, walk.rest_tails, atol=1e-6)
    assert np.abs(bvh.heads - walk.heads).max() < 1e-3
    assert np.abs(bvh.tails - walk.tails).max() < 1e-3
    npt.assert_allclose(bvh.rotations, walk.rotations, atol=1e-5)


def test_retargeting_the_bvh_equals_retargeting_the_amc(walk, tmp_path):
    path = tmp_path / "02_01.bvh"
    write_bvh(path, walk, unit_m=0.0254 / 0.45)
    rest = source_rest_joints(walk) * 0.9  # a smaller body, root scaled by 0.9
    from_amc = retarget(walk, rest)
    from_bvh = retarget(load_bvh(path), rest)
    assert np.abs(from_bvh.joint_positions(rest) - from_amc.joint_positions(rest)).max() < 1e-3
    npt.assert_allclose(from_bvh.rotations, from_amc.rotations, atol=1e-4)


@pytest.mark.parametrize("unit", ["m", "cmu", "inch", "cm", "mm"])
def test_the_unit_is_guessed_from_the_figure(walk, tmp_path, unit):
    path = tmp_path / f"walk-{unit}.bvh"
    write_bvh(path, walk, unit_m=UNIT_CANDIDATES[unit], frames=slice(0, 5))
    bvh = load_bvh(path)
    assert np.abs(bvh.heads - walk.heads[:5]).max() < 1e-3
    # An explicit scale wins over the guess.
    doubled = load_bvh(path, scale=2 * UNIT_CANDIDATES[unit])
    assert np.abs(doubled.heads - 2 * walk.heads[:5]).max() < 2e-3


@pytest.mark.parametrize("height_m", [1.15, 1.65, 2.3])
@pytest.mark.parametrize("unit", list(UNIT_CANDIDATES))
def test_guess_unit_scale(unit, height_m):
    assert guess_unit_scale(height_m / UNIT_CANDIDATES[unit]) == (unit, UNIT_CANDIDATES[unit])


def test_guess_unit_scale_rejects_nonsense():
    with pytest.raises(ValueError, match="`figure_size` must be > 0"):
        guess_unit_scale(0.0)
    assert guess_unit_scale(NOMINAL_FIGURE_SIZE_M)[0] == "m"


# A two-joint figure whose poses are easy to work out (scale 1: units are metres).
# The root's rotation channels are in X Z Y order: R = Rx Rz Ry.
SMALL_BVH = """\
HIERARCHY
ROOT Hips
{
  OFFSET 0 0 0
  CHANNELS 6 Xposition Yposition Zposition Xrotation Zrotation Yrotation
  JOINT Chest
  {
    OFFSET 0 10 0
    CHANNELS 3 Xrotation Zrotation Yrotation
    End Site
    {
      OFFSET 0 5 0
    }
  }
}
MOTION
Frames: 3
Frame Time: 0.04
1 2 3 0 0 0 90 0 0
0 0 0 0 90 0 0 0 0
0 0 0 90 90 0 0 0 0
"""


@pytest.fixture
def small_bvh(tmp_path):
    def write(text: str = SMALL_BVH):
        path = tmp_path / "small.bvh"
        path.write_text(text)
        return path

    return write


def test_small_bvh_kinematics(small_bvh):
    motion = load_bvh(small_bvh(), scale=1.0)
    assert motion.bone_names == ("Hips", "Chest")
    assert motion.fps == pytest.approx(25.0)
    npt.assert_allclose(motion.rest_tails, [[0, 10, 0], [0, 15, 0]])
    # Frame 1: the root at (1, 2, 3); Chest turned by Rx(90) sends its End Site to +Z.
    npt.assert_allclose(motion.heads[0], [[1, 2, 3], [1, 12, 3]], atol=1e-12)
    npt.assert_allclose(motion.tails[0, 1], [1, 12, 8], atol=1e-12)
    # Frame 2: the root turned by Rz(90) takes +Y to -X.
    npt.assert_allclose(motion.heads[1, 1], [-10, 0, 0], atol=1e-12)
    npt.assert_allclose(motion.tails[1, 1], [-15, 0, 0], atol=1e-12)
    # Frame 3: Rx(90) Rz(90) (the listed order): +Y -> -X -> -X (Rz Rx would give +Z).
    npt.assert_allclose(motion.heads[2, 1], [-10, 0, 0], atol=1e-12)
    rest = motion.rest_tails - motion.rest_heads
    npt.assert_allclose(motion.tails - motion.heads, (motion.rotations @ rest[..., None])[..., 0], atol=1e-12)


def test_bvh_without_position_channels_uses_the_offset(small_bvh):
    text = (
        SMALL_BVH.replace("OFFSET 0 0 0", "OFFSET 4 5 6")
        .replace("CHANNELS 6 Xposition Yposition Zposition Xrotation", "CHANNELS 3 Xrotation")
        .replace("1 2 3 0 0 0", "0 0 0")
        .replace("0 0 0 0 90 0", "0 90 0")
        .replace("0 0 0 90 90 0", "90 90 0")
    )
    motion = load_bvh(small_bvh(text), scale=1.0)
    npt.assert_allclose(motion.heads[:, 0], [[4, 5, 6]] * 3)
    npt.assert_allclose(motion.rest_heads[0], [4, 5, 6])


# Line numbers in SMALL_BVH: 6 JOINT Chest, 9 its CHANNELS, 16 MOTION, 17 Frames, 18 Frame Time,
# 19-21 the frames.
@pytest.mark.parametrize(
    "edit, line, message",
    [
        (
            lambda s: s.replace("CHANNELS 3 Xrotation Zrotation Yrotation", "CHANNELS 3 Xrotation Zrotation"),
            9,
            "CHANNELS of Chest says 3 but names 2 channels",
        ),
        (
            lambda s: s.replace("CHANNELS 3 Xrotation Zrotation Yrotation", "CHANNELS 3 Xrotation Wrotation Yrotation"),
            9,
            "unknown channel 'Wrotation' for Chest",
        ),
        (lambda s: s.replace("1 2 3 0 0 0 90 0 0", "1 2 3 0 0 0 90 0"), 19, "expected 9 channel values, got 8"),
        (lambda s: s.replace("1 2 3 0 0 0 90 0 0", "1 2 3 0 0 0 90 0 x"), 19, "frame values are not all numbers"),
        (lambda s: s.replace("Frames: 3", "Frames: 4"), 21, "'Frames: 4' but the file ends after 3 frame lines"),
        (lambda s: s.replace("Frames: 3", "Frames: 2"), 21, "more frame lines than 'Frames: 2'"),
        (lambda s: s.replace("Frames: 3", "Frames: 0")[: s.index("Frame Time") + 17], 17, "no frames ('Frames: 0')"),
        (lambda s: s.replace("Frame Time: 0.04", "Frame Time: 0"), 18, "Frame Time must be > 0 seconds"),
        (lambda s: s.replace("Frames: 3", "Frames 3"), 17, "expected 'Frames: N'"),
        (lambda s: s.replace("    }\n  }\n}\n", "    }\n  }\n"), 15, "unexpected end of the HIERARCHY in joint 'Hips'"),
        (lambda s: s.replace("    OFFSET 0 10 0\n", ""), 13, "joint 'Chest' (line 6) has no OFFSET"),
        (
            lambda s: s.replace("OFFSET 0 10 0", "OFFSET 0 10"),
            9,
            "expected 3 numbers for the OFFSET of Chest, got 'CHANNELS'",
        ),
        (lambda s: s.replace("MOTION\n", ""), None, "no MOTION section"),
        (lambda s: s.replace("  JOINT Chest", "  JIONT Chest"), 6, "unexpected 'JIONT' in joint 'Hips'"),
    ],
)
def test_bvh_errors(small_bvh, edit, line, message):
    with pytest.raises(MotionFormatError) as info:
        load_bvh(small_bvh(edit(SMALL_BVH)), scale=1.0)
    assert message in str(info.value)
    assert info.value.file == "small.bvh"
    assert info.value.line == line, str(info.value)


def test_bvh_scale_must_be_positive(small_bvh):
    with pytest.raises(ValueError, match="`scale` must be > 0"):
        load_bvh(small_bvh(), scale=-1.0)
