"""``depthpose import FORMAT ...``: other depth data into the recording format.

Each source format is a sub-command; the reading lives in :mod:`depthpose.datasets`.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from depthpose.cli import CommandError
from depthpose.datasets import utd_mhad
from depthpose.datasets.skeltrack import read_skeltrack
from depthpose.paths import resolve_data_dir
from depthpose.recording import RecordingError

#: Folders of the imported data sets inside the data directory.
SKELTRACK_DIR = "skeltrack-kinect"
UTD_MHAD_DIR = "utd-mhad"
PCL_PEOPLE_FILE = "pcl-people/five_people.pcd"


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "import",
        help="convert other depth data into a recording (.npz)",
        description="Convert depth data from other sources into the depthpose recording format "
        "(docs/recording-format.md).",
    )
    formats = parser.add_subparsers(dest="import_format", metavar="FORMAT", required=True)
    skeltrack = formats.add_parser(
        "skeltrack",
        help="the 12 real Kinect v1 frames of Skeltrack's tests (LGPL-3.0)",
        description="Import Skeltrack's depth-data-<number> files (640x480 raw little-endian "
        "uint16 mm, background removed): frames sorted by the number in the name, "
        "timestamps 1/FPS apart (the frames are snapshots, not a video), Kinect v1 "
        "intrinsics of N. Burrus, no background, no joints.",
    )
    skeltrack.add_argument(
        "directory",
        metavar="DIR",
        type=Path,
        nargs="?",
        help=f"folder of the frames (default: {SKELTRACK_DIR}/ in the data directory)",
    )
    skeltrack.add_argument("--out", metavar="REC.npz", type=Path, required=True, help="recording to write")
    skeltrack.add_argument("--fps", type=float, default=30.0, help="frame rate of the timestamps (default 30)")
    skeltrack.set_defaults(func=run_skeltrack)

    utd = formats.add_parser(
        "utd-mhad",
        help="real Kinect v1 sequences with the Kinect SDK's skeleton (UTD-MHAD)",
        description="Import UTD-MHAD sequences: a aA_sS_tT_depth.mat file (its _skeleton.mat beside it, "
        "in ../Skeleton/, or given right after it) or a directory (every *_depth.mat below "
        "it). The depth is flipped to the camera's view (the files are stored mirrored); the "
        "Kinect SDK skeleton becomes the recording's joints, in depthpose's order and camera "
        "frame, marked in meta as a peer tracker's output, not ground truth. One sequence "
        "goes to --out REC.npz; several go to --out DIR, one aA_sS_tT.npz each.",
    )
    utd.add_argument(
        "paths",
        metavar="PATH",
        type=Path,
        nargs="*",
        help=f"depth files, skeleton files, directories (default: {UTD_MHAD_DIR}/ in the data directory)",
    )
    utd.add_argument(
        "--out",
        metavar="REC.npz|DIR",
        type=Path,
        required=True,
        help="the recording (one sequence) or a directory for several",
    )
    utd.add_argument(
        "--action", type=int, action="append", metavar="A", help="only action A (1-27; repeat for several)"
    )
    utd.add_argument("--subject", type=int, action="append", metavar="S", help="only subject S (repeatable)")
    utd.add_argument(
        "--skeleton-lead",
        type=float,
        default=utd_mhad.SKELETON_LEAD_FRAMES,
        metavar="FRAMES",
        help="frames by which the files' skeleton runs ahead of their depth; the joints are interpolated "
        f"to the depth's instants (default {utd_mhad.SKELETON_LEAD_FRAMES:g}, measured on the data; "
        "0 keeps the files' pairing)",
    )
    utd.set_defaults(func=run_utd_mhad)

    pcd = formats.add_parser(
        "pcd",
        help="an organised Point Cloud Library cloud (PCD v0.7) as a one-frame recording",
        description="Import a PCD v0.7 file (DATA ascii, binary or binary_compressed, fields x y z in "
        "metres, NaN = no reading) of an organised cloud (HEIGHT > 1): each point's Z becomes the depth "
        "of its pixel, the pinhole intrinsics are fitted to the points; no background, no joints "
        "(e.g. the real Kinect frame of five people, pcl-people/five_people.pcd).",
    )
    pcd.add_argument(
        "file",
        metavar="FILE.pcd",
        type=Path,
        nargs="?",
        help=f"the cloud (default: {PCL_PEOPLE_FILE} in the data directory)",
    )
    pcd.add_argument("--out", metavar="REC.npz", type=Path, required=True, help="recording to write")
    pcd.set_defaults(func=run_pcd)


def run_skeltrack(args: argparse.Namespace) -> int:
    directory = args.directory or resolve_data_dir(getattr(args, "data", None)) / SKELTRACK_DIR
    if not args.fps > 0:
        raise CommandError(f"--fps must be positive, got {args.fps}")
    try:
        rec = read_skeltrack(directory, fps=args.fps)
        rec.save(args.out)
    except RecordingError as exc:
        raise CommandError(str(exc)) from None
    print(f"wrote {args.out}: {len(rec)} frames {rec.shape[1]}x{rec.shape[0]} from {directory}")
    return 0


def run_utd_mhad(args: argparse.Namespace) -> int:
    if not (np.isfinite(args.skeleton_lead) and abs(args.skeleton_lead) <= utd_mhad.MAX_LEAD_FRAMES):
        raise CommandError(
            f"--skeleton-lead must be within +-{utd_mhad.MAX_LEAD_FRAMES:g} frames, got {args.skeleton_lead}"
        )
    paths = args.paths or [resolve_data_dir(getattr(args, "data", None)) / UTD_MHAD_DIR]
    try:
        sequences = utd_mhad.find_sequences(paths)
    except RecordingError as exc:
        raise CommandError(str(exc)) from None
    sequences = [
        s
        for s in sequences
        if (not args.action or s.action in args.action) and (not args.subject or s.subject in args.subject)
    ]
    if not sequences:
        raise CommandError("no UTD-MHAD sequence matches --action/--subject in " + ", ".join(str(p) for p in paths))
    single = args.out.suffix == ".npz"
    if single and len(sequences) > 1:
        raise CommandError(
            f"{len(sequences)} sequences found ({sequences[0].name} ... {sequences[-1].name}): "
            f"give --out a directory, or pick one sequence"
        )
    if not single:
        args.out.mkdir(parents=True, exist_ok=True)
    for sequence in sequences:
        out = args.out if single else args.out / f"{sequence.name}.npz"
        try:
            rec = utd_mhad.read_sequence(sequence, skeleton_lead_frames=args.skeleton_lead)
            rec.save(out)
        except RecordingError as exc:
            raise CommandError(str(exc)) from None
        print(f"wrote {out}: {sequence.name} ({sequence.action_name}), {len(rec)} frames {rec.shape[1]}x{rec.shape[0]}")
    return 0


def run_pcd(args: argparse.Namespace) -> int:
    from depthpose.datasets.pcd import pcd_to_recording, read_pcd

    path = args.file or resolve_data_dir(getattr(args, "data", None)) / PCL_PEOPLE_FILE
    try:
        cloud = read_pcd(path)
        rec = pcd_to_recording(cloud, source=path.name)
        rec.save(args.out)
    except RecordingError as exc:
        raise CommandError(str(exc)) from None
    c = rec.intrinsics
    seen = float(np.mean(rec.depth[0] > 0))
    print(
        f"wrote {args.out}: 1 frame {c.width}x{c.height} from {path} ({cloud.data}; {100 * seen:.0f} % of the "
        f"pixels with a reading; fitted fx {c.fx:g}, fy {c.fy:g}, cx {c.cx:g}, cy {c.cy:g})"
    )
    return 0
