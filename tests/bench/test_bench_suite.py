"""The evaluation suite's definition: its split, what it covers, its placements, its losses, its
sequences of two people."""

import re

import numpy as np
import pytest

from depthpose.bench import suite as suite_module
from depthpose.bench.suite import (
    ACTORS,
    FULL_SUITE,
    OWN_BODY_SUITE,
    PEOPLE_SUITE,
    QUICK_OWN_BODY_SUITE,
    QUICK_PEOPLE_SUITE,
    QUICK_SUITE,
    TILTED_SUITE,
    Actor,
    Loss,
    PersonSpec,
    SequenceSpec,
    check_split,
    framing,
    sequence_motion,
    simulate_sequence,
)
from depthpose.body import ACTOR_MESHES, load_body_model
from depthpose.camera import CAMERA_PRESETS
from depthpose.motion.files import load_motion
from depthpose.tracker.database_build import EVALUATION_CLIPS, database_clips


def test_the_suites_use_only_held_out_clips_and_the_split_is_checked(database_claiming):
    for specs in (
        FULL_SUITE,
        QUICK_SUITE,
        OWN_BODY_SUITE,
        QUICK_OWN_BODY_SUITE,
        FULL_SUITE + OWN_BODY_SUITE,
        PEOPLE_SUITE,
    ):
        assert {c for s in specs for c in s.clips} <= set(EVALUATION_CLIPS)
        check_split(specs, database_claiming(("01_02", "02_02")))
    with pytest.raises(ValueError, match=r"holds clip\(s\) 02_05 .*punch-a"):
        check_split(FULL_SUITE, database_claiming(("02_02", "02_05")))
    with pytest.raises(
        ValueError, match=r"holds clip\(s\) 02_08 of the evaluation suite \(sequences people-side-by-side\)"
    ):
        check_split(PEOPLE_SUITE, database_claiming(("02_08",)))  # the clip of the second person
    twice = (FULL_SUITE[0], FULL_SUITE[0])
    with pytest.raises(ValueError, match="unique"):
        check_split(twice, database_claiming(("02_02",)))


def test_the_default_database_clips_leave_the_suite_out(data_dir):
    assert not {c for s in FULL_SUITE + OWN_BODY_SUITE + PEOPLE_SUITE for c in s.clips} & set(database_clips(data_dir))


def test_the_full_suite_covers_what_the_issue_asks():
    tags = {t for s in FULL_SUITE + OWN_BODY_SUITE + PEOPLE_SUITE for t in s.tags}
    documented = set(re.findall(r"^``([\w-]+)`` {2,}", suite_module.__doc__, flags=re.MULTILINE))
    assert (
        tags
        == documented
        == {
            "walk",
            "arms",
            "fast",
            "turn",
            "occlusion",
            "camera",
            "actor",
            "noise",
            "recovery",
            "own-body",
            "tilt",
            "people",
        }
    )
    pitches = sorted(s.scene.pitch_deg for s in FULL_SUITE if "tilt" in s.tags)
    assert pitches == [10.0, 20.0, 30.0] and any(s.scene.roll_deg for s in FULL_SUITE)
    for specs in (FULL_SUITE, OWN_BODY_SUITE):
        assert {s.camera for s in specs} == set(CAMERA_PRESETS)
        assert {s.heavy_noise for s in specs} == {False, True}
        assert {45, -45, 90} <= {s.placement.turn_deg for s in specs}
        assert {s.loss.kind for s in specs if s.loss} == {"garbage", "jump"}
    names = [s.name for s in FULL_SUITE + OWN_BODY_SUITE]
    assert len(set(names)) == len(names)


def test_no_default_sequence_is_on_the_tracking_models_own_body():
    """The default suite: other meshes, statures over 1.55-1.95 m, other proportions; each sequence
    is a sequence of the own-body set (the suite of 2026-12-17) on another actor, the case unchanged."""
    assert not any(s.own_body for s in FULL_SUITE + QUICK_SUITE)
    assert all("actor" in s.tags and "own-body" not in s.tags for s in FULL_SUITE)
    assert {s.actor.mesh for s in FULL_SUITE} == {"base", "female1605", "proxy741"} == set(ACTOR_MESHES) - {"male1591"}
    heights = sorted({s.actor.height_m for s in FULL_SUITE})
    assert heights[0] == 1.55 and heights[-1] == 1.95 and len(heights) >= 12
    factors = {
        (suite_module._part(j for j, g in s.actor.bone_scales if g == f), f)
        for s in FULL_SUITE
        for f in {f for _, f in s.actor.bone_scales}
    }
    for part in ("arms", "legs", "torso"):
        off = [f - 1 for p, f in factors if p == part]
        assert min(off) <= -0.05 and max(off) >= 0.05 and max(map(abs, off)) <= 0.12 + 1e-9, part
    assert len(OWN_BODY_SUITE) == len(FULL_SUITE) - len(TILTED_SUITE) == 41
    assert FULL_SUITE[41:] == TILTED_SUITE and all(s.scene.pitch_deg > 0 for s in TILTED_SUITE)
    for own, other in zip(OWN_BODY_SUITE, FULL_SUITE):
        assert other.name.startswith(own.name.split("-")[0]) and other.name.endswith(other.actor.mesh)
        assert (
            own.clip,
            own.start_s,
            own.duration_s,
            own.camera,
            own.heavy_noise,
            own.scene,
            own.loss,
            own.covers,
            own.placement.turn_deg,
        ) == (
            other.clip,
            other.start_s,
            other.duration_s,
            other.camera,
            other.heavy_noise,
            other.scene,
            other.loss,
            other.covers,
            other.placement.turn_deg,
        )


def test_the_own_body_set_is_the_suite_as_it_was():
    """41 sequences, 4,767 frames, 33 on the model's own body: its names (hence seeds) and windows kept."""
    assert sum(s.own_body for s in OWN_BODY_SUITE) == 33
    assert sum(round(30 * s.duration_s) for s in OWN_BODY_SUITE) == 4767
    assert [s.name for s in OWN_BODY_SUITE if not s.own_body] == [
        "punch-female",
        "sword-proxy741",
        "jump-female",
        "punch-proxy741-kinect-half",
        "punch-small",
        "jump-tall",
        "sword-long-arms",
        "walk-long-legs",
    ]
    walk, small = OWN_BODY_SUITE[0], next(s for s in OWN_BODY_SUITE if s.name == "punch-small")
    assert (walk.name, walk.actor, walk.noise_seed, walk.placement.distance_m) == ("walk", Actor(), 2375121493, 3.95)
    assert small.description == "02_05 5-10 s, sr4000, male1591 x0.9"
    assert all(s.tags[-1] == "own-body" for s in OWN_BODY_SUITE if s.own_body)


def test_the_quick_suites_are_short_cuts_of_the_full_ones():
    for quick, full_suite in ((QUICK_SUITE, FULL_SUITE), (QUICK_OWN_BODY_SUITE, OWN_BODY_SUITE)):
        full = {s.name: s for s in full_suite}
        assert {t for s in quick for t in s.covers} == {t for s in full_suite for t in s.covers}
        for s in quick:
            f = full[s.name]
            assert s.duration_s <= min(2.0, f.duration_s)
            assert (s.clip, s.start_s, s.camera, s.actor) == (f.clip, f.start_s, f.camera, f.actor)
            assert s.noise_seed == f.noise_seed
            if s.loss:
                assert 0 < s.loss.at_s < s.duration_s
    assert {s.actor.mesh for s in QUICK_SUITE} == {"base", "female1605", "proxy741"}
    assert {t for s in QUICK_SUITE for t in s.tags} == {t for s in FULL_SUITE + OWN_BODY_SUITE for t in s.tags} - {
        "own-body"
    }
    assert suite_module.suite(quick=True) is QUICK_SUITE and suite_module.suite() is FULL_SUITE
    assert suite_module.suite(actors="own") is OWN_BODY_SUITE
    assert suite_module.suite(quick=True, actors="all") == QUICK_SUITE + QUICK_OWN_BODY_SUITE
    with pytest.raises(ValueError, match="`actors` must be one of other, own, all"):
        suite_module.suite(actors="mine")


def test_sequence_and_loss_definitions_are_checked():
    with pytest.raises(ValueError, match="kind"):
        Loss("teleport", 1.0)
    with pytest.raises(ValueError, match="skip_s"):
        Loss("jump", 1.0)
    with pytest.raises(ValueError, match="past the end"):
        SequenceSpec("x", "02_05", 0.0, 1.0, ("recovery",), loss=Loss("garbage", 2.0))
    with pytest.raises(ValueError, match="camera"):
        SequenceSpec("x", "02_05", 0.0, 1.0, ("arms",), camera="webcam")
    with pytest.raises(ValueError, match="bone_scales"):
        Actor(bone_scales=(("Tail", 1.1),))
    with pytest.raises(ValueError, match="`mesh` must be one of male1591, female1605, proxy741, base, got 'robot'"):
        Actor("robot")
    for bad in (0.0, -1.6, float("inf")):
        with pytest.raises(ValueError, match="height_m"):
            Actor("base", bad)
    with pytest.raises(ValueError, match="follow from the actor"):
        SequenceSpec("x", "02_05", 0.0, 1.0, ("arms", "own-body"))
    spec = SequenceSpec(
        "x", "02_05", 0.0, 1.0, ("arms",), actor=Actor(bone_scales=(("HandLeft", 1.1),)), heavy_noise=True
    )
    assert "HandLeft x1.1" in spec.description and "heavy noise" in spec.description
    assert spec.tags == ("arms", "actor")
    assert SequenceSpec("y", "02_05", 0.0, 1.0, ("arms",)).tags == ("arms", "own-body")
    assert ACTORS[0].label == "base 1.62 m, arms x1.08" and Actor("proxy741", 1.55).label == "proxy741 1.55 m"
    assert Actor().label == "male1591 (own body)"


def test_every_actor_of_the_suite_has_its_stature(meshes):
    for actor in {s.actor for s in FULL_SUITE}:
        body = actor.body(meshes[actor.mesh])
        assert abs(body.stature - actor.height_m) < 0.01, actor.label
    with pytest.raises(ValueError, match="`mesh_model` must be the 'base' model"):
        ACTORS[0].body(meshes["male1591"])


@pytest.fixture(scope="module")
def meshes(data_dir):
    return {name: load_body_model(data_dir, name) for name in ACTOR_MESHES}


@pytest.mark.parametrize("specs", [FULL_SUITE, OWN_BODY_SUITE, PEOPLE_SUITE], ids=["default", "own-body", "people"])
def test_every_full_sequence_keeps_the_actor_in_view(meshes, data_dir, specs):
    """All 20 true joints in the image and before the wall in every frame (as in every sequence of the
    suite of 2026-12-17), the taller and shorter actors too."""
    shares = {s.name: framing(s, meshes, data_dir=data_dir) for s in specs}
    assert min(shares.values()) == 1.0, {n: v for n, v in shares.items() if v < 1.0}


def test_the_two_person_sequences():
    """Side by side, crossing, one hidden behind the other; on other bodies, each person alone the same
    window, room and noise; the quick suite takes the crossing whole."""
    assert [s.name for s in PEOPLE_SUITE] == ["people-side-by-side", "people-crossing", "people-occlusion"]
    assert all(len(s.people) == 2 and "people" in s.tags and not s.own_body for s in PEOPLE_SUITE)
    assert QUICK_PEOPLE_SUITE == PEOPLE_SUITE[1:2] and PEOPLE_SUITE[1].name == "people-crossing"
    crossing = PEOPLE_SUITE[1]
    assert crossing.description.endswith("with base 1.88 m, torso x0.92 (02_05 0-2.8 s)")
    alone = crossing.alone(1)
    assert (alone.name, alone.clip, alone.start_s, alone.actor, alone.placement, alone.others) == (
        "people-crossing/alone-1",
        "02_05",
        0.0,
        ACTORS[3],
        crossing.others[0].placement,
        (),
    )
    assert alone.noise_seed == crossing.alone(0).noise_seed == crossing.noise_seed and alone.covers == ("walk",)
    assert crossing.alone(0).people == crossing.people[:1]
    assert suite_module.people_suite() is PEOPLE_SUITE and suite_module.people_suite(quick=True) is QUICK_PEOPLE_SUITE
    assert suite_module.people_suite(actors="own") == () and suite_module.people_suite(actors="all") is PEOPLE_SUITE
    with pytest.raises(ValueError, match="when and only when `others` are given"):
        SequenceSpec("x", "02_05", 0.0, 1.0, ("people",))
    with pytest.raises(ValueError, match="when and only when `others` are given"):
        SequenceSpec("x", "02_05", 0.0, 1.0, ("arms",), others=crossing.others)
    with pytest.raises(ValueError, match="no injected loss"):
        SequenceSpec("x", "02_05", 0.0, 1.0, ("people",), others=crossing.others, loss=Loss("garbage", 0.5))
    with pytest.raises(ValueError, match="`start_s` must be >= 0"):
        PersonSpec("02_05", -1.0)


def test_injected_losses(meshes, data_dir):
    body = meshes["male1591"]
    base = SequenceSpec("loss-test", "02_05", 1.0, 0.5, ("recovery",))
    clean = simulate_sequence(base, meshes, data_dir=data_dir)
    garbage = simulate_sequence(
        SequenceSpec("loss-test", "02_05", 1.0, 0.5, ("recovery",), loss=Loss("garbage", 0.2)),
        meshes,
        data_dir=data_dir,
    )
    k = 6
    assert len(garbage) == len(clean) == 15
    others = np.arange(15) != k
    assert np.array_equal(garbage.depth[others], clean.depth[others])  # same seed: only frame k differs
    assert np.array_equal(garbage.joints, clean.joints)
    frame = garbage.depth[k].astype(int)
    assert frame.min() >= 500 and frame.max() <= 4500 and frame.std() > 500  # random readings everywhere
    jump_spec = SequenceSpec("loss-test", "02_05", 1.0, 0.5, ("recovery",), loss=Loss("jump", 0.2, skip_s=1.0))
    motion = sequence_motion(jump_spec, body.rest_joints, data_dir=data_dir)
    steps = np.linalg.norm(np.diff(motion.joint_positions(body.rest_joints), axis=0), axis=-1).mean(axis=1)
    assert motion.n_frames == 15
    assert int(np.argmax(steps)) == k - 1 and steps[k - 1] > 3 * np.median(steps)  # the jump: frame 5 -> 6


def test_sequence_motion_is_the_clip_window_at_30_fps(meshes, data_dir):
    body = meshes["female1605"]
    spec = SequenceSpec("window", "02_04", 1.0, 1.5, ("fast",), actor=Actor("female1605"))
    got = sequence_motion(spec, body.rest_joints, data_dir=data_dir)
    want = load_motion("02_04", body.rest_joints, data_dir=data_dir, fps=30).slice_time(1.0, 1.5)
    assert got.n_frames == 45 and got.fps == 30
    np.testing.assert_array_equal(got.rotations, want.rotations)
    np.testing.assert_array_equal(got.root_position, want.root_position)
