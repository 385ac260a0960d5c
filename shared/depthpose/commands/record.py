"""``depthpose record``: a source's frames into a recording, or the empty scene into a background file.

::

    depthpose record --source SPEC --seconds S --out REC.npz [--background BG.npz]
    depthpose record --source SPEC --background --frames N --out BG.npz

The first form writes the frames of S seconds of the source (its end, or Ctrl-C, if sooner;
without --seconds, until then) as a recording (``docs/recording-format.md``), with the
empty scene of a background file if given.  The second writes the empty scene: per pixel,
the median of the valid readings of N frames (``docs/cameras.md``, "The empty scene"), as a
background file that ``up``, ``service capture``, ``track`` and ``record`` take with
``--background``.  A progress line goes to stderr.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from depthpose.camera import Intrinsics
from depthpose.cli import CommandError, StopFlag, add_data_option, check_output, positive_float, positive_int
from depthpose.recording import RecordingError
from depthpose.sources.base import SourceError
from depthpose.sources.collect import background_recording, collect_recording, load_background, median_background
from depthpose.sources.spec import SYNTAX, SourceOptions, open_source, parse_plugin_options, parse_spec

#: Frames of the empty scene by default (one second of a 30 fps camera).
BACKGROUND_FRAMES = 30


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "record",
        help="record a source (a camera) to a recording, or the empty scene to a background file",
        description=__doc__.split("\n\n", 1)[1] if __doc__ else None,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--source", required=True, metavar="SPEC", help=f"{SYNTAX} (docs/cameras.md)")
    parser.add_argument("--out", required=True, type=Path, metavar="FILE.npz", help="the recording or background file")
    parser.add_argument("--seconds", type=positive_float, metavar="S", help="record S seconds (default: to the end)")
    parser.add_argument(
        "--background",
        nargs="?",
        const=True,
        default=None,
        metavar="BG.npz",
        help="alone: record the empty scene (the median of --frames frames) to --out; with a file: "
        "store that background file's empty scene in the recording",
    )
    parser.add_argument(
        "--frames",
        type=positive_int,
        metavar="N",
        help=f"frames to record (the background's median: default {BACKGROUND_FRAMES})",
    )
    parser.add_argument(
        "--plugin-option", nargs="+", default=[], metavar="KEY=VALUE", help="options of a plug-in source"
    )
    add_data_option(parser)
    parser.set_defaults(func=run)


class Progress:
    """One line on stderr, rewritten in place on a terminal (at most 5 times a second)."""

    def __init__(self, what: str, *, total_s: float | None = None, total_frames: int | None = None) -> None:
        self.what = what
        self.total_s = total_s
        self.total_frames = total_frames
        self._tty = sys.stderr.isatty()
        self._shown = 0.0
        self.line = ""

    def __call__(self, frames: int, seconds: float) -> None:
        now = time.monotonic()
        if now - self._shown < (0.2 if self._tty else 2.0):
            return
        self._shown = now
        self.show(frames, seconds)

    def show(self, frames: int, seconds: float) -> None:
        of_frames = f"/{self.total_frames}" if self.total_frames else ""
        of_seconds = f" of {self.total_s:g}" if self.total_s else ""
        self.line = f"{self.what}: {frames}{of_frames} frames, {seconds:.1f}{of_seconds} s"
        print(("\r" if self._tty else "") + self.line, end="" if self._tty else "\n", file=sys.stderr, flush=True)

    def done(self) -> None:
        if self._tty and self.line:
            print(file=sys.stderr, flush=True)


def run(args: argparse.Namespace) -> int:
    making_background = args.background is True
    if making_background and args.seconds is not None:
        raise CommandError("--background records --frames frames, not --seconds")
    frames = args.frames or (BACKGROUND_FRAMES if making_background else None)
    check_output(args.out)
    stop = StopFlag()
    try:
        spec = parse_spec(args.source)
        options = SourceOptions(
            data_dir=getattr(args, "data", None), plugin_options=parse_plugin_options(args.plugin_option)
        )
        source = open_source(spec, options)
    except SourceError as exc:
        raise CommandError(str(exc)) from None
    progress = Progress("background" if making_background else "record", total_s=args.seconds, total_frames=frames)
    try:
        background = None
        if isinstance(args.background, str):
            background = load_background(args.background, source.intrinsics)
        recording = collect_recording(
            source,
            seconds=args.seconds,
            max_frames=frames,
            background=background,
            meta={"source": str(spec), "recorded_with": "depthpose record", **getattr(source, "meta", {})},
            progress=progress,
            stop=stop,
        )
    except SourceError as exc:
        progress.done()
        raise CommandError(str(exc)) from None
    finally:
        source.close()
    progress.show(len(recording), float(recording.timestamps[-1] - recording.timestamps[0]))
    progress.done()
    try:
        if making_background:
            empty = median_background(recording.depth)
            background_recording(empty, recording.intrinsics, frames=len(recording), meta=recording.meta).save(args.out)
            valid = float(np.mean(empty > 0))
            print(
                f"wrote the empty scene ({len(recording)} frames, {valid:.0%} of pixels with a reading) to {args.out}"
            )
            print(_describe_floor(empty, recording.intrinsics))
        else:
            recording.save(args.out)
            size = f"{recording.intrinsics.width}x{recording.intrinsics.height}"
            print(f"wrote {len(recording)} frames ({size}) to {args.out}")
    except (RecordingError, OSError) as exc:
        raise CommandError(str(exc)) from None
    return 0


def _describe_floor(empty: np.ndarray, intrinsics: Intrinsics) -> str:
    """One line on the floor of the empty scene (:func:`depthpose.tracker.floor.estimate_floor`):
    how high the camera is and how far it looks down, or that no floor is in view."""
    from depthpose.tracker.floor import estimate_floor

    try:
        floor = estimate_floor(empty, intrinsics)
    except ValueError as exc:
        return f"the floor: {exc}"
    return (
        f"the floor: the camera {floor.height_m:.2f} m above it, looking down {floor.pitch_deg:.1f} degrees, "
        f"rolled {floor.roll_deg:.1f}"
    )
