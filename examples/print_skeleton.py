"""A game client: the live skeleton of a camera, printed as it arrives.

Start the system (``depthpose up``), then::

    python examples/print_skeleton.py                 # one line per pose
    python examples/print_skeleton.py --draw          # and a front view drawn in text

Each line gives the frame number, the capture-to-pose latency and where the hands and the
head are (metres, camera frame: +X to the camera's left, +Y up, +Z away from the camera).
Nothing here is depthpose-internal: a game would use :class:`depthpose.client.PoseSubscriber`
and :class:`depthpose.client.SkeletonPose` the same way.
"""

from __future__ import annotations

import argparse
import sys

from depthpose.client import PoseSubscriber, SkeletonPose
from depthpose.skeleton import BONES

#: The text canvas of --draw (characters) and the metres it spans around the hips.
COLUMNS, ROWS, HALF_WIDTH_M, HALF_HEIGHT_M = 41, 21, 1.0, 1.1


def describe(pose: SkeletonPose) -> str:
    """One line: frame, latency, hands and head."""
    if not pose.has_person:
        return f"{pose.camera} #{pose.seq}: nobody in view ({pose.note})"
    parts = []
    for name in ("HandLeft", "HandRight", "Head"):
        joint = pose.joint(name)
        if joint.position is None:
            parts.append(f"{name} -")
            continue
        x, y, z = joint.position
        parts.append(f"{name} ({x:+.2f}, {y:+.2f}, {z:.2f}){'?' if joint.state != 'tracked' else ''}")
    return f"{pose.camera} #{pose.seq} {pose.latency_ms:5.1f} ms {pose.winner:8s} " + "  ".join(parts)


def draw(pose: SkeletonPose) -> str:
    """The skeleton seen from the camera, as rows of text (``o`` joints, ``.`` bones)."""
    grid = [[" "] * COLUMNS for _ in range(ROWS)]
    hips = pose.joint("HipCenter").position

    def cell(position):
        # The camera's view: +X (the camera's left) to the left of the picture, +Y up.
        col = round((1 - (position[0] - hips[0]) / HALF_WIDTH_M) * (COLUMNS - 1) / 2)
        row = round((1 - (position[1] - hips[1]) / HALF_HEIGHT_M) * (ROWS - 1) / 2)
        return (row, col) if 0 <= row < ROWS and 0 <= col < COLUMNS else None

    if hips is None:
        return ""
    for parent, child in BONES:
        a, b = pose.joints[parent].position, pose.joints[child].position
        if a is None or b is None:
            continue
        for t in (0.25, 0.5, 0.75):
            found = cell([a[i] + t * (b[i] - a[i]) for i in range(3)])
            if found:
                grid[found[0]][found[1]] = "."
    for joint in pose.joints:
        found = joint.position is not None and cell(joint.position)
        if found:
            grid[found[0]][found[1]] = "o"
    return "\n".join("".join(row).rstrip() for row in grid)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--camera-id", default="cam0", help="the camera (default cam0; * for every camera)")
    parser.add_argument("--connect", default="tcp/127.0.0.1:7447", help="the zenoh router (default %(default)s)")
    parser.add_argument(
        "--connect-timeout", type=float, default=3.0, help="give up when no router answers in S seconds (default 3)"
    )
    parser.add_argument("--draw", action="store_true", help="draw each skeleton in text too")
    parser.add_argument("--count", type=int, default=0, help="stop after this many poses (default: never)")
    args = parser.parse_args()
    try:
        with PoseSubscriber(args.camera_id, connect=[args.connect], connect_timeout=args.connect_timeout) as poses:
            for n, pose in enumerate(poses, start=1):
                print(describe(pose), flush=True)
                if args.draw and pose.has_person:
                    print(draw(pose), flush=True)
                if n == args.count:
                    break
    except ConnectionError as exc:  # no router answered (depthpose.bus.NoRouterError)
        print(f"print_skeleton: {exc} (--connect, --connect-timeout)", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        pass
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
