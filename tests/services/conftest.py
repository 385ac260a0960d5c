"""Fixtures of the service tests: a small pose database and two short simulated clips."""

from __future__ import annotations

from pathlib import Path

import pytest


@pytest.fixture(scope="session")
def body(data_dir):
    from depthpose.body import load_body_model

    return load_body_model(data_dir)


@pytest.fixture(scope="session")
def small_db(body, data_dir, tmp_path_factory) -> Path:
    """A small pose database (one clip outside the evaluation split), as a file."""
    from depthpose.tracker.database_build import build_database_from_clips

    return build_database_from_clips(["02_02"], body, data_dir=data_dir).save(
        tmp_path_factory.mktemp("db") / "small.npz"
    )


def simulated_clip(
    body, data_dir, path: Path, *, seconds: float, seed: int, turn_deg: float = 0.0, pitch_deg: float = 0.0
) -> Path:
    """The boxing clip's first seconds through the SR4000, saved at ``path`` (``pitch_deg``: the
    camera 1.6 m up looking down, the actor 3.5 m away)."""
    from depthpose.camera import SR4000
    from depthpose.motion.files import load_motion
    from depthpose.sim.scene import Scene
    from depthpose.sim.sensor import sensor_preset
    from depthpose.sim.simulate import Placement, simulate_clip

    motion = load_motion("02_05", body.rest_joints, data_dir=data_dir, fps=30).slice_time(0.0, seconds)
    scene = Scene(floor_y=-1.6, pitch_deg=pitch_deg) if pitch_deg else Scene()
    placement = Placement(distance_m=3.5, turn_deg=turn_deg) if pitch_deg else Placement(turn_deg=turn_deg)
    recording = simulate_clip(
        motion, body, SR4000, sensor_preset("sr4000"), seed=seed, placement=placement, scene=scene
    )
    recording.save(path)
    return path


@pytest.fixture(scope="session")
def clips(body, data_dir, tmp_path_factory) -> tuple[Path, Path]:
    """Two different short simulated clips (another noise seed and turn), as recording files."""
    folder = tmp_path_factory.mktemp("clips")
    return (
        simulated_clip(body, data_dir, folder / "a.npz", seconds=0.7, seed=3),
        simulated_clip(body, data_dir, folder / "b.npz", seconds=0.7, seed=4, turn_deg=25.0),
    )


@pytest.fixture(scope="session")
def tilted_clip(body, data_dir, tmp_path_factory) -> Path:
    """A short clip of a camera looking down 15 degrees (the features stage levels it)."""
    return simulated_clip(
        body, data_dir, tmp_path_factory.mktemp("tilted") / "t.npz", seconds=0.5, seed=5, pitch_deg=15.0
    )


@pytest.fixture(scope="session")
def two_people_clip(data_dir, tmp_path_factory) -> Path:
    """Two actors side by side 0.9 m apart, 3 m from a Kinect at half resolution (female1605
    boxing to the camera's left, the base mesh walking on the spot to its right), 0.5 s."""
    from depthpose.body import load_body_model
    from depthpose.camera import KINECT_HALF
    from depthpose.motion.files import load_motion
    from depthpose.sim.sensor import sensor_preset
    from depthpose.sim.simulate import Performer, Placement, simulate_actors

    performers = []
    for mesh, clip, lateral in (("female1605", "02_05", 0.45), ("base", "02_01", -0.45)):
        actor = load_body_model(data_dir, mesh)
        motion = load_motion(clip, actor.rest_joints, data_dir=data_dir, fps=30).slice_time(0.0, 0.5)
        performers.append(Performer(actor, motion, Placement(3.0, lateral_m=lateral)))
    recording = simulate_actors(performers, KINECT_HALF, sensor_preset("kinect-half"), seed=6)
    return recording.save(tmp_path_factory.mktemp("two-people") / "two.npz")
