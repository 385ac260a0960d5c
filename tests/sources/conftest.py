"""Fixtures of the source tests: a short simulated clip, as a recording file."""

from __future__ import annotations

import pytest


@pytest.fixture(scope="session")
def walk(data_dir, tmp_path_factory):
    """Half a second of the held-out walk 02_01 through the simulated SR4000 (15 frames), saved.

    The SR4000's intrinsics (220, 220, 87.5, 71.5) are exact in float32, the precision of
    RealSense's stream profiles, so a RealSense recording of it carries them exactly.
    """
    from depthpose.body import load_body_model
    from depthpose.camera import SR4000
    from depthpose.motion.files import load_motion
    from depthpose.sim.sensor import sensor_preset
    from depthpose.sim.simulate import simulate_clip

    body = load_body_model(data_dir)
    motion = load_motion("02_01", body.rest_joints, data_dir=data_dir, fps=30).slice_time(0.0, 0.5)
    recording = simulate_clip(motion, body, SR4000, sensor_preset("sr4000"), seed=3)
    return recording, recording.save(tmp_path_factory.mktemp("walk") / "walk.npz")
