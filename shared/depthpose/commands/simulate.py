"""``depthpose simulate``: render motion clips as a depth camera would see them, one actor or several."""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import Any

from depthpose.body import ACTOR_MESHES, load_body_model
from depthpose.camera import CAMERA_PRESETS, camera_preset
from depthpose.cli import CommandError, add_data_option, check_output, positive_float, positive_int
from depthpose.motion.clip import MotionFormatError
from depthpose.motion.files import load_motion
from depthpose.sim.scene import Scene
from depthpose.sim.sensor import SensorModel, sensor_preset
from depthpose.sim.simulate import Performer, Placement, simulate_actors

NOISE_LEVELS = ("default", "heavy", "off")


def _number(text: str) -> float:
    """A finite number (argparse type)."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a number, got {text!r}") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"must be a finite number, got {text}")
    return value


#: The keys of ``--add-actor``: the flags of the same name, each read as the flag is.
ACTOR_KEYS: dict[str, Callable[[str], Any]] = {
    "motion": str,
    "actor": str,
    "scale": positive_float,
    "height": positive_float,
    "start": _number,
    "turn": _number,
    "distance": positive_float,
    "lateral": _number,
    "to-lateral": _number,
    "to-distance": positive_float,
}
#: Their defaults, the flags' (``motion`` has none: it is required).
ACTOR_DEFAULTS: dict[str, Any] = {
    "actor": "male1591",
    "scale": 1.0,
    "height": None,
    "start": 0.0,
    "turn": 0.0,
    "distance": Placement.distance_m,
    "lateral": Placement.lateral_m,
    "to-lateral": None,
    "to-distance": None,
}


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "simulate",
        help="render a motion clip into a depth recording with ground truth",
        description="Pose the skinned actor by a motion clip, render it in a room (floor and back "
        "wall) through a depth camera with its sensor effects, and write a recording "
        "(.npz, see docs/recording-format.md) with the background frame and the "
        "actor's 20 joints per frame. --add-actor adds more actors to the same room, each "
        "with its own mesh, motion, place and path; the recording then carries each one's "
        "joints and visible share per frame (format version 2).",
    )
    parser.add_argument(
        "--motion",
        required=True,
        metavar="FILE",
        help="an .amc file (its subject's .asf beside it), a .bvh file, or a CMU "
        "clip name such as 02_01 from the data directory",
    )
    parser.add_argument(
        "--camera", default="sr4000", choices=sorted(CAMERA_PRESETS), help="camera preset (default sr4000, 176x144)"
    )
    parser.add_argument(
        "--frames",
        type=positive_int,
        metavar="N",
        help="number of frames (default: all; with --add-actor, as many as the shortest clip has)",
    )
    parser.add_argument(
        "--start",
        type=_number,
        default=ACTOR_DEFAULTS["start"],
        metavar="SECONDS",
        help="start time in the clip (default 0)",
    )
    parser.add_argument("--fps", type=positive_float, default=30.0, help="frame rate (default 30)")
    parser.add_argument(
        "--actor",
        default=ACTOR_DEFAULTS["actor"],
        choices=ACTOR_MESHES,
        help="the actor's mesh (default male1591, the tracking model's; base: the "
        "MakeHuman base mesh, 13,380 vertices)",
    )
    parser.add_argument(
        "--scale",
        type=positive_float,
        default=ACTOR_DEFAULTS["scale"],
        metavar="S",
        help="scale of the actor's bones (default 1)",
    )
    parser.add_argument(
        "--height",
        type=positive_float,
        metavar="M",
        help="the actor's height in metres, sole to the top of the head, after --scale "
        "(default: the mesh's own, 1.66 m, times --scale)",
    )
    parser.add_argument(
        "--turn",
        type=_number,
        default=ACTOR_DEFAULTS["turn"],
        metavar="DEGREES",
        help="turn the actor away from facing the camera (positive: to their left)",
    )
    parser.add_argument(
        "--distance",
        type=positive_float,
        default=ACTOR_DEFAULTS["distance"],
        metavar="M",
        help=f"distance of the actor's path centre from the camera (default {Placement.distance_m})",
    )
    parser.add_argument(
        "--lateral",
        type=_number,
        default=ACTOR_DEFAULTS["lateral"],
        metavar="M",
        help="sideways offset of the actor's path centre (positive: to the camera's left; default 0)",
    )
    parser.add_argument(
        "--to-lateral",
        type=_number,
        metavar="M",
        help="move the centre at constant speed to this sideways offset by the last frame, on top of "
        "the clip's own motion (default: stay)",
    )
    parser.add_argument(
        "--to-distance",
        type=positive_float,
        metavar="M",
        help="move the centre at constant speed to this distance by the last frame (default: stay)",
    )
    parser.add_argument(
        "--add-actor",
        action="append",
        default=[],
        metavar="SPEC",
        help="another actor in the room (repeatable): comma-separated KEY=VALUE with the keys "
        f"{', '.join(ACTOR_KEYS)}, as the flags of the same name (motion required; the others "
        "default as those flags do), e.g. motion=02_05,actor=base,distance=2.8,lateral=0.1; the "
        "flags above describe the first actor",
    )
    parser.add_argument(
        "--noise",
        default="default",
        choices=NOISE_LEVELS,
        help="sensor effects: the preset's, three times as strong, or none",
    )
    parser.add_argument(
        "--pitch",
        type=float,
        default=0.0,
        metavar="DEGREES",
        help="how far the camera looks down (default 0: level; a camera on a shelf or a TV 10-30)",
    )
    parser.add_argument(
        "--roll",
        type=float,
        default=0.0,
        metavar="DEGREES",
        help="how far the camera is rolled about its optical axis (default 0; positive: turned "
        "clockwise as seen from behind it, the floor's far edge rising to the right of the image)",
    )
    parser.add_argument(
        "--camera-height",
        type=positive_float,
        default=-Scene().floor_y,
        metavar="M",
        help=f"the camera's height above the floor (default {-Scene().floor_y:g})",
    )
    parser.add_argument("--seed", type=int, default=0, help="random seed of the sensor noise")
    parser.add_argument("--out", required=True, type=Path, metavar="REC.npz", help="recording to write")
    add_data_option(parser)
    parser.set_defaults(func=run)


def parse_actor(spec: str) -> dict[str, Any]:
    """The fields of an ``--add-actor`` SPEC, read as :data:`ACTOR_KEYS` says; :class:`CommandError` naming it."""
    fields: dict[str, Any] = {}
    for item in spec.split(","):
        key, sep, value = (part.strip() for part in item.partition("="))
        if not sep or not key or not value:
            raise CommandError(f"--add-actor {spec!r}: {item!r} is not KEY=VALUE")
        if key not in ACTOR_KEYS:
            raise CommandError(f"--add-actor {spec!r}: unknown key {key!r}; the keys are {', '.join(ACTOR_KEYS)}")
        if key in fields:
            raise CommandError(f"--add-actor {spec!r}: {key} given twice")
        try:
            fields[key] = ACTOR_KEYS[key](value)
        except argparse.ArgumentTypeError as exc:
            raise CommandError(f"--add-actor {spec!r}: {key}: {exc}") from None
    if "motion" not in fields:
        raise CommandError(f"--add-actor {spec!r}: needs motion=CLIP")
    if fields.get("actor", ACTOR_DEFAULTS["actor"]) not in ACTOR_MESHES:
        raise CommandError(
            f"--add-actor {spec!r}: actor must be one of {', '.join(ACTOR_MESHES)}, got {fields['actor']!r}"
        )
    return fields


def _first_actor(args: argparse.Namespace) -> dict[str, Any]:
    """The first actor's fields, from the flags (the keys of :data:`ACTOR_KEYS`)."""
    return {key: getattr(args, key.replace("-", "_")) for key in ACTOR_KEYS}


def _performer(fields: dict[str, Any], args: argparse.Namespace) -> Performer:
    """The actor of ``fields`` (:data:`ACTOR_DEFAULTS` where missing), its motion from its start on."""
    f = {**ACTOR_DEFAULTS, **fields}
    actor = load_body_model(args.data, f["actor"])
    if f["scale"] != 1.0 or f["height"] is not None:
        actor = actor.scaled(f["scale"], height_m=f["height"])
    motion = load_motion(f["motion"], actor.rest_joints, data_dir=args.data, fps=args.fps)
    if f["start"] or args.frames:
        duration = args.frames / args.fps if args.frames else motion.duration - f["start"]
        motion = motion.slice_time(f["start"], duration)
    placement = Placement(
        distance_m=f["distance"],
        lateral_m=f["lateral"],
        turn_deg=f["turn"],
        to_lateral_m=f["to-lateral"],
        to_distance_m=f["to-distance"],
    )
    return Performer(actor, motion, placement)


def _same_frames(performers: list[Performer]) -> list[Performer]:
    """The actors' motions cut to the frames of the shortest."""
    n = min(p.motion.n_frames for p in performers)
    return [
        p if p.motion.n_frames == n else replace(p, motion=p.motion.slice_time(0.0, n / p.motion.fps))
        for p in performers
    ]


def run(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    check_output(args.out)
    camera = camera_preset(args.camera)
    sensor = {
        "default": sensor_preset(args.camera),
        "heavy": sensor_preset(args.camera).heavy(),
        "off": SensorModel.off(),
    }[args.noise]
    added = [(f"--add-actor {spec!r}: ", parse_actor(spec)) for spec in args.add_actor]
    performers = []
    for prefix, fields in [("", _first_actor(args))] + added:
        try:
            performers.append(_performer(fields, args))
        except (FileNotFoundError, MotionFormatError, ValueError) as exc:
            raise CommandError(f"{prefix}{exc}") from None
    try:
        scene = Scene(floor_y=-args.camera_height, pitch_deg=args.pitch, roll_deg=args.roll)
    except ValueError as exc:
        raise CommandError(str(exc)) from None
    performers = _same_frames(performers)
    n = performers[0].motion.n_frames
    with tqdm(total=n, desc="simulate", unit="frame", disable=None) as bar:
        recording = simulate_actors(
            performers,
            camera,
            sensor,
            scene=scene,
            seed=args.seed,
            meta={"camera": args.camera, "noise": args.noise},
            progress=lambda done: bar.update(done - bar.n),
        )
    try:
        path = recording.save(args.out)
    except OSError as exc:  # taken away during the work
        raise CommandError(f"cannot write {args.out}: {exc.strerror or exc}") from None
    who = "; ".join(f"{p.motion.source}, actor {p.body.name}" for p in performers)
    print(f"wrote {path}: {len(recording)} frames {camera.width}x{camera.height} of {who}")
    return 0
