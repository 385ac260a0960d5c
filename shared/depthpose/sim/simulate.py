"""Simulated depth recordings: a skinned actor, posed by a motion clip, in a static scene.

The actor may differ from the tracking model (another mesh, per-bone scales, placement
and turn), so that tracking is tested the way it is used: on a person whose body is not
the model's.  Ground truth is the actor's 20 joints in the camera frame.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from depthpose.body import BodyModel
from depthpose.camera import Intrinsics
from depthpose.geometry import rotation_about
from depthpose.motion.clip import Motion
from depthpose.recording import Recording
from depthpose.sim.render import render_depth
from depthpose.sim.scene import Scene
from depthpose.sim.sensor import SensorModel
from depthpose.tracker.normalise import facing_direction

#: The lowest point of the actor over a clip rests this far above the floor (metres):
#: mocap feet markers float a little, and a sole exactly on the floor would merge with it.
SOLE_CLEARANCE_M = 0.005


@dataclass(frozen=True)
class Placement:
    """Where the actor stands in the camera frame.

    The clip's root trajectory is centred on ``(lateral_m, ., distance_m)`` over the frames
    simulated and turned so that the actor's mean facing looks at the camera, then turned
    further by ``turn_deg`` (positive: to the actor's left, seen from above).
    """

    distance_m: float = 3.2  # the SR4000 sees the whole body (feet to head) from ~3 m
    lateral_m: float = 0.0
    turn_deg: float = 0.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.distance_m) and self.distance_m > 0.5):
            raise ValueError(f"`distance_m` must be > 0.5 m, got {self.distance_m!r}")
        if not (math.isfinite(self.lateral_m) and math.isfinite(self.turn_deg)):
            raise ValueError(f"`lateral_m` and `turn_deg` must be finite, got {self.lateral_m!r}, {self.turn_deg!r}")


def place_motion(motion: Motion, actor: BodyModel, scene: Scene, placement: Placement) -> tuple[np.ndarray, np.ndarray]:
    """The clip's poses moved into the camera frame (root positions, rotations): turned to face
    the camera, placed on the floor of the level frame, then into the camera's (its pitch)."""
    joints = motion.joint_positions(actor.rest_joints)
    facing = facing_direction(joints)  # (T, 3) horizontal unit vectors
    mean = facing[:, [0, 2]].sum(axis=0)
    heading = math.atan2(mean[0], mean[1])  # angle of the mean facing about +Y from +Z
    # Turn so that the facing becomes -Z (towards the camera), then by turn_deg.
    yaw = rotation_about("y", math.pi - heading + math.radians(placement.turn_deg))
    centre = motion.root_position.mean(axis=0)
    root = (motion.root_position - centre) @ yaw.T
    rotations = motion.rotations.copy()
    rotations[:, 0] = yaw @ motion.rotations[:, 0]
    root[:, 0] += placement.lateral_m
    root[:, 2] += placement.distance_m
    # Vertical: the clip's lowest vertex sits on the floor.
    lowest = min(float(actor.skin(r, rot)[:, 1].min()) for r, rot in zip(root[::5], rotations[::5]))
    root[:, 1] += scene.floor_y + SOLE_CLEARANCE_M - lowest
    # Into the camera frame of a camera that looks down (none: the same frame).
    turn = scene.level_to_camera
    root = root @ turn.T
    rotations[:, 0] = turn @ rotations[:, 0]
    return root, rotations


def simulate_clip(
    motion: Motion,
    actor: BodyModel,
    camera: Intrinsics,
    sensor: SensorModel,
    *,
    scene: Scene = Scene(),
    placement: Placement = Placement(),
    seed: int = 0,
    meta: dict | None = None,
    progress=None,
) -> Recording:
    """Render every frame of ``motion`` as ``sensor`` would see it, with ground truth.

    The recording carries the background frame (the empty scene through the same sensor)
    and the actor's 20 joints per frame.  ``progress``, if given, is called with the number
    of frames done after each frame.
    """
    rng = np.random.default_rng(seed)
    root, rotations = place_motion(motion, actor, scene, placement)
    background = sensor.apply(scene.background_depth(camera), rng)
    depth = np.empty((motion.n_frames,) + camera.shape, dtype=np.uint16)
    actor_depth = np.empty(camera.shape, dtype=np.float32)
    for t in range(motion.n_frames):
        vertices = actor.skin(root[t], rotations[t])
        render_depth(vertices, actor.triangles, camera, out=actor_depth)
        depth[t] = sensor.apply(scene.compose(actor_depth, camera, out=actor_depth), rng)
        if progress is not None:
            progress(t + 1)
    description = {
        "motion": motion.source,
        "fps": motion.fps,
        "actor": actor.name,
        "seed": seed,
        "placement": asdict(placement),
        "scene": asdict(scene),
        "sensor": {k: v for k, v in sensor.to_dict().items() if k != "camera"},
    }
    description.update(meta or {})
    return Recording(
        depth=depth,
        timestamps=motion.times(),
        intrinsics=camera,
        background=background,
        joints=actor.kinect_joints(root, rotations).astype(np.float32),
        meta=description,
    )
