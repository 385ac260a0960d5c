"""``depthpose simulate``: render a motion clip as a depth camera would see it."""

from __future__ import annotations

import argparse
from pathlib import Path

from depthpose.body import ACTOR_MESHES, load_body_model
from depthpose.camera import CAMERA_PRESETS, camera_preset
from depthpose.cli import CommandError, add_data_option, check_output, positive_float, positive_int
from depthpose.motion.clip import MotionFormatError
from depthpose.motion.files import load_motion
from depthpose.sim.scene import Scene
from depthpose.sim.sensor import SensorModel, sensor_preset
from depthpose.sim.simulate import Placement, simulate_clip

NOISE_LEVELS = ("default", "heavy", "off")


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "simulate",
        help="render a motion clip into a depth recording with ground truth",
        description="Pose the skinned actor by a motion clip, render it in a room (floor and back "
        "wall) through a depth camera with its sensor effects, and write a recording "
        "(.npz, see docs/recording-format.md) with the background frame and the "
        "actor's 20 joints per frame.",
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
    parser.add_argument("--frames", type=positive_int, metavar="N", help="number of frames (default: all)")
    parser.add_argument(
        "--start", type=float, default=0.0, metavar="SECONDS", help="start time in the clip (default 0)"
    )
    parser.add_argument("--fps", type=positive_float, default=30.0, help="frame rate (default 30)")
    parser.add_argument(
        "--actor",
        default="male1591",
        choices=ACTOR_MESHES,
        help="the actor's mesh (default male1591, the tracking model's; base: the "
        "MakeHuman base mesh, 13,380 vertices)",
    )
    parser.add_argument(
        "--scale", type=positive_float, default=1.0, metavar="S", help="scale of the actor's bones (default 1)"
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
        type=float,
        default=0.0,
        metavar="DEGREES",
        help="turn the actor away from facing the camera (positive: to their left)",
    )
    parser.add_argument(
        "--distance",
        type=positive_float,
        default=Placement.distance_m,
        metavar="M",
        help=f"distance of the actor's path centre from the camera (default {Placement.distance_m})",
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


def run(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    check_output(args.out)
    camera = camera_preset(args.camera)
    sensor = {
        "default": sensor_preset(args.camera),
        "heavy": sensor_preset(args.camera).heavy(),
        "off": SensorModel.off(),
    }[args.noise]
    try:
        actor = load_body_model(args.data, args.actor)
        if args.scale != 1.0 or args.height is not None:
            actor = actor.scaled(args.scale, height_m=args.height)
        motion = load_motion(args.motion, actor.rest_joints, data_dir=args.data, fps=args.fps)
        if args.start or args.frames:
            duration = args.frames / args.fps if args.frames else motion.duration - args.start
            motion = motion.slice_time(args.start, duration)
        placement = Placement(distance_m=args.distance, turn_deg=args.turn)
        scene = Scene(floor_y=-args.camera_height, pitch_deg=args.pitch, roll_deg=args.roll)
    except (FileNotFoundError, MotionFormatError, ValueError) as exc:
        raise CommandError(str(exc)) from None
    with tqdm(total=motion.n_frames, desc="simulate", unit="frame", disable=None) as bar:
        recording = simulate_clip(
            motion,
            actor,
            camera,
            sensor,
            scene=scene,
            placement=placement,
            seed=args.seed,
            meta={"camera": args.camera, "noise": args.noise},
            progress=lambda done: bar.update(done - bar.n),
        )
    try:
        path = recording.save(args.out)
    except OSError as exc:  # taken away during the work
        raise CommandError(f"cannot write {args.out}: {exc.strerror or exc}") from None
    print(
        f"wrote {path}: {len(recording)} frames {camera.width}x{camera.height} of {motion.source}, actor {actor.name}"
    )
    return 0
