"""Simulated depth recordings: skinned actors, posed by motion clips, in a static scene.

An actor may differ from the tracking model (another mesh, per-bone scales, placement and
turn), so that tracking is tested the way it is used: on a person whose body is not the
model's.  Several actors share one scene (issue 13, "The simulator renders several actors"):
each has its own body, motion and placement (a place, or a straight path across the room),
all are rendered into one depth image per frame, and the sensor is applied once.  Ground
truth is each actor's 20 joints in the camera frame and the share of its pixels seen.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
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
    """Where the actor stands in the camera frame, and where it goes.

    The clip's root trajectory is centred on ``(lateral_m, ., distance_m)`` over the frames
    simulated and turned so that the actor's mean facing looks at the camera, then turned
    further by ``turn_deg`` (positive: to the actor's left, seen from above).  With
    ``to_lateral_m`` or ``to_distance_m`` the centre moves on a straight line, at constant
    speed, from ``(lateral_m, distance_m)`` at the first frame to ``(to_lateral_m,
    to_distance_m)`` at the last (one left out stays), on top of the clip's own root motion.
    """

    distance_m: float = 3.2  # the SR4000 sees the whole body (feet to head) from ~3 m
    lateral_m: float = 0.0
    turn_deg: float = 0.0
    to_lateral_m: float | None = None
    to_distance_m: float | None = None

    def __post_init__(self) -> None:
        for name in ("distance_m", "to_distance_m"):
            value = getattr(self, name)
            if value is not None and not (math.isfinite(value) and value > 0.5):
                raise ValueError(f"`{name}` must be > 0.5 m, got {value!r}")
        for name in ("lateral_m", "turn_deg", "to_lateral_m"):
            value = getattr(self, name)
            if value is not None and not math.isfinite(value):
                raise ValueError(f"`{name}` must be finite, got {value!r}")

    def centres(self, n_frames: int) -> np.ndarray:
        """(n_frames, 2) the centre's lateral and distance at each frame, metres."""
        start = np.array([self.lateral_m, self.distance_m])
        end = np.array(
            [
                self.lateral_m if self.to_lateral_m is None else self.to_lateral_m,
                self.distance_m if self.to_distance_m is None else self.to_distance_m,
            ]
        )
        s = np.linspace(0.0, 1.0, n_frames) if n_frames > 1 else np.zeros(1)
        return start + s[:, None] * (end - start)


@dataclass(frozen=True, eq=False)
class Performer:
    """One actor of a simulated scene: a body, the motion it performs and where."""

    body: BodyModel
    motion: Motion
    placement: Placement = Placement()

    def describe(self) -> dict:
        """The performer as recording metadata (standard JSON values)."""
        return {"actor": self.body.name, "motion": self.motion.source, "placement": asdict(self.placement)}


def place_motion(motion: Motion, actor: BodyModel, scene: Scene, placement: Placement) -> tuple[np.ndarray, np.ndarray]:
    """The clip's poses moved into the camera frame (root positions, rotations): turned to face
    the camera, placed on the floor of the level frame along the placement's path, then into the
    camera's (its pitch)."""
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
    path = placement.centres(motion.n_frames)
    root[:, 0] += path[:, 0]
    root[:, 2] += path[:, 1]
    # Vertical: the clip's lowest vertex sits on the floor.
    lowest = min(float(actor.skin(r, rot)[:, 1].min()) for r, rot in zip(root[::5], rotations[::5]))
    root[:, 1] += scene.floor_y + SOLE_CLEARANCE_M - lowest
    # Into the camera frame of a camera that looks down (none: the same frame).
    turn = scene.level_to_camera
    root = root @ turn.T
    rotations[:, 0] = turn @ rotations[:, 0]
    return root, rotations


def simulate_actors(
    performers: Sequence[Performer],
    camera: Intrinsics,
    sensor: SensorModel,
    *,
    scene: Scene = Scene(),
    seed: int = 0,
    meta: dict | None = None,
    progress=None,
) -> Recording:
    """Render every frame of several actors in one scene as ``sensor`` would see it, with
    ground truth per person.

    Each frame, every actor is rendered alone; the scene's depth is the nearest surface per
    pixel of the actors and the room, and the sensor is applied to it once (one noise draw
    per frame, whatever the number of actors).  The recording carries the background frame
    (the empty scene through the same sensor), each actor's 20 joints per frame
    (``people_joints``; ``joints`` is the first actor's) and each actor's visible share per
    frame (``people_visible``: of the pixels it covers alone, those where it is the nearest
    surface; NaN when it covers none, out of view).  The motions must have the same frame
    rate and number of frames.  ``progress``, if given, is called with the number of frames
    done after each frame.
    """
    if not performers:
        raise ValueError("`performers` is empty: no actor to simulate")
    first = performers[0].motion
    for k, p in enumerate(performers):
        if (p.motion.n_frames, p.motion.fps) != (first.n_frames, first.fps):
            raise ValueError(
                f"actor {k} ({p.body.name}) moves for {p.motion.n_frames} frames at {p.motion.fps:g} fps, "
                f"actor 0 for {first.n_frames} at {first.fps:g}: cut the motions to the same frames"
            )
    rng = np.random.default_rng(seed)
    poses = [place_motion(p.motion, p.body, scene, p.placement) for p in performers]
    background = sensor.apply(scene.background_depth(camera), rng)
    n, people = first.n_frames, len(performers)
    depth = np.empty((n,) + camera.shape, dtype=np.uint16)
    visible = np.empty((n, people), dtype=np.float32)
    alone = np.empty((people,) + camera.shape, dtype=np.float32)
    nearest = np.empty(camera.shape, dtype=np.float32)
    for t in range(n):
        for k, (p, (root, rotations)) in enumerate(zip(performers, poses)):
            render_depth(p.body.skin(root[t], rotations[t]), p.body.triangles, camera, out=alone[k])
        scene.compose(np.min(alone, axis=0, out=nearest), camera, out=nearest)
        covered = np.count_nonzero(np.isfinite(alone), axis=(1, 2))
        seen = np.count_nonzero(alone == nearest, axis=(1, 2))
        with np.errstate(invalid="ignore", divide="ignore"):
            visible[t] = np.where(covered > 0, seen / covered, np.nan)
        depth[t] = sensor.apply(nearest, rng)
        if progress is not None:
            progress(t + 1)
    description = {
        **performers[0].describe(),
        "fps": first.fps,
        "seed": seed,
        "scene": asdict(scene),
        "sensor": {k: v for k, v in sensor.to_dict().items() if k != "camera"},
        "people": [p.describe() for p in performers],
    }
    description.update(meta or {})
    return Recording(
        depth=depth,
        timestamps=first.times(),
        intrinsics=camera,
        background=background,
        people_joints=np.stack(
            [p.body.kinect_joints(root, rotations) for p, (root, rotations) in zip(performers, poses)], axis=1
        ).astype(np.float32),
        people_visible=visible,
        people_names=tuple(p.body.name for p in performers),
        meta=description,
    )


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
    """Render every frame of ``motion`` as ``sensor`` would see it, with ground truth: the
    one-actor case of :func:`simulate_actors`."""
    return simulate_actors(
        [Performer(actor, motion, placement)], camera, sensor, scene=scene, seed=seed, meta=meta, progress=progress
    )
