"""``depthpose export bvh``: a tracked result as a BVH take (a client command: numpy only)."""

from __future__ import annotations

import argparse
from pathlib import Path

from depthpose.cli import CommandError, check_output
from depthpose.takes import TakeError, add_per_frame_bones_option, read_result, write_bvh


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "export",
        help="export a tracked result for animation tools",
        description="Export a `depthpose track` result in another format.",
    )
    formats = parser.add_subparsers(dest="format", metavar="FORMAT", required=True)
    bvh = formats.add_parser(
        "bvh",
        help="a Biovision BVH take (Blender, MotionBuilder, ...)",
        description="Write the person's poses of a `depthpose track` result as a BVH take: the person's "
        "skeleton (its bone lengths, a T-pose facing +Z), the root's position and every joint's rotation "
        "per frame at the recording's frame rate; centimetres, camera axes (+X the camera's left, +Y up, "
        "+Z away), rotation channels Zrotation Xrotation Yrotation. A frame without the person holds the "
        "nearest pose (docs/gateway.md, 'BVH takes').",
    )
    bvh.add_argument("result", type=Path, metavar="RESULT.json", help="a result of `depthpose track`")
    bvh.add_argument("--out", required=True, type=Path, metavar="TAKE.bvh")
    add_per_frame_bones_option(bvh)
    bvh.set_defaults(func=run_bvh)


def run_bvh(args: argparse.Namespace) -> int:
    check_output(args.out)
    try:
        take = read_result(args.result)
    except TakeError as exc:
        raise CommandError(str(exc)) from None
    try:
        write_bvh(take, args.out, per_frame_bones=args.per_frame_bones)
    except OSError as exc:  # taken away meanwhile
        raise CommandError(f"cannot write {args.out}: {exc.strerror or exc}") from None
    held = f", {take.held} without the person held" if take.held else ""
    print(f"wrote {args.out}: {len(take.frames)} frames at {take.fps:.3g} fps{held}")
    return 0
