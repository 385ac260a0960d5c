"""The fixed evaluation suite: simulated sequences from held-out CMU clips (paper Sect. 4).

The paper evaluates on the benchmark of Ganapathi et al. (CVPR 2010): 28 SR4000 sequences
with mocap markers.  We have no real recordings with ground truth, so the suite renders
motion capture through the simulator (:func:`depthpose.sim.simulate.simulate_actors`) and
compares the tracker with the actor's true joints.

The split is part of the suite's definition: every sequence comes from one of
:data:`~depthpose.tracker.database.EVALUATION_CLIPS`, the clips the default pose database
leaves out, and :func:`check_split` refuses a database that holds any clip of the suite.

No inverse crime by default: the actors of the default suite (:data:`FULL_SUITE`) are bodies
other than the tracking model (``male1591`` at its own 1.66 m).  Each is an :class:`Actor`: a
mesh (the MakeHuman base mesh itself, ``base``, 13,380 vertices; the proxies ``female1605`` and
``proxy741``), a stature (1.55-1.95 m) and per-bone proportions (arms, legs or torso 5-12 %
longer or shorter), shown as e.g. ``base 1.62 m, arms x1.08``.  The suite is the own-body set
(:data:`OWN_BODY_SUITE`, the suite as it was up to 2026-12-17, 41 sequences) with every
sequence on another actor, and three sequences of a tilted camera (:data:`TILTED_SUITE`): the
33 on the model's own body take :data:`ACTORS` in turn (the
three meshes in turn, statures and proportions spread), the 8 of other actors the extremes
(statures from 1.55 to 1.95 m, proportions up to +-12 %).  Clip window, camera, noise, turn,
room and loss stay, and so do the placements but where a taller actor needs more room
(:func:`framing`).  ``bench accuracy --actors own`` runs the own-body set, ``all`` both; the
results report the two kinds of body apart.

What the sequences cover (the ``covers`` of each sequence and the body tag, :attr:`SequenceSpec.tags`):

``walk``       walking towards the camera (02_01), on uneven terrain (03_02)
``arms``       punches (02_05), swordplay (02_08): fast arm motion, poses unlike any database pose
``fast``       jumping in place (02_04, hands up to 6 m/s), forward hops (01_01); the data has no kicks
``turn``       the actor turned by +30, +-45, +60 and +-90 degrees on top of the punches' own +-30
               degrees, swordplay's own turns to -100 degrees (and those turned by 45 more), and a
               180-degree turn around (01_01), which the paper's method is not expected to
               follow (its sequence 24, a 360-degree turn, fails)
``occlusion``  self-occlusion: an arm behind the body when turned, arms crossing in swordplay
``camera``     each camera preset: sr4000 (176x144), kinect (640x480, tracked at 320x240 like
               ``depthpose track``), kinect-half (320x240)
``noise``      the heavy-noise sensor (:meth:`~depthpose.sim.sensor.SensorModel.heavy`, 3x noise,
               flying pixels and dropout)
``recovery``   an injected loss: one frame of garbage, or a jump (a stretch of the motion skipped)
``tilt``       a camera looking down 10, 20 and 30 degrees from 1.5-2.2 m (one also rolled by 5), as on
               a shelf or a TV: the features stage levels it by the floor of the background
               (:data:`TILTED_SUITE`, in the default suite only)
``actor``      a body other than the tracking model's (every sequence of the default suite; in the
               own-body set the female1605 and proxy741 meshes, the model scaled by 0.9 and 1.1,
               and per-bone scales of +-10 %, arms vs legs)
``people``     two people in view (:data:`PEOPLE_SUITE`, issue 13): side by side, one walking across
               behind the other, one hidden behind the other for about a second; each person is
               also tracked alone (:meth:`SequenceSpec.alone`) to compare
``own-body``   the tracking model's own body (male1591 unscaled): the inverse crime, reported apart

:data:`QUICK_SUITE` takes twelve sequences of the default suite, cut to at most 2 s, covering
every tag but ``own-body``; :data:`QUICK_OWN_BODY_SUITE` the same eleven of the own-body set
(the tilted camera's twelfth has no twin there).  The two-person sequences are a suite of their
own, :data:`PEOPLE_SUITE` (:data:`QUICK_PEOPLE_SUITE`: the crossing), run with the default suite
(:func:`people_suite`) and reported apart.
"""

from __future__ import annotations

import functools
import math
import zlib
from collections.abc import Mapping
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from depthpose.body import ACTOR_MESHES, BodyModel
from depthpose.camera import Intrinsics, camera_preset
from depthpose.motion.clip import Motion, SourceMotion
from depthpose.motion.files import load_source_motion
from depthpose.motion.retarget import retarget
from depthpose.recording import Recording
from depthpose.sim.scene import Scene
from depthpose.sim.sensor import sensor_preset
from depthpose.sim.simulate import Performer, Placement, place_motion, simulate_actors
from depthpose.skeleton import JOINT_NAMES
from depthpose.tracker.database import PoseDatabase
from depthpose.tracker.database_build import EVALUATION_CLIPS

#: Frame rate of every sequence (the rate of the SR4000 recordings in the paper's benchmark).
FPS = 30.0

#: Kinds of injected loss.
LOSS_KINDS: tuple[str, ...] = ("garbage", "jump")

#: The depth range of a garbage frame, millimetres: uniform random readings over the whole
#: image, inside every preset's range, so that background subtraction keeps about half of them.
GARBAGE_RANGE_MM = (500, 4500)

#: Where the actor stands unless a sequence says otherwise: 3.5 m away, facing the camera.
#: The SR4000 sees the whole body (feet to head) from 3.0 m; the margin covers steps forward.
PLACEMENT = Placement(distance_m=3.5)
#: The room unless a sequence says otherwise: the simulator's floor and back wall at 4.5 m.
ROOM = Scene()

_ARMS = ("ShoulderLeft", "ElbowLeft", "WristLeft", "HandLeft", "ShoulderRight", "ElbowRight", "WristRight", "HandRight")
_LEGS = ("KneeLeft", "AnkleLeft", "FootLeft", "KneeRight", "AnkleRight", "FootRight")
_TORSO = ("Spine", "ShoulderCenter")  # the lower and the upper back

#: The tags that follow from a sequence's actor (:attr:`SequenceSpec.tags`).
BODY_TAGS = ("actor", "own-body")


@dataclass(frozen=True, slots=True)
class Loss:
    """A loss injected into a sequence, for the recovery measure.

    ``garbage``: the frame at ``at_s`` is replaced by random readings (its ground truth is
    kept, the frame is left out of the accuracy figures).  ``jump``: the motion from
    ``at_s`` to ``at_s + skip_s`` is cut out, so the actor's pose and place jump between two
    consecutive frames.  ``at_s`` counts from the start of the sequence.
    """

    kind: str
    at_s: float
    skip_s: float = 0.0

    def __post_init__(self) -> None:
        if self.kind not in LOSS_KINDS:
            raise ValueError(f"`kind` must be one of {', '.join(LOSS_KINDS)}, got {self.kind!r}")
        if not (math.isfinite(self.at_s) and self.at_s > 0):
            raise ValueError(f"`at_s` must be > 0 seconds, got {self.at_s!r}")
        if (self.kind == "jump") != (self.skip_s > 0):
            raise ValueError(f"`skip_s` must be > 0 for a jump and 0 otherwise, got {self.skip_s!r} for {self.kind!r}")

    @property
    def frame(self) -> int:
        """Index of the garbage frame, or of the first frame after the jump."""
        return round(self.at_s * FPS)

    @property
    def first_clean_frame(self) -> int:
        """The first frame after the loss from which recovery is counted."""
        return self.frame + 1 if self.kind == "garbage" else self.frame


#: The mesh of the body model that ``bench accuracy`` tracks with (the default of
#: :func:`~depthpose.body.load_body_model`); an actor of that mesh, unscaled, is its own body.
TRACKING_MESH = "male1591"


@dataclass(frozen=True, slots=True)
class Actor:
    """The simulated person of a sequence: a body mesh at a stature, with per-bone proportions.

    Attributes
    ----------
    mesh : str
        One of :data:`~depthpose.body.ACTOR_MESHES`.
    height_m : float or None
        Stature in metres, sole to the top of the head, after the proportions
        (:meth:`BodyModel.scaled`); None: the mesh's own (1.66 m for every mesh) times them.
    bone_scales : tuple of (joint name, factor)
        Per-bone proportions (:meth:`BodyModel.scaled`); empty: the mesh's own.
    """

    mesh: str = TRACKING_MESH
    height_m: float | None = None
    bone_scales: tuple[tuple[str, float], ...] = ()

    def __post_init__(self) -> None:
        if self.mesh not in ACTOR_MESHES:
            raise ValueError(f"`mesh` must be one of {', '.join(ACTOR_MESHES)}, got {self.mesh!r}")
        if self.height_m is not None and not (math.isfinite(self.height_m) and self.height_m > 0):
            raise ValueError(f"`height_m` must be a positive height in metres, got {self.height_m!r}")
        for joint, factor in self.bone_scales:
            if joint not in JOINT_NAMES or not (math.isfinite(factor) and factor > 0):
                raise ValueError(f"`bone_scales`: bad entry ({joint!r}, {factor!r})")

    @property
    def own_body(self) -> bool:
        """The tracking model's own body (:data:`TRACKING_MESH`, unscaled): the inverse crime."""
        return self.mesh == TRACKING_MESH and self.height_m is None and not self.bone_scales

    @property
    def label(self) -> str:
        """The actor as the tables show it, e.g. ``base 1.62 m, arms x1.08``."""
        if self.own_body:
            return f"{self.mesh} (own body)"
        head = self.mesh if self.height_m is None else f"{self.mesh} {self.height_m:.2f} m"
        factors = sorted({f for _, f in self.bone_scales})
        if not factors:
            return head
        if len(self.bone_scales) == len(JOINT_NAMES) and len(factors) == 1:
            return f"{head} x{factors[0]:g}"
        return (
            head
            + (" " if self.height_m is None else ", ")
            + ", ".join(f"{_part(j for j, f in self.bone_scales if f == v)} x{v:g}" for v in factors)
        )

    def body(self, mesh_model: BodyModel) -> BodyModel:
        """This actor, from the unscaled model of its mesh."""
        if mesh_model.name != self.mesh:
            raise ValueError(f"`mesh_model` must be the {self.mesh!r} model, got {mesh_model.name!r}")
        if self.height_m is None and not self.bone_scales:
            return mesh_model
        return mesh_model.scaled(dict(self.bone_scales) or 1.0, height_m=self.height_m)


@dataclass(frozen=True, slots=True)
class PersonSpec:
    """A person of a sequence: the clip window's start (the window lasts the sequence's
    duration), the actor, and where they stand or go (a :class:`Placement` may have a path)."""

    clip: str
    start_s: float
    actor: Actor = Actor()
    placement: Placement = PLACEMENT

    def __post_init__(self) -> None:
        if not (math.isfinite(self.start_s) and self.start_s >= 0):
            raise ValueError(f"`start_s` must be >= 0 seconds, got {self.start_s!r}")


#: The tag of the sequences with several people (:attr:`SequenceSpec.others`).
PEOPLE_TAG = "people"


@dataclass(frozen=True, slots=True)
class SequenceSpec:
    """One simulated sequence of the suite.

    Attributes
    ----------
    name : str
        Unique name, used in tables and plots.
    clip : str
        CMU clip (one of the evaluation clips).
    start_s, duration_s : float
        The window of the clip, seconds (at :data:`FPS`).
    covers : tuple of str
        What the sequence tests (the tags of the module docstring but the body tags
        ``actor`` and ``own-body``, which follow from ``actor``: see :attr:`tags`).
    camera : str
        Camera preset; the sensor model is the preset of the same name.
    actor : Actor
        The simulated person (default: the tracking model's own body).
    heavy_noise : bool
        Use the sensor's heavy-noise variant.
    placement : Placement
        Distance, lateral offset and extra turn of the actor (default :data:`PLACEMENT`).
    scene : Scene
        Floor and back wall (default :data:`ROOM`).
    loss : Loss or None
        An injected loss (recovery sequences).
    seed : int or None
        Noise seed; default: derived from the name, so that a sequence is the same in the
        full and the quick suite and whatever its position.
    others : tuple of PersonSpec
        The other people in view (tag ``people``); the first person is the one of ``clip``,
        ``start_s``, ``actor`` and ``placement``.
    """

    name: str
    clip: str
    start_s: float
    duration_s: float
    covers: tuple[str, ...]
    camera: str = "sr4000"
    actor: Actor = Actor()
    heavy_noise: bool = False
    placement: Placement = PLACEMENT
    scene: Scene = ROOM
    loss: Loss | None = None
    seed: int | None = None
    others: tuple[PersonSpec, ...] = ()

    def __post_init__(self) -> None:
        camera_preset(self.camera)  # raises on an unknown preset
        if (PEOPLE_TAG in self.covers) != bool(self.others):
            raise ValueError(
                f"`covers` of {self.name!r} has the tag {PEOPLE_TAG!r} when and only when `others` are given"
            )
        if self.others and self.loss is not None:
            raise ValueError(f"{self.name!r}: a sequence of several people has no injected loss")
        if set(self.covers) & set(BODY_TAGS):
            raise ValueError(
                f"`covers` of {self.name!r}: the tags {' and '.join(BODY_TAGS)} follow from "
                f"the actor, got {self.covers}"
            )
        if self.loss is not None and not self.loss.at_s < self.duration_s:
            raise ValueError(f"the loss of {self.name!r} at {self.loss.at_s} s is past the end ({self.duration_s} s)")

    @property
    def noise_seed(self) -> int:
        return self.seed if self.seed is not None else zlib.crc32(self.name.encode())

    @property
    def own_body(self) -> bool:
        """Whether the actor is the tracking model's own body (:attr:`Actor.own_body`)."""
        return self.actor.own_body

    @property
    def people(self) -> tuple[PersonSpec, ...]:
        """Every person of the sequence, the first one's fields first, then :attr:`others`."""
        return (PersonSpec(self.clip, self.start_s, self.actor, self.placement),) + self.others

    @property
    def clips(self) -> tuple[str, ...]:
        """The clips of every person, each once."""
        return tuple(dict.fromkeys(p.clip for p in self.people))

    def alone(self, person: int) -> SequenceSpec:
        """Person ``person`` of the sequence by themselves: the same window, camera, room and
        noise seed, so that tracking them alone compares with tracking them among the others."""
        p = self.people[person]
        return replace(
            self,
            name=f"{self.name}/alone-{person}",
            clip=p.clip,
            start_s=p.start_s,
            actor=p.actor,
            placement=p.placement,
            covers=tuple(c for c in self.covers if c != PEOPLE_TAG),
            seed=self.noise_seed,
            others=(),
        )

    @property
    def tags(self) -> tuple[str, ...]:
        """``covers`` and the body tag: ``own-body`` on the tracking model's own body, else ``actor``."""
        return self.covers + (BODY_TAGS[1] if self.own_body else BODY_TAGS[0],)

    @property
    def description(self) -> str:
        """One line: clip window, camera, actor, noise, turn, loss."""
        parts = [f"{self.clip} {self.start_s:g}-{self.start_s + self.duration_s:g} s", self.camera, self.actor.label]
        if self.heavy_noise:
            parts.append("heavy noise")
        if self.placement.turn_deg:
            parts.append(f"turned {self.placement.turn_deg:+g} deg")
        if self.loss is not None:
            parts.append(
                f"{self.loss.kind} at {self.loss.at_s:g} s"
                + (f" (skips {self.loss.skip_s:g} s)" if self.loss.kind == "jump" else "")
            )
        parts += [
            f"with {p.actor.label} ({p.clip} {p.start_s:g}-{p.start_s + self.duration_s:g} s)" for p in self.others
        ]
        return ", ".join(parts)


def _part(joints) -> str:
    joints = set(joints)
    for name, part in (("arms", _ARMS), ("legs", _LEGS), ("torso", _TORSO)):
        if joints == set(part):
            return name
    return "+".join(sorted(joints))


def _scales(factor: float, joints=JOINT_NAMES) -> tuple[tuple[str, float], ...]:
    return tuple((j, factor) for j in joints)


def _turned(deg: float) -> Placement:
    return replace(PLACEMENT, turn_deg=deg)


#: Punches, swordplay: lunges and steps bring the feet up to 0.6 m nearer than the mean.
_SWORD = Placement(distance_m=3.6)
#: Jumps: the head rises 0.5 m; from 3.8 m the SR4000 sees 2.2 m above the floor.
_HIGH = Placement(distance_m=3.8)
#: Walks and hops come 1.0-1.3 m towards the camera; the feet stay in view from 3.0 m, so they
#: start near 5 m, in front of a wall moved back to 5.5 m (beyond the SR4000's 5 m range).
_WALK = Placement(distance_m=3.95)
_DEEP_ROOM = Scene(wall_z=5.5)
_KINECT_WALK = Placement(distance_m=4.2)  # the Kinect sees the feet from 2.5 m: a 2.4 s walk
_KINECT_ROOM = Scene(wall_z=6.5)


#: The own-body set: the suite as it was up to 2026-12-17 (41 sequences, 4,767 frames), kept
#: as it was so that figures measured before stay comparable (hybrid 78.8 mm then): 33
#: sequences on the tracking model's own body, 8 on the other proxies and the scaled model.
OWN_BODY_SUITE: tuple[SequenceSpec, ...] = (
    # motions, SR4000, the tracking model's own body
    SequenceSpec("walk", "02_01", 0.3, 1.2, ("walk",), placement=_WALK, scene=_DEEP_ROOM),
    SequenceSpec("walk-terrain", "03_02", 0.5, 1.8, ("walk",), placement=_WALK, scene=_DEEP_ROOM),
    SequenceSpec("punch-a", "02_05", 0.0, 5.0, ("arms", "occlusion")),
    SequenceSpec("punch-b", "02_05", 5.0, 5.0, ("arms", "turn")),
    SequenceSpec("punch-c", "02_05", 10.0, 5.0, ("arms", "turn")),
    SequenceSpec("sword-a", "02_08", 0.0, 4.0, ("arms", "turn", "occlusion"), placement=_SWORD),
    SequenceSpec("sword-b", "02_08", 4.0, 4.0, ("arms", "turn", "occlusion"), placement=_SWORD),
    SequenceSpec("sword-c", "02_08", 8.0, 4.0, ("arms", "turn", "occlusion"), placement=_SWORD),
    SequenceSpec("jump", "02_04", 0.0, 4.0, ("fast",), placement=_HIGH),
    SequenceSpec("hops", "01_01", 2.0, 2.0, ("fast",), placement=_WALK, scene=_DEEP_ROOM),
    SequenceSpec("turn-around", "01_01", 7.0, 5.0, ("turn", "occlusion"), placement=_SWORD),
    # partial turns on top of the punches' own +-30 degrees
    SequenceSpec("punch-turn+30", "02_05", 0.0, 4.0, ("turn",), placement=_turned(30)),
    SequenceSpec("punch-turn+45", "02_05", 0.0, 4.0, ("turn",), placement=_turned(45)),
    SequenceSpec("punch-turn-45", "02_05", 0.0, 4.0, ("turn",), placement=_turned(-45)),
    SequenceSpec("punch-turn+60", "02_05", 0.0, 4.0, ("turn", "occlusion"), placement=_turned(60)),
    SequenceSpec("punch-turn+90", "02_05", 0.0, 4.0, ("turn", "occlusion"), placement=_turned(90)),
    SequenceSpec("punch-turn-90", "02_05", 5.0, 4.0, ("turn", "occlusion"), placement=_turned(-90)),
    SequenceSpec(
        "sword-turn+45", "02_08", 0.0, 4.0, ("arms", "turn", "occlusion"), placement=replace(_SWORD, turn_deg=45)
    ),
    # cameras
    SequenceSpec(
        "walk-kinect-half",
        "02_01",
        0.2,
        2.4,
        ("walk", "camera"),
        camera="kinect-half",
        placement=_KINECT_WALK,
        scene=_KINECT_ROOM,
    ),
    SequenceSpec("punch-kinect-half", "02_05", 10.0, 5.0, ("arms", "camera"), camera="kinect-half"),
    SequenceSpec("sword-kinect", "02_08", 4.0, 4.0, ("arms", "turn", "camera"), camera="kinect", placement=_SWORD),
    SequenceSpec("jump-kinect", "02_04", 0.0, 4.0, ("fast", "camera"), camera="kinect", placement=_HIGH),
    SequenceSpec(
        "hops-kinect-half",
        "01_01",
        2.0,
        2.5,
        ("fast", "camera"),
        camera="kinect-half",
        placement=_KINECT_WALK,
        scene=_KINECT_ROOM,
    ),
    SequenceSpec(
        "turn-around-kinect", "01_01", 7.0, 5.0, ("turn", "occlusion", "camera"), camera="kinect", placement=_SWORD
    ),
    # actors
    SequenceSpec("punch-female", "02_05", 10.0, 5.0, ("arms",), actor=Actor("female1605")),
    SequenceSpec("sword-proxy741", "02_08", 8.0, 4.0, ("arms",), actor=Actor("proxy741"), placement=_SWORD),
    SequenceSpec("jump-female", "02_04", 0.0, 4.0, ("fast",), actor=Actor("female1605"), placement=_HIGH),
    SequenceSpec(
        "punch-proxy741-kinect-half",
        "02_05",
        0.0,
        5.0,
        ("arms", "camera"),
        actor=Actor("proxy741"),
        camera="kinect-half",
    ),
    SequenceSpec("punch-small", "02_05", 5.0, 5.0, ("arms",), actor=Actor(bone_scales=_scales(0.9))),
    SequenceSpec(
        "jump-tall",
        "02_04",
        0.0,
        4.0,
        ("fast",),
        actor=Actor(bone_scales=_scales(1.1)),
        placement=Placement(distance_m=4.0),
    ),  # 2 m tall, 0.5 m jumps
    SequenceSpec(
        "sword-long-arms",
        "02_08",
        0.0,
        4.0,
        ("arms",),
        actor=Actor(bone_scales=_scales(1.1, _ARMS) + _scales(0.9, _LEGS)),
        placement=_SWORD,
    ),
    SequenceSpec(
        "walk-long-legs",
        "03_02",
        0.5,
        1.8,
        ("walk",),
        actor=Actor(bone_scales=_scales(0.9, _ARMS) + _scales(1.1, _LEGS)),
        placement=_WALK,
        scene=_DEEP_ROOM,
    ),
    # heavy noise
    SequenceSpec("punch-heavy", "02_05", 0.0, 5.0, ("arms", "noise"), heavy_noise=True),
    SequenceSpec("sword-heavy", "02_08", 8.0, 4.0, ("arms", "noise"), heavy_noise=True, placement=_SWORD),
    SequenceSpec("jump-heavy", "02_04", 0.0, 4.0, ("fast", "noise"), heavy_noise=True, placement=_HIGH),
    SequenceSpec(
        "walk-heavy", "02_01", 0.3, 1.2, ("walk", "noise"), heavy_noise=True, placement=_WALK, scene=_DEEP_ROOM
    ),
    SequenceSpec(
        "sword-kinect-half-heavy",
        "02_08",
        4.0,
        4.0,
        ("arms", "camera", "noise"),
        camera="kinect-half",
        heavy_noise=True,
        placement=_SWORD,
    ),
    # recovery after an injected loss
    SequenceSpec("recover-garbage", "02_05", 0.0, 4.0, ("recovery",), loss=Loss("garbage", 2.0)),
    SequenceSpec("recover-jump", "02_05", 0.0, 4.0, ("recovery",), loss=Loss("jump", 2.0, skip_s=1.0)),
    SequenceSpec(
        "recover-garbage-sword",
        "02_08",
        0.0,
        4.0,
        ("recovery", "arms"),
        camera="kinect-half",
        placement=_SWORD,
        loss=Loss("garbage", 2.0),
    ),
    SequenceSpec(
        "recover-jump-sword",
        "02_08",
        0.0,
        4.0,
        ("recovery", "arms"),
        placement=_SWORD,
        loss=Loss("jump", 2.0, skip_s=1.5),
    ),
)

#: The actors of the default suite, given in turn to the own-body set's sequences on the model's
#: body: the three other meshes in turn, statures over 1.55-1.95 m (the model: 1.66 m), arms,
#: legs or torso 5-10 % longer or shorter than the model's.
ACTORS: tuple[Actor, ...] = (
    Actor("base", 1.62, _scales(1.08, _ARMS)),
    Actor("female1605", 1.77, _scales(0.94, _LEGS)),
    Actor("proxy741", 1.55),
    Actor("base", 1.88, _scales(0.92, _TORSO)),
    Actor("female1605", 1.59, _scales(0.92, _ARMS) + _scales(1.06, _LEGS)),
    Actor("proxy741", 1.84, _scales(1.05, _ARMS)),
    Actor("base", 1.70, _scales(1.08, _LEGS)),
    Actor("female1605", 1.95),
    Actor("proxy741", 1.66, _scales(1.08, _TORSO)),
    Actor("base", 1.80, _scales(0.9, _ARMS)),
    Actor("female1605", 1.73, _scales(1.1, _ARMS) + _scales(0.95, _LEGS)),
    Actor("proxy741", 1.91, _scales(1.05, _LEGS) + _scales(0.95, _TORSO)),
)

#: The own-body set's 8 sequences of other actors, on the extremes: (the window's name, actor).
_EXTREMES: dict[str, tuple[str, Actor]] = {
    "punch-female": ("punch-c", Actor("base", 1.55, _scales(0.88, _ARMS))),
    "sword-proxy741": ("sword-c", Actor("proxy741", 1.95, _scales(1.12, _ARMS))),
    "jump-female": ("jump", Actor("female1605", 1.56, _scales(1.12, _LEGS))),
    "punch-proxy741-kinect-half": ("punch-a-kinect-half", Actor("proxy741", 1.60, _scales(1.1, _TORSO))),
    "punch-small": ("punch-b", Actor("female1605", 1.57, _scales(0.9, _TORSO))),
    "jump-tall": ("jump", Actor("base", 1.86, _scales(1.06, _LEGS))),
    "sword-long-arms": ("sword-a", Actor("female1605", 1.74, _scales(1.12, _ARMS) + _scales(0.9, _LEGS))),
    "walk-long-legs": ("walk-terrain", Actor("base", 1.85, _scales(0.9, _ARMS) + _scales(1.12, _LEGS))),
}

#: Placements of the default suite that differ from their own-body twin's, to keep every joint
#: in view (:func:`framing`).  The tallest jumper (1.86 m): his head joint rises 1.28 m above
#: the camera at 3.98 m, where the SR4000 sees up to 1.29 m; a 1.9 m jumper leaves the image
#: in some frames from any distance in front of the wall at 4.5 m.
_PLACEMENTS: dict[str, Placement] = {"jump-base": Placement(distance_m=4.1)}


def _other_bodies(own_body_set: tuple[SequenceSpec, ...]) -> dict[str, SequenceSpec]:
    """Each sequence of the own-body set with another actor: own name -> ``{window}-{mesh}``.

    The sequences on the model's own body take :data:`ACTORS` in turn, the others
    :data:`_EXTREMES`; the clip window, camera, noise, room, loss and turn stay.
    """
    twins, turn = {}, 0
    for spec in own_body_set:
        if spec.own_body:
            window, actor = spec.name, ACTORS[turn % len(ACTORS)]
            turn += 1
        else:
            window, actor = _EXTREMES[spec.name]
        name = f"{window}-{actor.mesh}"
        twins[spec.name] = replace(spec, name=name, actor=actor, placement=_PLACEMENTS.get(name, spec.placement))
    return twins


_TWINS = _other_bodies(OWN_BODY_SUITE)

#: A camera looking down (tag ``tilt``), at the Kinect's 320x240: the camera higher the more
#: it looks down and the actor nearer, so that every joint stays in view (:func:`framing`).
TILTED_SUITE: tuple[SequenceSpec, ...] = (
    SequenceSpec(
        "punch-tilt10",
        "02_05",
        0.0,
        4.0,
        ("arms", "tilt"),
        camera="kinect-half",
        actor=ACTORS[1],
        placement=Placement(distance_m=3.2),
        scene=Scene(floor_y=-1.5, wall_z=6.5, pitch_deg=10.0),
    ),
    SequenceSpec(
        "sword-tilt20",
        "02_08",
        0.0,
        4.0,
        ("arms", "turn", "occlusion", "tilt"),
        camera="kinect-half",
        actor=ACTORS[3],
        placement=Placement(distance_m=3.2),
        scene=Scene(floor_y=-1.8, wall_z=6.5, pitch_deg=20.0),
    ),
    SequenceSpec(
        "punch-tilt30-roll5",
        "02_05",
        5.0,
        4.0,
        ("arms", "turn", "tilt"),
        camera="kinect-half",
        actor=ACTORS[6],
        placement=Placement(distance_m=2.6),
        scene=Scene(floor_y=-2.2, wall_z=6.5, pitch_deg=30.0, roll_deg=5.0),
    ),
)

#: Two people in front of a Kinect at 320x240 (tag ``people``, issue 13), each also tracked alone
#: (:meth:`SequenceSpec.alone`): side by side, 1.2 m apart; one walking across 4.2 m away behind
#: the other punching at 2.8 m (hidden for a third of a second); one hidden for about a second
#: behind a taller one who sidesteps across in front of them (a path on the punches: the feet
#: do not step).
PEOPLE_SUITE: tuple[SequenceSpec, ...] = (
    SequenceSpec(
        "people-side-by-side",
        "02_05",
        10.0,
        4.0,
        ("people", "arms"),
        camera="kinect-half",
        actor=ACTORS[0],
        placement=Placement(distance_m=3.2, lateral_m=0.6),
        scene=_KINECT_ROOM,
        others=(PersonSpec("02_08", 0.0, ACTORS[1], Placement(distance_m=3.4, lateral_m=-0.6)),),
    ),
    SequenceSpec(
        "people-crossing",
        "02_01",
        0.0,
        2.8,
        ("people", "walk"),
        camera="kinect-half",
        actor=ACTORS[4],
        placement=Placement(distance_m=4.2, turn_deg=90),
        scene=_KINECT_ROOM,
        others=(PersonSpec("02_05", 0.0, ACTORS[3], Placement(distance_m=2.8, lateral_m=0.1)),),
    ),
    SequenceSpec(
        "people-occlusion",
        "02_05",
        0.0,
        4.0,
        ("people", "arms"),
        camera="kinect-half",
        actor=ACTORS[2],
        placement=Placement(distance_m=4.2),
        scene=_KINECT_ROOM,
        others=(PersonSpec("02_05", 5.0, ACTORS[3], Placement(distance_m=2.7, lateral_m=-0.7, to_lateral_m=0.7)),),
    ),
)

#: The full suite, the default (see the module docstring): every sequence of the own-body set
#: on another body, and the tilted camera's: 44 sequences, 5,127 frames (the paper's
#: benchmark: 28 sequences, 7,900).
FULL_SUITE: tuple[SequenceSpec, ...] = tuple(_TWINS.values()) + TILTED_SUITE

QUICK_DURATION_S = 2.0
_QUICK_NAMES = (
    "walk",
    "punch-a",
    "jump",
    "punch-turn+45",
    "punch-turn+90",
    "sword-kinect",
    "punch-female",
    "sword-long-arms",
    "punch-heavy",
    "recover-garbage",
    "recover-jump",
)


def _shortened(spec: SequenceSpec, duration_s: float) -> SequenceSpec:
    duration_s = min(duration_s, spec.duration_s)
    loss = spec.loss and replace(spec.loss, at_s=duration_s / 2)
    return replace(spec, duration_s=duration_s, loss=loss)


#: The quick suite, the default with ``quick``: sequences of every kind on other bodies, at
#: most 2 s each (about 700 frames).
QUICK_SUITE: tuple[SequenceSpec, ...] = tuple(
    _shortened(spec, QUICK_DURATION_S)
    for spec in [_TWINS[name] for name in _QUICK_NAMES] + [s for s in TILTED_SUITE if s.name == "punch-tilt30-roll5"]
)
#: The quick suite of the own-body set (as it was up to 2026-12-17).
QUICK_OWN_BODY_SUITE: tuple[SequenceSpec, ...] = tuple(
    _shortened(next(s for s in OWN_BODY_SUITE if s.name == name), QUICK_DURATION_S) for name in _QUICK_NAMES
)

#: What ``bench accuracy --actors`` selects: the other bodies (the default), the own-body set,
#: or both.
ACTOR_SETS: tuple[str, ...] = ("other", "own", "all")


def suite(*, quick: bool = False, actors: str = "other") -> tuple[SequenceSpec, ...]:
    """The quick or the full suite of the actor set ``actors`` (looked up at call time)."""
    if actors not in ACTOR_SETS:
        raise ValueError(f"`actors` must be one of {', '.join(ACTOR_SETS)}, got {actors!r}")
    other, own = (QUICK_SUITE, QUICK_OWN_BODY_SUITE) if quick else (FULL_SUITE, OWN_BODY_SUITE)
    return {"other": other, "own": own, "all": other + own}[actors]


#: The two-person sequence of the quick suite: the crossing, whole (2.8 s: the same figures as
#: the full suite's; cut to 2 s the walker passes behind the other at another step and time).
QUICK_PEOPLE_SUITE: tuple[SequenceSpec, ...] = tuple(s for s in PEOPLE_SUITE if s.name == "people-crossing")


def people_suite(*, quick: bool = False, actors: str = "other") -> tuple[SequenceSpec, ...]:
    """The two-person sequences run with :func:`suite` ``(quick, actors)``: on other bodies, so
    none with the own-body set alone (looked up at call time)."""
    if actors not in ACTOR_SETS:
        raise ValueError(f"`actors` must be one of {', '.join(ACTOR_SETS)}, got {actors!r}")
    return () if actors == "own" else QUICK_PEOPLE_SUITE if quick else PEOPLE_SUITE


def check_split(specs, database: PoseDatabase) -> None:
    """Refuse a database built from any clip of the suite (the suite's split).

    Raises
    ------
    ValueError
        Naming the clips the database holds and the sequences that use them.
    """
    names = [s.name for s in specs]
    if len(set(names)) != len(names):
        raise ValueError(f"sequence names must be unique, got {sorted(n for n in names if names.count(n) > 1)}")
    shared = sorted({c for s in specs for c in s.clips} & set(database.clips))
    if shared:
        users = [s.name for s in specs if set(s.clips) & set(shared)]
        raise ValueError(
            f"the pose database holds clip(s) {', '.join(shared)} of the evaluation suite "
            f"(sequences {', '.join(users)}); build it without them "
            f"(the default database excludes {', '.join(EVALUATION_CLIPS)})"
        )


def tracking_downsample(intrinsics: Intrinsics) -> int:
    """Block size the tracker works at: 2 for images wider than 320 (as ``depthpose track``), else 1."""
    return 2 if intrinsics.width > 320 else 1


@functools.lru_cache(maxsize=len(EVALUATION_CLIPS))
def _source_motion(clip: str, data_dir: str | None) -> SourceMotion:
    """The parsed clip, kept: parsing the AMC text is 85 % of loading a clip, and a suite
    uses each clip up to 16 times (its arrays are read-only, so sharing it is safe)."""
    return load_source_motion(clip, data_dir)


def sequence_motion(
    spec: SequenceSpec, rest_joints: np.ndarray, *, person: int = 0, data_dir: str | Path | None = None
) -> Motion:
    """The clip window of ``spec``'s person ``person`` at :data:`FPS`, with a jump's skipped stretch cut out."""
    skip = spec.loss.skip_s if spec.loss is not None else 0.0
    who = spec.people[person]
    source = _source_motion(who.clip, None if data_dir is None else str(data_dir))
    motion = retarget(source, rest_joints).resample(FPS).slice_time(who.start_s, spec.duration_s + skip)
    if skip == 0.0:
        return motion
    t = motion.times()
    keep = (t < spec.loss.at_s - 0.5 / FPS) | (t >= spec.loss.at_s + skip - 0.5 / FPS)
    return Motion(
        fps=motion.fps,
        root_position=motion.root_position[keep],
        rotations=motion.rotations[keep],
        source=f"{motion.source} (jump: {skip:g} s cut at {spec.loss.at_s:g} s)",
        joints=None if motion.joints is None else motion.joints[keep],
    )


def performers(
    spec: SequenceSpec, meshes: Mapping[str, BodyModel], *, data_dir: str | Path | None = None
) -> list[Performer]:
    """The people of ``spec`` as the simulator takes them; ``meshes``: the unscaled body model of
    each mesh they use, by name (loaded once by the caller)."""
    out = []
    for k, person in enumerate(spec.people):
        actor = person.actor.body(meshes[person.actor.mesh])
        out.append(
            Performer(actor, sequence_motion(spec, actor.rest_joints, person=k, data_dir=data_dir), person.placement)
        )
    return out


def simulate_sequence(
    spec: SequenceSpec, meshes: Mapping[str, BodyModel], *, data_dir: str | Path | None = None, progress=None
) -> Recording:
    """The recording of one sequence, with ground truth (per person) and the loss injected.

    Parameters
    ----------
    spec : SequenceSpec
    meshes : mapping of str to BodyModel
        The unscaled body model of each mesh the sequence's people use (:func:`performers`).
    data_dir : path, optional
    progress : callable, optional
        Called with the number of frames simulated.
    """
    camera = camera_preset(spec.camera)
    sensor = sensor_preset(spec.camera)
    if spec.heavy_noise:
        sensor = sensor.heavy()
    meta = {"sequence": spec.name, "suite_description": spec.description}
    recording = simulate_actors(
        performers(spec, meshes, data_dir=data_dir),
        camera,
        sensor,
        scene=spec.scene,
        seed=spec.noise_seed,
        meta=meta,
        progress=progress,
    )
    if spec.loss is None or spec.loss.kind != "garbage":
        return recording
    depth = recording.depth.copy()
    rng = np.random.default_rng(spec.noise_seed + 1)
    depth[spec.loss.frame] = rng.integers(*GARBAGE_RANGE_MM, size=camera.shape, endpoint=True, dtype=np.uint16)
    return replace(recording, depth=depth)


def framing(
    spec: SequenceSpec,
    meshes: Mapping[str, BodyModel],
    *,
    data_dir: str | Path | None = None,
) -> float:
    """Share of the frames in which every true joint of every person is in the image and before the wall.

    A check of the suite's placements (no rendering); ``meshes`` as for :func:`simulate_sequence`.
    """
    joints = np.concatenate(
        [
            p.body.joint_positions(*place_motion(p.motion, p.body, spec.scene, p.placement))
            for p in performers(spec, meshes, data_dir=data_dir)
        ],
        axis=1,
    )
    camera = camera_preset(spec.camera)
    uv = camera.project(joints)
    inside = (
        (uv[..., 0] >= 0)
        & (uv[..., 0] <= camera.width - 1)
        & (uv[..., 1] >= 0)
        & (uv[..., 1] <= camera.height - 1)
        & (joints[..., 2] < spec.scene.wall_z)
    )
    return float(np.mean(inside.all(axis=1)))
