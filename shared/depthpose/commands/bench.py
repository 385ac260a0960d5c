"""``depthpose bench BENCHMARK``: measured figures, printed as a table and written as JSON.

Each benchmark is a sub-command of ``bench``.  ``bench render`` is defined here; a
benchmark defined elsewhere is a module (``depthpose.commands.<name>``, or
``depthpose.services.commands.<name>`` for those that start services) listed in
:data:`BENCHMARKS` whose ``register(benchmarks)`` adds its sub-parser to the
``bench`` group (as :mod:`depthpose.cli` does for command groups, with a stand-in when its
extra is not installed) and which reuses the helpers below: :func:`time_calls`,
:func:`timing_summary`, :func:`print_table`, :func:`write_report` and :func:`add_output_option`.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import numba
import numpy as np

from depthpose import __version__
from depthpose.body import ACTOR_MESHES, load_body_model
from depthpose.camera import CAMERA_PRESETS, camera_preset
from depthpose.cli import Command, CommandError, add_data_option, check_output, register_commands
from depthpose.geometry import rotvec_to_matrix
from depthpose.motion.files import load_motion
from depthpose.sim.render import render_depth
from depthpose.sim.scene import Scene, stand_in_body
from depthpose.sim.sensor import sensor_preset
from depthpose.sim.simulate import Placement, place_motion

#: Modules adding further benchmarks to the ``bench`` group.
BENCHMARKS: tuple[Command, ...] = (
    Command("depthpose.commands.bench_accuracy", ("accuracy",), "tracker"),
    Command("depthpose.commands.bench_real", ("real",), "tracker"),
    Command("depthpose.commands.bench_speed", ("speed",), "tracker"),
    Command("depthpose.commands.bench_smoothing", ("smoothing",), "tracker"),
    Command(
        "depthpose.services.commands.bench_pipeline",
        ("pipeline",),
        "server",
        "the services end to end: latency and fps",
    ),
    Command(
        "depthpose.services.commands.bench_soak",
        ("soak",),
        "server",
        "the services for minutes: memory, drops, poses per second",
    ),
    Command(
        "depthpose.services.commands.bench_faults",
        ("faults",),
        "server",
        "reliability: hostile messages, SIGKILLs, a router restart, a stalled camera",
    ),
)

#: Default output directory of the JSON reports.
DEFAULT_OUT = Path("out") / "bench"


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "bench",
        help="benchmarks: render speed, ...",
        description="Run a benchmark; each prints a table and writes a JSON report.",
    )
    benchmarks = parser.add_subparsers(dest="benchmark", metavar="BENCHMARK", required=True)
    _register_render(benchmarks)
    register_commands(benchmarks, BENCHMARKS)


# ----------------------------------------------------------------------------- shared helpers


def add_output_option(parser: argparse.ArgumentParser) -> None:
    """The ``--out DIR`` option every benchmark takes."""
    parser.add_argument(
        "--out",
        metavar="DIR",
        type=Path,
        default=DEFAULT_OUT,
        help=f"directory of the JSON report (default {DEFAULT_OUT})",
    )


def prepare_output_dir(path: Path) -> Path:
    """The ``--out DIR`` of a benchmark, checked and created before the work: the default
    (:data:`DEFAULT_OUT`, under the current directory) with its parent, a DIR given alone (its
    parent must exist: a typo creates no chain of directories)."""
    if path == DEFAULT_OUT:
        try:
            path.parent.mkdir(exist_ok=True)
        except OSError:  # a file named so: check_output says it
            pass
    check_output(path, directory=True)
    try:
        path.mkdir(exist_ok=True)
    except OSError as exc:
        raise CommandError(f"--out {path}: cannot create it ({exc.strerror or exc})", code=2) from None
    return path


def time_calls(fn: Callable[[int], object], n: int, *, warmup: int = 3) -> np.ndarray:
    """(2, n) float64 seconds of ``fn(k)`` for k = 0..n-1: wall-clock and process CPU time.

    The ``warmup`` calls before compile numba kernels (or load them from the cache) and
    fill caches, so that the timings are of the steady state.  The CPU time leaves out
    the time the process waited for a core, so it stays meaningful on a loaded machine
    (for single-threaded code it is the cost on one core).
    """
    for k in range(warmup):
        fn(k)
    seconds = np.empty((2, n))
    for k in range(n):
        wall, cpu = time.perf_counter(), time.process_time()
        fn(k)
        seconds[:, k] = time.perf_counter() - wall, time.process_time() - cpu
    return seconds


def timing_summary(seconds: np.ndarray) -> dict:
    """Medians (the figures to quote), spread and rates of :func:`time_calls` timings."""
    wall_ms, cpu_ms = 1e3 * np.asarray(seconds)
    median, cpu_median = float(np.median(wall_ms)), float(np.median(cpu_ms))
    return {
        "n": int(wall_ms.size),
        "median_ms": median,
        "p10_ms": float(np.percentile(wall_ms, 10)),
        "p90_ms": float(np.percentile(wall_ms, 90)),
        "min_ms": float(wall_ms.min()),
        "per_s": 1e3 / median if median > 0 else float("inf"),
        "cpu_median_ms": cpu_median,
        "cpu_per_s": 1e3 / cpu_median if cpu_median > 0 else float("inf"),
    }


def print_table(rows: Sequence[dict], columns: Sequence[tuple[str, str, str]]) -> None:
    """Print ``rows`` as an aligned table; ``columns`` are (key, heading, format spec)."""
    cells = [[heading for _, heading, _ in columns]]
    cells += [[format(row[key], spec) for key, _, spec in columns] for row in rows]
    widths = [max(len(line[i]) for line in cells) for i in range(len(columns))]
    for line in cells:  # first column left-aligned, the others right-aligned
        print("  ".join(cell.ljust(w) if i == 0 else cell.rjust(w) for i, (cell, w) in enumerate(zip(line, widths))))


def machine_info() -> dict:
    """Where a benchmark ran: versions, CPU, and the load (the figures depend on it)."""
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as handle:
            cpu = next((line.split(":", 1)[1].strip() for line in handle if line.startswith("model name")), cpu)
    except OSError:
        pass
    return {
        "depthpose": __version__,
        "python": platform.python_version(),
        "numpy": np.__version__,
        "numba": numba.__version__,
        "cpu": cpu,
        "cpu_count": os.cpu_count(),
        "load_average": list(os.getloadavg()) if hasattr(os, "getloadavg") else None,
        "date": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
    }


def write_report(out_dir: Path, name: str, results: dict) -> Path:
    """Write ``{machine, results}`` to ``out_dir/<name>.json`` (made by :func:`prepare_output_dir`)."""
    try:
        path = out_dir / f"{name}.json"
        path.write_text(json.dumps({"benchmark": name, "machine": machine_info(), "results": results}, indent=2) + "\n")
    except OSError as exc:
        raise CommandError(f"cannot write the report in {out_dir}: {exc.strerror or exc}") from None
    return path


def write_results(out_dir: Path, name: str, document: dict, markdown: str) -> None:
    """Write ``document`` as ``out_dir/<name>.json`` (standard JSON: no NaN) and ``markdown`` as
    ``out_dir/<name>.md``; a failure is one line (:class:`CommandError`)."""
    try:
        (out_dir / f"{name}.json").write_text(json.dumps(document, indent=1, allow_nan=False) + "\n")
        (out_dir / f"{name}.md").write_text(markdown)
    except OSError as exc:
        raise CommandError(f"cannot write the results in {out_dir}: {exc.strerror or exc}") from None


# ----------------------------------------------------------------------------- bench render


def turning_meshes(vertices: np.ndarray, *, n: int = 16, max_angle_deg: float = 30.0) -> list[np.ndarray]:
    """``n`` copies of a camera-frame mesh turned about its own vertical axis.

    The angles are spread over +-``max_angle_deg`` so successive benchmark frames
    differ, as in a recorded motion.
    """
    centre = vertices.mean(axis=0)
    angles = np.radians(np.linspace(-max_angle_deg, max_angle_deg, n))
    return [(vertices - centre) @ rotvec_to_matrix(np.array([0.0, a, 0.0])).T + centre for a in angles]


def bench_render(
    meshes: Sequence[np.ndarray],
    faces: np.ndarray,
    *,
    presets: Sequence[str],
    frames: int,
    scene: Scene = Scene(),
    seed: int = 0,
) -> list[dict]:
    """Frames per second of the simulator, per camera preset.

    Three stages are timed separately over ``frames`` frames each (median quoted):
    ``rasterise`` (:func:`~depthpose.sim.render.render_depth` into a reused buffer),
    ``sensor`` (:meth:`~depthpose.sim.sensor.SensorModel.apply` on a composed frame)
    and ``frame``, the whole simulated frame: rasterise, compose with the scene's
    background, apply the preset's sensor model, giving the uint16 frame.

    Parameters
    ----------
    meshes : sequence of (n, 3) float
        Vertices per frame in the camera frame (cycled), e.g. from :func:`turning_meshes`
        or a skinned body model.
    faces : (m, 3) int
        Triangles shared by all frames.
    presets : sequence of str
        Camera presets; each uses the sensor preset of the same name.
    frames : int
        Timed frames per stage.
    scene : Scene
        Background the actor is composed with.
    seed : int
        Seed of the sensor noise.

    Returns
    -------
    list of dict, one per preset: name, size, actor pixels, and per stage the
    :func:`timing_summary`.
    """
    return [_simulation_row(name, meshes, faces, frames, scene, seed) for name in presets]


def _simulation_row(name: str, meshes, faces, frames: int, scene, seed: int) -> dict:
    """:func:`simulation_timings` for one camera preset."""
    camera = camera_preset(name)
    sensor = sensor_preset(name)
    rng = np.random.default_rng(seed)
    buffer = np.empty(camera.shape, dtype=np.float32)
    scene.background_depth(camera)  # cached before timing, as in a simulation run

    def rasterise(k):
        return render_depth(meshes[k % len(meshes)], faces, camera, out=buffer)

    def frame(k):
        depth = render_depth(meshes[k % len(meshes)], faces, camera, out=buffer)
        return sensor.apply(scene.compose(depth, camera, out=depth), rng)

    composed = scene.compose(rasterise(0).copy(), camera)
    return {
        "preset": name,
        "width": camera.width,
        "height": camera.height,
        "vertices": int(len(meshes[0])),
        "faces": int(len(faces)),
        "actor_pixels": int(np.isfinite(rasterise(0)).sum()),
        "rasterise": timing_summary(time_calls(rasterise, frames)),
        "sensor": timing_summary(time_calls(lambda k: sensor.apply(composed, rng), frames)),
        "frame": timing_summary(time_calls(frame, frames)),
    }


def _posed_body(args: argparse.Namespace) -> tuple[list[np.ndarray], np.ndarray, dict]:
    """Camera-frame vertices of the actor over a clip, and the time skinning takes."""
    try:
        data = getattr(args, "data", None)
        actor = load_body_model(data, args.actor)
        motion = load_motion(args.motion, actor.rest_joints, data_dir=data, fps=30)
    except (FileNotFoundError, ValueError) as exc:
        raise CommandError(f"{exc} (use --stand-in to benchmark without the data)") from None
    root, rotations = place_motion(motion, actor, Scene(), Placement(distance_m=args.distance))
    meshes = [actor.skin(r, rot) for r, rot in zip(root, rotations)]
    skin = timing_summary(time_calls(lambda k: actor.skin(root[k % len(root)], rotations[k % len(root)]), args.frames))
    return meshes, actor.triangles, skin


def _register_render(benchmarks: argparse._SubParsersAction) -> None:
    parser = benchmarks.add_parser(
        "render",
        help="simulator speed: rasteriser, sensor model and whole frame, per camera",
        description="Frames per second of the depth simulator per camera preset (median over "
        "--frames frames, one core): the rasteriser alone, the sensor model alone, "
        "and the whole frame (actor mesh + scene + sensor). The actor is the body model "
        "posed by a motion clip (skinning is timed on its own), or with --stand-in a "
        "closed mesh of body size (1,554 vertices, 3,080 triangles) turning by up to "
        "30 degrees.",
    )
    parser.add_argument("--frames", metavar="N", type=int, default=300, help="timed frames per stage (default 300)")
    parser.add_argument(
        "--presets",
        metavar="NAME",
        nargs="+",
        default=list(CAMERA_PRESETS),
        choices=list(CAMERA_PRESETS),
        help="camera presets (default: all)",
    )
    parser.add_argument(
        "--distance", metavar="M", type=float, default=2.5, help="actor distance from the camera, metres (default 2.5)"
    )
    parser.add_argument(
        "--actor",
        default="male1591",
        choices=ACTOR_MESHES,
        help="body mesh (default male1591; base: the MakeHuman base mesh)",
    )
    parser.add_argument("--motion", default="02_05", metavar="CLIP", help="clip that poses the actor (default 02_05)")
    parser.add_argument(
        "--stand-in", action="store_true", help="render the stand-in mesh instead of the body model (needs no data)"
    )
    add_data_option(parser)
    add_output_option(parser)
    parser.set_defaults(func=run_render)


def run_render(args: argparse.Namespace) -> int:
    prepare_output_dir(args.out)
    if args.frames < 1:
        raise CommandError(f"--frames must be at least 1, got {args.frames}")
    if not 0.5 <= args.distance < Scene().wall_z:
        raise CommandError(
            f"--distance must be in [0.5, {Scene().wall_z}) m (in front of the wall), got {args.distance}"
        )
    skin_timing = None
    if args.stand_in:
        vertices, faces = stand_in_body(distance_m=args.distance)
        meshes, mesh_name = turning_meshes(vertices), "stand-in body (7 ellipsoids)"
    else:
        meshes, faces, skin_timing = _posed_body(args)
        mesh_name = f"{args.actor} posed by {args.motion}"
    rows = bench_render(meshes, faces, presets=args.presets, frames=args.frames)
    flat = [
        {
            "preset": r["preset"],
            "size": f"{r['width']}x{r['height']}",
            "pixels": r["actor_pixels"],
            **{
                f"{stage}_{key}": r[stage][key]
                for stage in ("rasterise", "sensor", "frame")
                for key in ("median_ms", "per_s", "cpu_median_ms", "cpu_per_s")
            },
        }
        for r in rows
    ]
    print(
        f"bench render: {rows[0]['vertices']} vertices, {rows[0]['faces']} triangles at "
        f"{args.distance:g} m, median of {args.frames} frames per stage; CPU = process time "
        f"(one core), wall = elapsed, load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores"
    )
    print_table(
        flat,
        [
            ("preset", "preset", "s"),
            ("size", "size", "s"),
            ("pixels", "actor px", "d"),
            ("rasterise_cpu_median_ms", "raster CPU ms", ".3f"),
            ("sensor_cpu_median_ms", "sensor CPU ms", ".3f"),
            ("frame_cpu_median_ms", "frame CPU ms", ".3f"),
            ("frame_cpu_per_s", "frames/s CPU", ".0f"),
            ("frame_median_ms", "frame wall ms", ".3f"),
            ("frame_per_s", "frames/s wall", ".0f"),
        ],
    )
    if skin_timing is not None:
        print(f"skinning ({len(meshes[0])} vertices): median {skin_timing['cpu_median_ms']:.3f} ms CPU")
    path = write_report(
        args.out,
        "render",
        {
            "distance_m": args.distance,
            "frames": args.frames,
            "mesh": mesh_name,
            "skinning": skin_timing,
            "presets": rows,
        },
    )
    print(f"wrote {path}")
    return 0
