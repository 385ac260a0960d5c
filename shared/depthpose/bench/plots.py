"""The benchmarks' figures as PNG (matplotlib, Agg backend), drawn from the results documents.

Accuracy: :func:`sequence_bars` (per-sequence mean error of the three modes, the form of the
paper's Fig. 5) and :func:`error_over_time` (one sequence frame by frame); on real depth,
:func:`real_bars` (per action and joint, against the Kinect SDK's skeleton).  Speed:
:func:`stage_bars` (the paper's Table 1 as stacked bars) and :func:`extrema_passes` (nodes
visited per pass of the geodesic extrema, the paper's Fig. 3).
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

MODE_COLOURS = {"hybrid": "#1f4e9c", "local": "#e08a1e", "db": "#3d9a4a"}
WINNER_COLOURS = {"local": "#e08a1e", "database": "#3d9a4a", "none": "#b0b0b0"}
STAGE_COLOURS = {
    "prep": "#7f7f7f",
    "local_opt": "#e08a1e",
    "extrema": "#1f4e9c",
    "lookup": "#3d9a4a",
    "voting": "#9c3d8f",
}
VARIANT_COLOURS = {"incremental": "#1f4e9c", "restarting": "#c0392b", "scipy": "#7f7f7f"}


#: Sequences per row of :func:`sequence_bars` (longer suites wrap onto further rows).
BARS_PER_ROW = 21


def sequence_bars(results: dict, path: Path) -> Path:
    """Mean joint error per sequence, one bar per mode (paper Fig. 5); returns ``path``."""
    sequences = results["sequences"]
    modes = results["modes"]
    rows = [sequences[i : i + BARS_PER_ROW] for i in range(0, len(sequences), BARS_PER_ROW)]
    width = 0.8 / len(modes)
    values = {
        m: [np.nan if s["modes"][m]["mean_mm"] is None else s["modes"][m]["mean_mm"] for s in sequences] for m in modes
    }
    top = 1.08 * np.nanmax([v for vs in values.values() for v in vs] + [1.0])
    within = 1000.0 * results["params"]["within_m"]
    slots = max(len(r) for r in rows)
    fig, axes = plt.subplots(
        len(rows), 1, figsize=(max(8.0, 0.5 * slots + 2.0), 4.0 * len(rows) + 0.6), layout="constrained", squeeze=False
    )
    start = 0
    for ax, row in zip(axes[:, 0], rows):
        x = np.arange(len(row))
        for k, mode in enumerate(modes):
            ax.bar(
                x + (k - (len(modes) - 1) / 2) * width,
                values[mode][start : start + len(row)],
                width,
                label=mode,
                color=MODE_COLOURS.get(mode),
            )
        ax.axhline(within, color="black", linewidth=0.8, linestyle="--")
        ax.annotate(f" {within:.0f} mm", (1.0, within), xycoords=("axes fraction", "data"), va="center", fontsize=8)
        ax.set_xticks(
            x,
            [s["name"] + (" (own)" if s["own_body"] else "") + (" *" if s["loss"] else "") for s in row],
            rotation=50,
            ha="right",
            fontsize=8,
        )
        ax.set_xlim(-0.6, slots - 0.4)
        ax.set_ylim(0, top)
        ax.set_ylabel("mean joint error (mm)")
        ax.grid(axis="y", alpha=0.3)
        start += len(row)
    axes[0, 0].set_title(
        f"Mean joint error per sequence and mode ({results['suite']} suite; * injected loss"
        + (";\n(own): on the tracking model's own body" if any(s["own_body"] for s in sequences) else "")
        + ")"
    )
    axes[0, 0].legend(ncols=len(modes), loc="upper right", fontsize=9)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def error_over_time(results: dict, name: str, path: Path) -> Path:
    """Mean joint error of sequence ``name`` frame by frame for each mode, and the hybrid's vote."""
    seq = next((s for s in results["sequences"] if s["name"] == name), None)
    if seq is None:
        raise ValueError(f"`name`: no sequence {name!r} in the results")
    modes = results["modes"]
    t = np.arange(seq["frames"]) / seq["fps"]
    fig, (ax, strip) = plt.subplots(
        2, 1, figsize=(10, 5.2), sharex=True, layout="constrained", gridspec_kw={"height_ratios": [6, 1]}
    )
    for mode in modes:
        values = np.array([np.nan if v is None else v for v in seq["modes"][mode]["frame_error_mm"]])
        ax.plot(
            t,
            values,
            label=f"{mode} (mean {seq['modes'][mode]['mean_mm']:.0f} mm)",
            color=MODE_COLOURS.get(mode),
            linewidth=1.3,
        )
    ax.axhline(1000.0 * results["params"]["within_m"], color="black", linewidth=0.8, linestyle="--")
    if seq["loss"] is not None:
        ax.axvline(
            seq["loss"]["frame"] / seq["fps"],
            color="red",
            linewidth=1.0,
            linestyle=":",
            label=f"injected {seq['loss']['kind']}",
        )
    ax.set_ylabel("mean joint error (mm)")
    ax.set_ylim(bottom=0)
    ax.set_title(f"{seq['name']}: {seq['description']}", fontsize=10)
    ax.legend(fontsize=8, loc="upper left")
    ax.grid(alpha=0.3)
    voter = "hybrid" if "hybrid" in modes else modes[0]
    winners = seq["modes"][voter]["winners"]
    for w, colour in WINNER_COLOURS.items():
        frames = [i for i, x in enumerate(winners) if x == w]
        if frames:
            strip.bar(t[frames], 1.0, width=1.0 / seq["fps"], color=colour, label=w, align="edge")
    strip.set_yticks([])
    strip.set_ylabel(f"{voter}\nwinner", fontsize=8)
    strip.set_xlabel("time (s)")
    strip.legend(ncols=3, fontsize=7, loc="upper right", bbox_to_anchor=(1.0, -0.6))
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def stage_bars(results: dict, path: Path) -> Path:
    """Median time per stage as stacked bars, ours beside the paper's Table 1; returns ``path``."""
    stages = ("prep", "local_opt", "extrema", "lookup", "voting")
    labels, rows = [], []
    for r in results["resolutions"]:
        labels.append(f"{r['label']}: ours")
        rows.append([r["stages"][s]["median_ms"] for s in stages] + [r["stages"]["total"]["median_ms"]])
        if r["paper"]:
            labels.append(f"{r['label']}: paper")
            rows.append([r["paper"][s] for s in stages] + [r["paper"]["total"]])
    y = np.arange(len(rows))[::-1]
    fig, ax = plt.subplots(figsize=(9, 0.55 * len(rows) + 1.6), layout="constrained")
    left = np.zeros(len(rows))
    for k, stage in enumerate(stages):
        values = np.array([row[k] for row in rows])
        ax.barh(y, values, left=left, color=STAGE_COLOURS[stage], label=stage.replace("_", " "), height=0.6)
        left += values
    for yi, row, end in zip(y, rows, left):
        ax.text(end, yi, f"  {row[-1]:.1f} ms (sum of stages {end:.1f})", va="center", fontsize=8)
    ax.set_yticks(y, labels, fontsize=9)
    ax.set_xlim(0, 1.45 * max(left))
    ax.set_xlabel("median ms per frame")
    ax.set_title(
        "Time per stage (the paper's Table 1: one 2.6 GHz core, C++; ours: one thread, Python/numba)", fontsize=10
    )
    ax.legend(ncols=len(stages), fontsize=8, loc="upper center", bbox_to_anchor=(0.5, -0.12))
    ax.grid(axis="x", alpha=0.3)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def extrema_passes(results: dict, path: Path) -> Path:
    """Nodes visited per pass of the geodesic extrema, per resolution and variant (paper Fig. 3)."""
    rows = results["resolutions"]
    fig, axes = plt.subplots(1, len(rows), figsize=(4.6 * len(rows), 4.2), layout="constrained", squeeze=False)
    for ax, r in zip(axes[0], rows):
        ex = r["extrema"]
        for name, v in ex["variants"].items():
            med = np.array([np.nan if x is None else x for x in v["visits_median"]])
            lo = np.array([np.nan if x is None else x for x in v["visits_p10"]])
            hi = np.array([np.nan if x is None else x for x in v["visits_p90"]])
            passes = np.arange(len(med))
            # scipy settles every node, as the restarting kernel does: a wide pale line under it
            style = (
                {"linewidth": 6.0, "alpha": 0.45, "zorder": 1}
                if name == "scipy"
                else {"marker": "o", "markersize": 3, "zorder": 2}
            )
            ax.plot(passes, med, color=VARIANT_COLOURS[name], label=f"{name} ({v['total_ms']:.2f} ms / 20)", **style)
            ax.fill_between(passes, lo, hi, color=VARIANT_COLOURS[name], alpha=0.15, linewidth=0)
        ax.set_yscale("log")
        ax.set_xticks(range(0, len(ex["variants"]["incremental"]["visits_median"]), 2))
        ax.set_xlabel("pass (0: from the centroid; k: after extremum k)")
        ax.set_title(f"{r['label']}: {ex['nodes']} nodes (median), {ex['frames']} frames", fontsize=10)
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=8, title="median time for 20 extrema", title_fontsize=8)
    axes[0][0].set_ylabel("nodes visited (median, p10-p90 band)")
    fig.suptitle("Geodesic extrema: nodes visited per pass (the paper's Fig. 3)", fontsize=11)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def real_bars(results: dict, path: Path) -> Path:
    """The real-sensor benchmark (:mod:`depthpose.bench.real`): per action and per joint, the
    distance to the Kinect SDK's skeleton of each mode, raw (full bars) and offset-corrected
    (hatched); returns ``path``."""
    modes = results["modes"]
    by_mode = results["by_mode"]
    actions = list(by_mode[modes[0]]["by_action"])
    joints = results["joint_names"]
    panels = [
        (
            "per action",
            [f"{a} {by_mode[modes[0]]['by_action'][a]['name']}" for a in actions],
            lambda m, key: [by_mode[m]["by_action"][a][key] for a in actions],
        ),
        ("per joint", joints, lambda m, key: [by_mode[m]["overall"][f"per_joint_{key}"][n] for n in joints]),
    ]
    within = 1000.0 * results["within_m"]
    fig, axes = plt.subplots(2, 1, figsize=(max(9.0, 0.55 * len(actions) + 2.0), 9.0), layout="constrained")
    width = 0.8 / len(modes)
    for ax, (title, labels, values) in zip(axes, panels):
        x = np.arange(len(labels))
        for k, mode in enumerate(modes):
            offset = (k - (len(modes) - 1) / 2) * width
            raw = [np.nan if v is None else v for v in values(mode, "raw_mm")]
            corr = [np.nan if v is None else v for v in values(mode, "corrected_mm")]
            ax.bar(x + offset, raw, width, color=MODE_COLOURS.get(mode), alpha=0.45, label=f"{mode} raw")
            ax.bar(x + offset, corr, width * 0.55, color=MODE_COLOURS.get(mode), label=f"{mode} offset-corrected")
        ax.axhline(within, color="black", linewidth=0.8, linestyle="--")
        ax.set_xticks(x, labels, rotation=50, ha="right", fontsize=8)
        ax.set_ylabel("distance to the Kinect SDK skeleton (mm)")
        ax.set_title(
            f"UTD-MHAD, {title}: raw (wide, light) and offset-corrected (narrow) - a peer's skeleton, not ground truth",
            fontsize=10,
        )
        ax.grid(axis="y", alpha=0.3)
    axes[0].legend(ncols=len(modes), fontsize=8, loc="upper right")
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
