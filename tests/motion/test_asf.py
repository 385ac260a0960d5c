"""CMU ASF/AMC: parsing, the Acclaim forward kinematics, clear errors, the real clips."""

from __future__ import annotations

import numpy as np
import numpy.testing as npt
import pytest

from depthpose.motion.asf import asf_amc_motion, load_asf_amc, read_amc, read_asf
from depthpose.motion.clip import MotionFormatError

# Lengths in metres (`length 0.0254` makes the unit one metre).  Every bone hangs off the
# root, so its end is easy to work out by hand; each one tells a convention apart:
#   a: `axis 0 0 90` makes rx a turn about world +Y: rx 90 takes +Z to +X;
#   b: `dof rx ry` applies x first: Ry(90) Rx(90) takes +Y to +X (the other order gives +Z);
#   c: `axis 90 0 90 XYZ` is Rz(90) Rx(90), so rx is about +Y: +X goes to -Z (Rx Rz: about +Z, to +Y).
SMALL_ASF = """\
# a test skeleton
:version 1.10
:name small
:units
  mass 1.0
  length 0.0254
  angle deg
:documentation
  four bones
:root
   order TX TY TZ RX RY RZ
   axis XYZ
   position 0 0 0
   orientation 0 0 0
:bonedata
  begin
     id 1
     name a
     direction 0 0 1
     length 1
     axis 0 0 90 XYZ
    dof rx
    limits (-180.0 180.0)
  end
  begin
     id 2
     name b
     direction 0 1 0
     length 2
     axis 0 0 0 XYZ
    dof rx ry
    limits (-180.0 180.0)
           (-180.0 180.0)
  end
  begin
     id 3
     name c
     direction 1 0 0
     length 1
     axis 90 0 90 XYZ
    dof rx
  end
  begin
     id 4
     name fixed
     direction 0 -1 0
     length 0.5
     axis 0 0 0 XYZ
  end
:hierarchy
  begin
    root a b c
    root fixed
  end
"""

SMALL_AMC = """\
:FULLY-SPECIFIED
:DEGREES
1
root 1 2 3 0 0 0
a 90
b 90 90
c 90
2
root 0 0 0 90 90 0
a 0
b 0 0
c 0
"""


def line_of(text: str, fragment: str | int) -> int:
    """1-based number of the first line of ``text`` containing ``fragment`` (an int is a line number)."""
    if isinstance(fragment, int):
        return fragment
    return next(i for i, line in enumerate(text.splitlines(), start=1) if fragment in line)


@pytest.fixture
def small(tmp_path):
    def write(asf: str = SMALL_ASF, amc: str = SMALL_AMC):
        (tmp_path / "small.asf").write_text(asf)
        (tmp_path / "small.amc").write_text(amc)
        return tmp_path / "small.asf", tmp_path / "small.amc"

    return write


def test_small_skeleton_conventions(small):
    motion = load_asf_amc(*small(), fps=60.0)
    assert motion.bone_names == ("root", "a", "b", "c", "fixed")
    npt.assert_array_equal(motion.parents, [-1, 0, 0, 0, 0])
    assert motion.fps == 60.0 and motion.n_frames == 2
    npt.assert_allclose(motion.rest_tails, [[0, 0, 0], [0, 0, 1], [0, 2, 0], [1, 0, 0], [0, -0.5, 0]], atol=1e-12)
    root = np.array([1.0, 2.0, 3.0])
    npt.assert_allclose(motion.heads[0], np.tile(root, (5, 1)), atol=1e-12)
    npt.assert_allclose(motion.tails[0] - root, [[0, 0, 0], [1, 0, 0], [2, 0, 0], [0, 0, -1], [0, -0.5, 0]], atol=1e-12)
    # Frame 2: root RX 90 then RY 90 (x first): +Z -> -Y -> -Y, -Y -> -Z -> -X.
    npt.assert_allclose(motion.tails[1, [1, 4]], [[0, -1, 0], [-0.5, 0, 0]], atol=1e-12)


def test_rotations_carry_the_rest_bones(small):
    motion = load_asf_amc(*small())
    rest = motion.rest_tails - motion.rest_heads
    npt.assert_allclose(motion.tails - motion.heads, (motion.rotations @ rest[..., None])[..., 0], atol=1e-12)


def test_units_scale_lengths_and_translations(small):
    asf = SMALL_ASF.replace("length 0.0254", "length 0.45")
    motion = load_asf_amc(*small(asf=asf))
    unit = 0.0254 / 0.45
    npt.assert_allclose(motion.heads[0, 0], np.array([1, 2, 3]) * unit)
    npt.assert_allclose(np.linalg.norm(motion.rest_tails[2] - motion.rest_heads[2]), 2 * unit)


def test_radians(small):
    # The ASF angle unit applies to the axis angles too.
    asf = SMALL_ASF.replace("angle deg", "angle rad").replace("axis 0 0 90 XYZ", f"axis 0 0 {np.pi / 2} XYZ")
    amc = SMALL_AMC.replace(":DEGREES\n", "").replace("a 90", f"a {np.pi / 2}")
    motion = load_asf_amc(*small(asf=asf, amc=amc))
    npt.assert_allclose(motion.tails[0, 1] - motion.heads[0, 1], [1, 0, 0], atol=1e-12)


def test_parsed_fields(small):
    asf, _ = small()
    skeleton = read_asf(asf)
    assert [b.name for b in skeleton.bones] == ["a", "b", "c", "fixed"]
    assert skeleton.bones[1].dofs == ("rx", "ry")
    assert skeleton.bones[1].limits == ((-180.0, 180.0), (-180.0, 180.0))
    assert skeleton.bones[3].dofs == ()
    assert skeleton.root_order == ("TX", "TY", "TZ", "RX", "RY", "RZ")


@pytest.mark.parametrize(
    "edit, line_fragment, message",
    [
        (lambda s: s[: s.index(":bonedata")] + s[s.index(":hierarchy") :], None, "no :bonedata section"),
        (lambda s: s[: s.index("     length 2")], "name b", "unexpected end of file in :bonedata"),
        (
            lambda s: s.replace("direction 0 1 0", "direction 0 1"),
            "direction 0 1",
            "expected 3 values for the direction of b, got 2",
        ),
        (
            lambda s: s.replace("root a b c", "root a bx c"),
            "root a bx c",
            "hierarchy names bone 'bx', which is not in :bonedata",
        ),
        (
            lambda s: s.replace("    limits (-180.0 180.0)\n           (-180.0 180.0)\n", "    limits (-170 170)\n"),
            "limits (-170 170)",
            "bone 'b': expected 2 limits",
        ),
        (lambda s: s.replace("dof rx ry", "dof rx tx"), "dof rx tx", "dofs must be distinct rotations"),
        (
            lambda s: s.replace("    dof rx\n  end\n  begin\n     id 4", "    dof rx\n  begin\n     id 4"),
            42,
            "bone block opened at line 35 has no 'end'",
        ),
        (lambda s: s.replace("    root fixed\n", ""), None, "bones not reachable from the root in :hierarchy: fixed"),
        (lambda s: s.replace("length 1\n", "length one\n", 1), "length one", "the length of a: cannot read"),
        (lambda s: s.replace("axis 0 0 90 XYZ", "axis 0 0 90 XXZ"), "XXZ", "axis order must be a permutation"),
        (lambda s: s.replace(":hierarchy", ":hierarchies"), ":hierarchies", "unknown section ':hierarchies'"),
    ],
)
def test_asf_errors(small, edit, line_fragment, message):
    text = edit(SMALL_ASF)
    asf, _ = small(asf=text)
    with pytest.raises(MotionFormatError) as info:
        read_asf(asf)
    assert message in str(info.value)
    assert info.value.file == "small.asf"
    if line_fragment is not None:
        # The truncated file's error points at its last line.
        want = line_of(text, line_fragment) if "end of file" not in message else len(text.splitlines())
        assert info.value.line == want, str(info.value)


@pytest.mark.parametrize(
    "edit, line_fragment, message",
    [
        (lambda s: s.replace("a 90", "ax 90"), "ax 90", "bone 'ax' is not in skeleton small.asf"),
        (lambda s: s.replace("b 90 90", "b 90"), "b 90", "expected 2 values for b, got 1"),
        (lambda s: s[: s.index("c 0")], "root 0 0 0", "frame 2 (line 8) lacks c; a truncated file?"),
        (lambda s: s.replace("\n2\n", "\n3\n"), 8, "frame 3 follows frame 1; frame numbers must increase by one"),
        (lambda s: s.replace("c 90", "c 90\nfixed 0"), "fixed 0", "bone 'fixed' has no dofs in skeleton small.asf"),
        (lambda s: s.replace("c 90", "c ninety"), "c ninety", "values of c are not numbers"),
        (lambda s: s.replace("c 90", "c 90\na 1"), "a 1", "bone 'a' given twice in frame 1"),
        (lambda s: s.replace("1\nroot", "root", 1), "root 1 2 3", "'root' before the first frame number"),
        (lambda s: s.replace("\n2\n", "\n:DEGREES\n2\n"), 8, "keyword ':DEGREES' after the first frame"),
        (lambda s: ":FULLY-SPECIFIED\n", None, "no frames"),
    ],
)
def test_amc_errors(small, edit, line_fragment, message):
    text = edit(SMALL_AMC)
    asf, amc = small(amc=text)
    with pytest.raises(MotionFormatError) as info:
        read_amc(amc, read_asf(asf))
    assert message in str(info.value)
    if line_fragment is not None:
        want = line_of(text, line_fragment) if "truncated" not in message else len(text.splitlines())
        assert info.value.line == want, str(info.value)


def test_motion_format_error_is_a_value_error():
    error = MotionFormatError("/some/dir/02_01.amc", 57, "expected 3 values for lfemur, got 2")
    assert isinstance(error, ValueError)
    assert str(error) == "02_01.amc line 57: expected 3 values for lfemur, got 2"
    assert str(MotionFormatError("x.asf", None, "no :bonedata section")) == "x.asf: no :bonedata section"


# ---------------------------------------------------------------------------------------
# The real CMU data


def test_walk_bone_lengths_are_the_asf_lengths(walk, skeleton02):
    lengths = np.linalg.norm(walk.tails - walk.heads, axis=-1)  # (T, B)
    npt.assert_allclose(
        lengths[:, 1:], np.broadcast_to([b.length for b in skeleton02.bones], lengths[:, 1:].shape), rtol=0, atol=1e-9
    )
    npt.assert_allclose(lengths[:, 0], 0.0, atol=1e-12)
    # Every bone starts where its parent ends.
    npt.assert_allclose(walk.heads[:, 1:], walk.tails[:, walk.parents[1:]], atol=1e-12)
    # lfemur: 7.59371 ASF units of inches / 0.45.
    assert skeleton02.bones[skeleton02.index["lfemur"]].length == pytest.approx(7.59371 * 0.0254 / 0.45)


def test_walk_is_upright_forward_on_the_floor_left_is_left(walk):
    i = walk.bone_index
    root = walk.heads[:, 0]
    travel = root[-1] - root[0]
    travel[1] = 0.0
    assert np.linalg.norm(travel) > 2.5  # 343 frames = 2.9 s of walking
    heading = travel / np.linalg.norm(travel)
    # The body faces its walking direction (rest facing +Z turned by the root rotation).
    facing = walk.rotations[:, 0] @ np.array([0.0, 0.0, 1.0])
    assert np.all(facing @ heading > 0.85)
    # Upright: head well above the root, which is well above the feet.
    head = walk.tails[:, i("head")]
    toes = walk.tails[:, [i("ltoes"), i("rtoes")]]
    assert np.all(head[:, 1] - root[:, 1] > 0.5)
    assert np.all(root[:, 1] > 0.8)
    # The feet touch the floor at y = 0 and never go through it by more than a centimetre.
    lowest = toes[:, :, 1].min(axis=1)
    assert lowest.min() > -0.01
    assert np.median(lowest) < 0.05
    # Left is left: the left shoulder is on the walker's left (up x heading).
    left = np.cross([0.0, 1.0, 0.0], heading)
    shoulders = walk.heads[:, i("lhumerus")] - walk.heads[:, i("rhumerus")]
    assert np.all(shoulders @ left > 0.2)


def test_rest_pose_frame(walk):
    i = walk.bone_index
    npt.assert_allclose(walk.rest_heads[0], 0.0)
    hip = walk.rest_tails[i("lfemur")] - walk.rest_heads[i("lfemur")]
    assert hip[0] > 0 and hip[1] < 0  # lfemur points to +X and down
    toes = walk.rest_tails[i("ltoes")] - walk.rest_heads[i("ltoes")]
    assert toes[2] > 0.99 * np.linalg.norm(toes)  # the feet point along +Z


def test_real_file_errors(cmu_dir, tmp_path, skeleton02):
    lines = (cmu_dir / "02_01.amc").read_text().splitlines()
    bad = tmp_path / "02_01.amc"
    # Cut inside frame 100: its last bones are missing.
    start = lines.index("100")
    bad.write_text("\n".join(lines[: start + 10]) + "\n")
    with pytest.raises(MotionFormatError, match=rf"02_01.amc line {start + 10}: frame 100 \(line {start + 1}\) lacks"):
        read_amc(bad, skeleton02)
    renamed = list(lines)
    k = next(n for n, line in enumerate(lines) if line.startswith("lfemur "))
    renamed[k] = renamed[k].replace("lfemur", "lfemurx")
    bad.write_text("\n".join(renamed) + "\n")
    with pytest.raises(MotionFormatError, match=rf"02_01.amc line {k + 1}: bone 'lfemurx' is not in skeleton 02.asf"):
        read_amc(bad, skeleton02)


def test_asf_amc_motion_takes_parsed_inputs(walk, walk_clip, skeleton02):
    again = asf_amc_motion(skeleton02, walk_clip, fps=30.0, source="walk")
    assert again.fps == 30.0 and again.source == "walk"
    npt.assert_array_equal(again.heads, walk.heads)
    assert walk_clip.n_frames == 343 and walk_clip.frame_numbers[0] == 1
