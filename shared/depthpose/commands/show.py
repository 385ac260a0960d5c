"""``depthpose show REC.npz --frame K --out FRAME.png``: one recorded frame as a picture."""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import numpy as np

from depthpose import draw
from depthpose.cli import CommandError, check_output
from depthpose.recording import Recording, RecordingError
from depthpose.skeleton import JOINT_NAMES

#: Pictures are enlarged by an integer factor to at least this width (a 176x144 SR4000
#: frame becomes 528x432), so that one depth pixel stays visible as a block.
MIN_WIDTH_PX = 528


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "show",
        help="draw one frame of a recording (depth and true skeleton) as a PNG",
        description="Draw one frame of a recording as a PNG: the depth colour-mapped (near red, "
        "far blue, no reading black), enlarged to at least "
        f"{MIN_WIDTH_PX} px wide, with the ground-truth skeleton (left side magenta, "
        "right side green) when the recording has one.",
    )
    parser.add_argument("recording", metavar="REC.npz", type=Path, help="recording file")
    parser.add_argument(
        "--frame", metavar="K", type=int, default=0, help="frame index, negative from the end (default 0)"
    )
    parser.add_argument("--out", metavar="FRAME.png", type=Path, required=True, help="PNG to write")
    parser.add_argument(
        "--scale", metavar="N", type=int, help=f"enlargement factor (default: the smallest giving >= {MIN_WIDTH_PX} px)"
    )
    parser.add_argument("--near", metavar="MM", type=float, help="depth of the red end (default: 1st percentile)")
    parser.add_argument("--far", metavar="MM", type=float, help="depth of the blue end (default: 99th percentile)")
    parser.add_argument(
        "--no-skeleton", dest="skeleton", action="store_false", help="do not draw the ground-truth skeleton"
    )
    parser.add_argument(
        "--result",
        metavar="RESULT.json",
        type=Path,
        help="a `depthpose track` result of this recording: draw the tracked skeleton "
        "(white outline) and the geodesic extrema (1-5 labelled, 6-20 small)",
    )
    parser.set_defaults(func=run)


def render_frame(
    rec: Recording,
    index: int,
    *,
    scale: int | None = None,
    near_mm: float | None = None,
    far_mm: float | None = None,
    skeleton: bool = True,
    tracked: dict | None = None,
) -> np.ndarray:
    """The picture of frame ``index``: (H * scale, W * scale, 3) uint8 RGB.

    ``tracked`` is the frame's entry of a ``depthpose track`` result: its joints are drawn
    as a second skeleton and its geodesic extrema as markers.
    """
    frame = rec[index]
    scale = scale or max(1, math.ceil(MIN_WIDTH_PX / rec.shape[1]))
    image = np.ascontiguousarray(draw.upscale(draw.depth_to_rgb(frame.depth, near_mm=near_mm, far_mm=far_mm), scale))
    if skeleton and frame.joints is not None:
        joints = frame.joints.astype(np.float64)
        with np.errstate(divide="ignore", invalid="ignore"):
            joints_px = rec.intrinsics.project(joints)
        joints_px[~(joints[:, 2] > 0)] = np.nan  # behind the camera: not drawn
        draw.draw_skeleton(image, joints_px, scale=scale)
    if tracked is not None:
        _draw_tracked(image, rec, tracked, scale)
    draw.draw_text(image, f"frame {frame.index}/{len(rec) - 1}  t={frame.timestamp:.3f} s")
    return image


def _camera_points(rows) -> np.ndarray:
    return np.array([[math.nan if c is None else c for c in p] for p in rows], dtype=np.float64).reshape(-1, 3)


def _draw_tracked(image: np.ndarray, rec: Recording, tracked: dict, scale: int) -> None:
    """The tracked skeleton (thin, white-outlined) and the extrema of one result frame."""
    joints = _camera_points(tracked.get("joints", []))
    with np.errstate(divide="ignore", invalid="ignore"):
        if len(joints) == len(JOINT_NAMES):
            draw.draw_skeleton(image, rec.intrinsics.project(joints), scale=scale, thickness=1, radius=2)
        extrema = _camera_points(tracked.get("extrema20", []))
        if len(extrema):
            px = rec.intrinsics.project(extrema)
            draw.draw_points(image, px[5:], scale=scale, radius=2, color=(255, 255, 255))
            draw.draw_points(
                image, px[:5], labels=[str(k + 1) for k in range(min(5, len(px)))], scale=scale, color=(255, 255, 0)
            )
    winner = tracked.get("winner", "?")
    error = tracked.get("mean_joint_error_mm")
    draw.draw_text(
        image, f"tracked: {winner}" + (f", error {error:.0f} mm" if error is not None else ""), (6, image.shape[0] - 8)
    )


def _load_result_frame(path: Path, rec: Recording, index: int) -> dict:
    try:
        result = json.loads(path.read_text())
        frames = result["frames"]
    except FileNotFoundError:
        raise CommandError(f"{path}: file not found") from None
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise CommandError(f"{path}: not a `depthpose track` result ({exc})") from None
    if len(frames) != len(rec):
        raise CommandError(f"{path} has {len(frames)} frames, the recording {len(rec)}: not its result")
    return frames[index]


def run(args: argparse.Namespace) -> int:
    if args.scale is not None and args.scale < 1:
        raise CommandError(f"--scale must be a positive integer, got {args.scale}")
    check_output(args.out)
    try:
        rec = Recording.load(args.recording)
    except RecordingError as exc:
        raise CommandError(str(exc)) from None
    if not -len(rec) <= args.frame < len(rec):
        raise CommandError(
            f"--frame {args.frame} is out of range: {args.recording} has {len(rec)} frames (0..{len(rec) - 1})"
        )
    tracked = None if args.result is None else _load_result_frame(args.result, rec, args.frame)
    image = render_frame(
        rec, args.frame, scale=args.scale, near_mm=args.near, far_mm=args.far, skeleton=args.skeleton, tracked=tracked
    )
    try:
        draw.save_png(args.out, image)
    except OSError as exc:
        raise CommandError(f"cannot write {args.out}: {exc.strerror or exc}") from None
    print(
        f"wrote {args.out} ({image.shape[1]}x{image.shape[0]}, frame {rec[args.frame].index}"
        f"{', with skeleton' if args.skeleton and rec.has_joints else ''})"
    )
    return 0
