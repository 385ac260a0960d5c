"""The speed benchmark: time per stage in the form of the paper's Table 1, and its Fig. 3.

Table 1 of the paper gives the time per frame of each stage (preparation, local
optimisation, geodesic extrema, lookup, voting) on one 2.6 GHz core, in C++, at the
SR4000's 176x144 and at half resolution.  :func:`time_tracker` runs the hybrid tracker over
a simulated recording and takes each stage's time from
:attr:`~depthpose.tracker.tracker.PoseEstimate.timings_ms` (wall clock), frame by frame.

Resolutions (:data:`RESOLUTIONS`): 176x144 (SR4000 frames), "half" = 88x72 (the same SR4000
frames, downsampled 2x2 by the preparation, ``PrepParams(downsample=2)``, so that its time
includes the downsampling, as the paper's half-resolution preparation time of 1.1 ms against
1.2 ms suggests), and 320x240 (Kinect at half resolution, simulated at that size).

Bounded cost at any distance (not in the paper, whose SR4000 saw a person at one
distance): :func:`run_distances` times the same motion of another body than the tracking
model's (:data:`DISTANCE_ACTOR`) at 1.0, 1.5, 2.5 and 4 m from a 640x480 Kinect, with the
block size bounded by the body's points (``PrepParams.max_points``, the default) and fixed
at 2x2 (``max_points=0``, as before), beside the joints' mean error.

Fig. 3 of the paper shows the nodes visited per pass of the geodesic extrema: the
incremental Dijkstra (:func:`~depthpose.tracker.extrema.geodesic_extrema`) against a
restarting one (:func:`~depthpose.tracker.extrema.restarting_geodesic_extrema`).
:func:`extrema_passes` measures both, and scipy's ``csgraph.dijkstra`` run once per pass
from all sources so far (``min_only=True``), on the same body graphs in the same run.

One core: the figures are meant for one thread; the command sets ``OPENBLAS_NUM_THREADS``,
``OMP_NUM_THREADS``, ``MKL_NUM_THREADS`` and ``NUMBA_NUM_THREADS`` to 1 (:data:`ONE_CORE_ENV`)
before numpy is imported, in a child process.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

from depthpose.bench.common import Progress, markdown_table, stepper
from depthpose.bench.suite import FPS
from depthpose.body import BodyModel, load_body_model
from depthpose.camera import camera_preset
from depthpose.motion.files import load_motion
from depthpose.recording import Recording
from depthpose.sim.scene import Scene
from depthpose.sim.sensor import sensor_preset
from depthpose.sim.simulate import Placement, simulate_clip
from depthpose.tracker.database import PoseDatabase
from depthpose.tracker.database_build import EVALUATION_CLIPS
from depthpose.tracker.extrema import geodesic_extrema, restarting_geodesic_extrema
from depthpose.tracker.graph import DepthGraph, GraphParams, build_body_graph
from depthpose.tracker.preprocess import PrepParams, prepare_frame
from depthpose.tracker.tracker import STAGES, Tracker, TrackerParams

#: Environment of a one-core measurement (thread pools of BLAS, OpenMP and numba).
ONE_CORE_ENV: dict[str, str] = {
    "OPENBLAS_NUM_THREADS": "1",
    "OMP_NUM_THREADS": "1",
    "MKL_NUM_THREADS": "1",
    "NUMBA_NUM_THREADS": "1",
}

#: The paper's Table 1 (ms per frame, one 2.6 GHz core, C++).
PAPER_TABLE1: dict[str, dict[str, float]] = {
    "176x144": {"total": 16.6, "prep": 1.2, "local_opt": 5.7, "extrema": 6.2, "lookup": 1.2, "voting": 0.9},
    "half": {"total": 10.0, "prep": 1.1, "local_opt": 4.6, "extrema": 1.5, "lookup": 1.2, "voting": 0.9},
}

#: The motion timed: punches, a held-out clip (15.5 s); the first frames warm the tracker up.
SPEED_CLIP = "02_05"
SPEED_CLIP_FRAMES = 464
#: Frames tracked before timing starts (numba kernels loaded, kd-trees and caches filled).
WARMUP_FRAMES = 10
#: Geodesic extrema per frame, as the tracker computes them (the first 20 serve the voting).
N_EXTREMA = 20


@dataclass(frozen=True, slots=True)
class Resolution:
    """One row of the Table 1 form: the camera simulated and the tracker's block size."""

    label: str  # the row's name, e.g. "176x144"
    camera: str  # camera preset of the simulated frames
    downsample: int  # PrepParams.downsample
    paper: str | None  # key of PAPER_TABLE1, or None without a paper figure

    @property
    def working_size(self) -> str:
        intrinsics = camera_preset(self.camera).scaled(1.0 / self.downsample)
        return f"{intrinsics.width}x{intrinsics.height}"


RESOLUTIONS: tuple[Resolution, ...] = (
    Resolution("176x144", "sr4000", 1, "176x144"),
    Resolution("half (88x72)", "sr4000", 2, "half"),
    Resolution("320x240", "kinect-half", 1, None),
)


def speed_recording(
    camera: str, n_frames: int, *, body: BodyModel, data_dir: str | Path | None = None, progress=None
) -> Recording:
    """``n_frames`` simulated frames of :data:`SPEED_CLIP` through ``camera`` (actor: ``body``)."""
    if SPEED_CLIP not in EVALUATION_CLIPS:
        raise AssertionError(f"{SPEED_CLIP} must be a held-out clip")
    if not 1 <= n_frames <= SPEED_CLIP_FRAMES:
        raise ValueError(f"`n_frames` must be in [1, {SPEED_CLIP_FRAMES}] (the length of {SPEED_CLIP}), got {n_frames}")
    motion = load_motion(SPEED_CLIP, body.rest_joints, data_dir=data_dir, fps=FPS)
    motion = motion.slice_time(0.0, (n_frames - 0.5) / FPS)
    return simulate_clip(motion, body, camera_preset(camera), sensor_preset(camera), seed=7, progress=progress)


#: The bounded-cost rows: the distances (metres), their camera, the actor (not the tracking
#: model: the errors are of another body), the block size fixed and the frames timed.
DISTANCES_M: tuple[float, ...] = (1.0, 1.5, 2.5, 4.0)
DISTANCE_CAMERA = "kinect"
DISTANCE_ACTOR = "female1605"
DISTANCE_DOWNSAMPLE = 2
DISTANCE_FRAMES = 90
#: The joints of the "upper body" error (head, torso, arms): what a close camera sees.
UPPER_BODY = slice(0, 12)
#: The camera's height above the floor (metres) closer than :data:`HEAD_HEIGHT_WITHIN_M`: at head
#: height, as a camera on a desk or a screen sees a close user (head, chest and arms); farther,
#: the scene's default (1 m, the whole body in view from 2.5 m on).  At 1 m a camera 1 m up sees
#: the trunk and arms only: the head in no frame.
CLOSE_CAMERA_HEIGHT_M = 1.35
HEAD_HEIGHT_WITHIN_M = 2.0


def distance_scene(distance_m: float) -> Scene:
    """The scene of a distance row: the camera at :data:`CLOSE_CAMERA_HEIGHT_M` when close."""
    return Scene(floor_y=-CLOSE_CAMERA_HEIGHT_M) if distance_m < HEAD_HEIGHT_WITHIN_M else Scene()


def distance_recording(
    distance_m: float, n_frames: int, *, actor: BodyModel, data_dir: str | Path | None = None, progress=None
) -> Recording:
    """``n_frames`` simulated frames of :data:`SPEED_CLIP` by ``actor`` standing ``distance_m``
    from the :data:`DISTANCE_CAMERA` (:func:`distance_scene`)."""
    motion = load_motion(SPEED_CLIP, actor.rest_joints, data_dir=data_dir, fps=FPS)
    motion = motion.slice_time(0.0, (n_frames - 0.5) / FPS)
    return simulate_clip(
        motion,
        actor,
        camera_preset(DISTANCE_CAMERA),
        sensor_preset(DISTANCE_CAMERA),
        scene=distance_scene(distance_m),
        placement=Placement(distance_m=distance_m),
        seed=7,
        progress=progress,
    )


def run_distances(
    *,
    body: BodyModel,
    database: PoseDatabase,
    frames: int = DISTANCE_FRAMES,
    distances: tuple[float, ...] = DISTANCES_M,
    data_dir: str | Path | None = None,
    warmup: int = WARMUP_FRAMES,
    progress: Progress | None = None,
) -> list[dict]:
    """Per distance, the body's points at the camera's resolution and, bounded and fixed, the
    time per frame (:func:`time_tracker`), the block sizes used and the joints' mean error."""
    actor = load_body_model(data_dir, DISTANCE_ACTOR)
    rows = []
    for distance in distances:
        recording = distance_recording(
            distance,
            frames + warmup,
            actor=actor,
            data_dir=data_dir,
            progress=stepper(progress, f"{distance} m: simulate"),
        )
        points = [
            prepare_frame(f.depth, recording.intrinsics, recording.background).n_points for f in list(recording)[::10]
        ]
        variants = {}
        for name, prep in (
            ("bounded", PrepParams(downsample=DISTANCE_DOWNSAMPLE)),
            ("fixed", PrepParams(downsample=DISTANCE_DOWNSAMPLE, max_points=0)),
        ):
            variants[name] = time_tracker(
                recording,
                body=body,
                database=database,
                prep=prep,
                warmup=warmup,
                progress=stepper(progress, f"{distance} m: {name}"),
            )
        rows.append({"distance_m": distance, "camera_points": int(np.median(points)), "variants": variants})
    return rows


def distance_markdown(rows: list[dict]) -> list[str]:
    """The bounded-cost table of :func:`run_distances`."""
    lines = [
        "## Bounded cost at any distance",
        "",
        f"The same clip by {DISTANCE_ACTOR} (not the tracking model) at each distance from a 640x480 "
        f"Kinect ({DISTANCE_CAMERA} preset): 'bounded' grows the block size beyond 2x2 while the body "
        "would have more than `PrepParams.max_points` points (the default), 'fixed' keeps 2x2 "
        f"(`max_points=0`); closer than {HEAD_HEIGHT_WITHIN_M:g} m the camera stands "
        f"{CLOSE_CAMERA_HEIGHT_M:g} m up (head height: the head, chest and arms in view), farther 1 m. Median ms per "
        "frame (wall clock; CPU beside it), the block sizes used (frames at each), the joints' mean error (all "
        "joints / head, torso and arms: close up the legs are out of view).",
        "",
    ]
    table = []
    for row in rows:
        for name, v in row["variants"].items():
            error = v["error_mm"] or {}
            table.append(
                [
                    f"{row['distance_m']:g} m",
                    f"{row['camera_points']:,}",
                    name,
                    f"{v['stages']['total']['median_ms']:.1f}",
                    f"{v['cpu_total']['median_ms']:.1f}",
                    ", ".join(f"{b}x{b}: {n}" for b, n in v["blocks"].items()),
                    f"{_num(error.get('all'))} / {_num(error.get('upper_body'))}",
                ]
            )
    lines += markdown_table(
        ["distance", "body points at 640x480", "blocks", "ms/frame", "CPU ms", "block sizes (frames)", "error (mm)"],
        table,
        left=3,
    )
    return lines


def _stats(values_ms) -> dict:
    values = np.asarray(values_ms, dtype=np.float64)
    return {
        "median_ms": round(float(np.median(values)), 4),
        "p95_ms": round(float(np.percentile(values, 95)), 4),
        "mean_ms": round(float(values.mean()), 4),
    }


def time_tracker(
    recording: Recording,
    *,
    body: BodyModel,
    database: PoseDatabase,
    prep: PrepParams,
    warmup: int = WARMUP_FRAMES,
    progress: Callable[[int], None] | None = None,
) -> dict:
    """Per-stage times of the hybrid tracker over ``recording``, the first ``warmup`` frames left out.

    Returns
    -------
    dict
        ``frames`` timed; ``stages``: per stage of :data:`~depthpose.tracker.tracker.STAGES` and
        ``total`` the median, p95 and mean wall-clock ms (the tracker's own timings);
        ``cpu_total``: the same of the process CPU time per frame (what one core spent, also on a
        loaded machine); ``winner_shares``; ``blocks``: how many frames were prepared at each
        block size; ``error_mm``: the joints' mean error, all and ``upper_body`` (None
        without ground truth).
    """
    if not 0 <= warmup < len(recording):
        raise ValueError(f"`warmup` must be in [0, {len(recording)}), got {warmup}")
    tracker = Tracker(body, database, mode="hybrid", params=TrackerParams(prep=prep))
    stages: dict[str, list[float]] = {s: [] for s in STAGES + ("total",)}
    cpu, winners, blocks, errors = [], [], [], []
    for k, frame in enumerate(recording):
        block = tracker.features.block
        c0 = time.process_time()
        estimate = tracker.track(frame.depth, recording.intrinsics, recording.background)
        c1 = time.process_time()
        if progress is not None:
            progress(k + 1)
        if k < warmup:
            continue
        for stage, values in stages.items():
            values.append(estimate.timings_ms[stage])
        cpu.append(1e3 * (c1 - c0))
        winners.append(estimate.winner)
        blocks.append(block)
        if frame.joints is not None:
            errors.append(np.linalg.norm(estimate.joints - frame.joints, axis=-1))
    error = np.array(errors)
    return {
        "frames": len(cpu),
        "stages": {s: _stats(v) for s, v in stages.items()},
        "cpu_total": _stats(cpu),
        "winner_shares": {w: round(winners.count(w) / len(winners), 4) for w in sorted(set(winners))},
        "blocks": {str(b): blocks.count(b) for b in sorted(set(blocks))},
        "error_mm": None
        if not errors
        else {
            "all": _mm_or_none(np.nanmean(error)),
            "upper_body": _mm_or_none(np.nanmean(error[:, UPPER_BODY])),
        },
    }


def _mm_or_none(value: float) -> float | None:
    return round(1000.0 * float(value), 1) if np.isfinite(value) else None


def scipy_geodesic_extrema(graph: DepthGraph, *, source: int, n: int = N_EXTREMA) -> tuple[np.ndarray, np.ndarray]:
    """Geodesic extrema by scipy's Dijkstra, one full multi-source run per pass.

    Pass ``k`` runs ``scipy.sparse.csgraph.dijkstra`` from ``source`` and the ``k`` extrema so
    far (``min_only=True``: the distance to the nearest source) and takes the farthest node
    (lowest index on ties, as :func:`~depthpose.tracker.extrema.geodesic_extrema`).

    Returns
    -------
    nodes : (<=n,) int64
        The extrema found, in order.
    seconds : (<=n,) float64
        Wall-clock time of each pass.
    """
    matrix = csr_matrix((graph.weights, graph.indices, graph.indptr), shape=(graph.n_nodes, graph.n_nodes))
    sources = [int(source)]
    nodes, seconds = [], []
    for _ in range(n):
        t0 = time.perf_counter()
        dist = dijkstra(matrix, directed=True, indices=sources, min_only=True)
        reach = np.where(np.isfinite(dist), dist, 0.0)
        best = int(np.argmax(reach))
        seconds.append(time.perf_counter() - t0)
        if reach[best] <= 0.0:
            seconds.pop()
            break
        nodes.append(best)
        sources.append(best)
    return np.array(nodes, dtype=np.int64), np.array(seconds)


def _timed(fn, *args, **kwargs):
    t0 = time.perf_counter()
    result = fn(*args, **kwargs)
    return result, time.perf_counter() - t0


def extrema_passes(
    recording: Recording,
    *,
    downsample: int,
    warmup: int = WARMUP_FRAMES,
    n: int = N_EXTREMA,
    progress: Callable[[int], None] | None = None,
) -> dict:
    """Nodes visited and time per pass of three geodesic-extrema variants (paper Fig. 3).

    On the body graph of every frame after ``warmup`` (:func:`~depthpose.tracker.graph.build_body_graph`
    of the prepared frame), in the same run: the incremental and the restarting numba kernels
    (each timed for ``n = 1``, the first pass alone, and for ``n``; a later pass takes
    ``(t_n - t_1) / (n - 1)``) and :func:`scipy_geodesic_extrema` (timed pass by pass; the
    conversion of the graph to a scipy CSR matrix is not timed).  scipy does not report what it
    visits; a full Dijkstra on a connected graph settles every node, which is what its rows give.
    The graph parameters are the tracker's (:meth:`GraphParams.for_camera` of the working
    resolution).

    Returns
    -------
    dict
        ``frames``, ``nodes`` (median graph size), per variant ``visits`` (median, p10, p90 per
        pass), ``first_pass_ms``, ``later_pass_ms``, ``total_ms`` (medians over frames), and
        ``agree``: the share of frames whose restarting and scipy extrema equal the incremental ones.
    """
    if not 0 <= warmup < len(recording):
        raise ValueError(f"`warmup` must be in [0, {len(recording)}), got {warmup}")
    prep = PrepParams(downsample=downsample)
    graph_params = GraphParams.for_camera(recording.intrinsics.scaled(1.0 / downsample))
    visits: dict[str, list[np.ndarray]] = {"incremental": [], "restarting": [], "scipy": []}
    first: dict[str, list[float]] = {v: [] for v in visits}
    total: dict[str, list[float]] = {v: [] for v in visits}
    later: dict[str, list[float]] = {v: [] for v in visits}
    agree = {"restarting": 0, "scipy": 0}
    sizes = []
    warm = False
    for k, frame in enumerate(recording):
        if progress is not None:
            progress(k + 1)
        if k < warmup and warm:
            continue
        prepared = prepare_frame(frame.depth, recording.intrinsics, recording.background, params=prep)
        if not prepared.has_person:
            continue
        graph = build_body_graph(prepared.points, prepared.mask, params=graph_params).graph
        if not warm:  # compile or load the kernels before timing anything
            geodesic_extrema(graph, n=n)
            restarting_geodesic_extrema(graph, n=n)
            warm = True
            if k < warmup:
                continue
        runs = {}
        kernels = [("incremental", geodesic_extrema), ("restarting", restarting_geodesic_extrema)]
        for name, fn in kernels[:: 1 if k % 2 else -1]:  # alternate which runs first on a new graph
            _, t1 = _timed(fn, graph, n=1)
            runs[name], tn = _timed(fn, graph, n=n)
            visits[name].append(_padded(runs[name].visits, n))
            first[name].append(t1)
            total[name].append(tn)
            later[name].append((tn - t1) / max(n - 1, 1))
        nodes, seconds = scipy_geodesic_extrema(graph, source=runs["incremental"].source, n=n)
        visits["scipy"].append(_padded(np.full(len(nodes), graph.n_nodes), n))
        first["scipy"].append(seconds[0])
        total["scipy"].append(seconds.sum())
        later["scipy"].append(seconds[1:].mean() if len(seconds) > 1 else np.nan)
        agree["restarting"] += int(np.array_equal(runs["restarting"].nodes, runs["incremental"].nodes))
        agree["scipy"] += int(np.array_equal(nodes, runs["incremental"].nodes))
        sizes.append(graph.n_nodes)
    frames = len(sizes)
    if frames == 0:
        raise ValueError("no frame after the warm-up has a person: nothing to measure")
    variants = {}
    for name, rows in visits.items():
        table = np.array(rows, dtype=np.float64)
        variants[name] = {
            "visits_median": _rounded_list(np.nanmedian(table, axis=0)),
            "visits_p10": _rounded_list(np.nanpercentile(table, 10, axis=0)),
            "visits_p90": _rounded_list(np.nanpercentile(table, 90, axis=0)),
            "first_pass_ms": round(1e3 * float(np.median(first[name])), 4),
            "later_pass_ms": round(1e3 * float(np.nanmedian(later[name])), 4),
            "total_ms": round(1e3 * float(np.median(total[name])), 4),
        }
    return {
        "frames": frames,
        "nodes": round(float(np.median(sizes))),
        "n_extrema": n,
        "variants": variants,
        "agree": {name: round(count / frames, 4) for name, count in agree.items()},
    }


def _padded(values: np.ndarray, n: int) -> np.ndarray:
    out = np.full(n, np.nan)
    out[: len(values)] = values
    return out


def _rounded_list(values: np.ndarray) -> list[float | None]:
    return [None if not np.isfinite(v) else round(float(v), 1) for v in values]


def run_speed(
    *,
    body: BodyModel,
    database: PoseDatabase,
    frames: int,
    data_dir: str | Path | None = None,
    resolutions: tuple[Resolution, ...] = RESOLUTIONS,
    warmup: int = WARMUP_FRAMES,
    progress: Progress | None = None,
) -> dict:
    """The speed results document: per resolution the tracker's stage times and Fig. 3's measures.

    ``frames`` frames are timed per resolution after ``warmup`` frames; ``progress(k, label)``
    reports ``k`` more frames done.
    """
    if frames < 1:
        raise ValueError(f"`frames` must be >= 1, got {frames}")
    if SPEED_CLIP in database.clips:
        raise ValueError(f"the pose database holds {SPEED_CLIP}, the clip the speed benchmark tracks")
    recordings: dict[str, Recording] = {}
    rows = []
    for res in resolutions:
        if res.camera not in recordings:
            recordings[res.camera] = speed_recording(
                res.camera,
                frames + warmup,
                body=body,
                data_dir=data_dir,
                progress=stepper(progress, f"{res.camera}: simulate"),
            )
        recording = recordings[res.camera]
        timing = time_tracker(
            recording,
            body=body,
            database=database,
            prep=PrepParams(downsample=res.downsample),
            warmup=warmup,
            progress=stepper(progress, f"{res.label}: track"),
        )
        passes = extrema_passes(
            recording, downsample=res.downsample, warmup=warmup, progress=stepper(progress, f"{res.label}: extrema")
        )
        rows.append(
            {
                "label": res.label,
                "camera": res.camera,
                "downsample": res.downsample,
                "working_size": res.working_size,
                "paper": PAPER_TABLE1.get(res.paper) if res.paper else None,
                **timing,
                "extrema": passes,
            }
        )
    return {
        "clip": SPEED_CLIP,
        "frames": frames,
        "warmup": warmup,
        "paper_machine": "one 2.6 GHz core, C++",
        "resolutions": rows,
        "distances": run_distances(
            body=body,
            database=database,
            frames=min(frames, DISTANCE_FRAMES),
            data_dir=data_dir,
            warmup=warmup,
            progress=progress,
        ),
    }


def progress_total(
    frames: int, *, resolutions: tuple[Resolution, ...] = RESOLUTIONS, warmup: int = WARMUP_FRAMES
) -> int:
    """Progress total of :func:`run_speed`."""
    cameras = len({r.camera for r in resolutions})
    return (frames + warmup) * (cameras + 2 * len(resolutions)) + (min(frames, DISTANCE_FRAMES) + warmup) * 3 * len(
        DISTANCES_M
    )


_STAGE_HEADINGS = {
    "total": "total",
    "prep": "prep",
    "local_opt": "local opt",
    "extrema": "extrema",
    "lookup": "lookup",
    "voting": "voting",
}


def markdown(results: dict, *, header: str = "") -> str:
    """The speed results as Markdown: the Table 1 form and the Fig. 3 measures."""
    lines = ["# Speed: time per frame and stage (the form of the paper's Table 1)", ""]
    if header:
        lines += [header, ""]
    lines += [
        f"Hybrid tracker over {results['frames']} frames of the held-out clip {results['clip']} (punches, "
        f"simulated) per resolution, after {results['warmup']} warm-up frames; one thread. Milliseconds "
        f"per frame: our median and 95th percentile (wall clock, the tracker's own stage timings) and the "
        f"paper's figures ({results['paper_machine']}). 'total' is the whole `Tracker.track` call; "
        f"'extrema' includes building the body graph. Half resolution is 88x72: the SR4000's 176x144 "
        f"frames downsampled 2x2 by the preparation (`PrepParams(downsample=2)`), so 'prep' includes "
        f"the downsampling; 320x240 is the Kinect simulated at half resolution.",
        "",
    ]
    keys = ("total",) + STAGES
    head = ["resolution", "works at", "row"] + [_STAGE_HEADINGS[k] for k in keys]
    rows = []
    for r in results["resolutions"]:
        rows.append(
            [r["label"], r["working_size"], "ours, median"] + [f"{r['stages'][k]['median_ms']:.1f}" for k in keys]
        )
        rows.append(["", "", "ours, p95"] + [f"{r['stages'][k]['p95_ms']:.1f}" for k in keys])
        if r["paper"]:
            rows.append(["", "", "paper"] + [f"{r['paper'][k]:.1f}" for k in keys])
    lines += markdown_table(head, rows, left=3)
    lines += [
        "",
        "Process CPU time per frame (what one core spent; equal to the wall clock when the core was "
        "not shared), and the hybrid's voting split:",
        "",
    ]
    lines += markdown_table(
        ["resolution", "CPU median (ms)", "CPU p95 (ms)", "frames/s (CPU median)", "won by local", "won by database"],
        [
            [
                r["label"],
                f"{r['cpu_total']['median_ms']:.1f}",
                f"{r['cpu_total']['p95_ms']:.1f}",
                f"{1e3 / r['cpu_total']['median_ms']:.0f}",
                f"{100 * r['winner_shares'].get('local', 0):.0f}%",
                f"{100 * r['winner_shares'].get('database', 0):.0f}%",
            ]
            for r in results["resolutions"]
        ],
    )
    if results.get("distances"):
        lines += ["", *distance_markdown(results["distances"])]
    lines += [
        "",
        "## Geodesic extrema: nodes visited per pass (the paper's Fig. 3)",
        "",
        "Per frame, 20 extrema on the body graph. Pass 0 is the full Dijkstra from the centroid; a later pass "
        "adds the last extremum as a source. Incremental: our kernel, which relaxes only the nodes that get "
        "closer to the new source; restarting: the same kernel run from scratch from all sources each pass; "
        "scipy: `scipy.sparse.csgraph.dijkstra(indices=sources, min_only=True)` each pass (a full run "
        "settles every node). Medians over frames; 'agree' is the share of frames with the same 20 extrema "
        "as the incremental variant.",
        "",
    ]
    rows = []
    for r in results["resolutions"]:
        ex = r["extrema"]
        for name, v in ex["variants"].items():
            later = [x for x in v["visits_median"][1:] if x is not None]
            rows.append(
                [
                    r["label"],
                    name,
                    str(ex["nodes"]),
                    _num(v["visits_median"][0]),
                    _num(float(np.mean(later)) if later else None),
                    f"{v['first_pass_ms']:.3f}",
                    f"{v['later_pass_ms']:.3f}",
                    f"{v['total_ms']:.2f}",
                    "-" if name == "incremental" else f"{100 * ex['agree'][name]:.0f}%",
                ]
            )
    lines += markdown_table(
        [
            "resolution",
            "variant",
            "graph nodes",
            "pass 0 visits",
            "later pass visits (mean)",
            "pass 0 (ms)",
            "later pass (ms)",
            "20 extrema (ms)",
            "agree",
        ],
        rows,
        left=2,
    )
    return "\n".join(lines) + "\n"


def _num(value: float | None) -> str:
    return "-" if value is None else f"{value:.0f}"
