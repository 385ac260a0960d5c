"""What ``depthpose bench faults`` sends and runs: hostile messages, a camera that stalls, the report.

- :func:`hostile_payloads`: mutated and random variants of a valid message (what an intruder or a
  broken client puts on a key): random bytes, truncations, bit flips, and msgpack maps with a field
  removed, retyped or set out of range (those pass the parser and test the validation).
- :func:`stalling_source`: a plug-in camera (``plugin:depthpose.bench.faults:stalling_source``)
  delivering the simulator's frames that blocks in ``frames()`` while a file exists, as a camera
  whose driver hangs.
- :func:`markdown`: the report of a run, beside the targets of :data:`TARGETS`.
"""

from __future__ import annotations

import math
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import msgpack
import numpy as np

from depthpose.bench.common import markdown_table
from depthpose.sources.base import FrameSource, SourceFrame

#: How each hostile variant is made (the report counts them).
MUTATIONS: tuple[str, ...] = ("random", "truncated", "bitflip", "field")

#: Values a mutated field takes: wrong types, out of range, non-finite, oversized.
_HOSTILE_VALUES: tuple[Any, ...] = (
    None,
    True,
    -1,
    2**63 - 1,
    -(2**63),
    math.nan,
    math.inf,
    "",
    "x" * 70_000,  # past the decoder's string limit
    b"\x00" * 17,
    [],
    [1.0] * 5000,  # past the decoder's array limit
    {},
    {"dtype": "<u2", "shape": [1 << 30, 1 << 30], "data": b""},  # an array claiming 2**60 items
    {"dtype": "|O", "shape": [1], "data": b"\x00" * 8},
)

#: The targets the figures are held against (docs/services.md, issue 15).
TARGETS: dict[str, str] = {
    "hostile": "no process dies, pose rate >= 95 % of before, RSS growth < 20 MB per process",
    "kill": "poses back <= 1.5 s after the SIGKILL",
    "router": "poses back <= 3 s after the restart",
    "stall": "/health 503 within 3 s, capture restarted within 10 s",
    "cameras": "gateway RSS growth < 50 MB, the real camera still served",
}


def _mutate_field(wire: dict, rng: np.random.Generator) -> dict:
    """``wire`` (a decoded message map) with one field, top-level or one level down, removed or replaced."""
    target = wire
    nested = [k for k, v in wire.items() if isinstance(v, dict) and v]
    if nested and rng.random() < 0.4:
        target = wire[nested[rng.integers(len(nested))]]
    keys = list(target)
    if not keys:
        return wire
    key = keys[rng.integers(len(keys))]
    if rng.random() < 0.2:
        del target[key]
    else:
        target[key] = _HOSTILE_VALUES[rng.integers(len(_HOSTILE_VALUES))]
    return wire


def hostile_payload(valid: bytes, rng: np.random.Generator, mutation: str) -> bytes:
    """One hostile variant of the valid message ``valid`` made by ``mutation`` (one of :data:`MUTATIONS`)."""
    if mutation == "random":
        return rng.bytes(int(rng.integers(0, 4096)))
    if mutation == "truncated":
        return valid[: int(rng.integers(0, max(1, len(valid))))]
    if mutation == "bitflip":
        data = bytearray(valid)
        for i in rng.integers(0, len(data), size=int(rng.integers(1, 9))):
            data[i] ^= 1 << int(rng.integers(8))
        return bytes(data)
    if mutation == "field":
        wire = msgpack.unpackb(valid, raw=False)
        return msgpack.packb(_mutate_field(wire, rng), use_bin_type=True)
    raise ValueError(f"`mutation` must be one of {', '.join(MUTATIONS)}, got {mutation!r}")


def hostile_payloads(valid: bytes, n: int, *, seed: int = 0) -> Iterator[tuple[str, bytes]]:
    """``n`` (mutation, payload) hostile variants of ``valid``, the mutations in turn."""
    rng = np.random.default_rng(seed)
    for k in range(n):
        mutation = MUTATIONS[k % len(MUTATIONS)]
        yield mutation, hostile_payload(valid, rng, mutation)


# ----------------------------------------------------------------------------- a stalling camera


class StallingSource:
    """The simulator's frames, blocking in :meth:`frames` while ``stall_file`` exists."""

    def __init__(self, inner: FrameSource, stall_file: Path) -> None:
        self._inner = inner
        self.stall_file = stall_file
        self.intrinsics = inner.intrinsics
        self.background = inner.background

    def frames(self) -> Iterator[SourceFrame]:
        for frame in self._inner.frames():
            while self.stall_file.exists():
                time.sleep(0.02)  # the driver hangs: no frame, no error
            yield frame

    def close(self) -> None:
        self._inner.close()


def stalling_source(options: dict[str, str]) -> StallingSource:
    """The plug-in factory: options ``stall_file`` (required), ``clip``, ``camera``, ``seconds``,
    ``fps`` and ``data`` (the data directory) of the looped simulator inside."""
    from depthpose.sources.base import SourceError
    from depthpose.sources.spec import DEFAULT_CLIP, SimulatorOptions, SourceOptions, open_source

    if "stall_file" not in options:
        raise SourceError("the stalling plug-in needs --plugin-option stall_file=PATH")
    seconds = options.get("seconds")
    inner = open_source(
        f"sim:{options.get('clip', DEFAULT_CLIP)}",
        SourceOptions(
            fps=float(options.get("fps", 30.0)),
            loop=True,
            simulator=SimulatorOptions(
                camera=options.get("camera", "sr4000"), seconds=float(seconds) if seconds else None
            ),
            data_dir=Path(options["data"]) if options.get("data") else None,
        ),
    )
    return StallingSource(inner, Path(options["stall_file"]))


# ----------------------------------------------------------------------------- the report


def _s(seconds: float | None) -> str:
    return "-" if seconds is None else f"{seconds:.2f} s"


def markdown(results: dict, *, header: str) -> str:
    """The report of a run as Markdown: one table per part, each beside its target (the parts run
    before a part the system did not recover from, and that part's reason)."""
    lines = ["# depthpose bench faults", "", header, ""]
    if "hostile" in results:
        lines += _hostile_markdown(results["hostile"])
    rows = [
        [f"SIGKILL {k['service']}", _s(k["restarted_s"]), _s(k["back_s"]), k["back_means"]]
        for k in results.get("kills", [])
    ]
    if "router" in results:
        r = results["router"]
        rows.append(["router restart (SIGTERM)", _s(r["restarted_s"]), _s(r["back_s"]), r["back_means"]])
    if "stall" in results:
        st = results["stall"]
        rows.append(["stalled source", _s(st["restarted_s"]), _s(st["back_s"]), st["back_means"]])
    if rows:
        targets = "; ".join(f"{k}: {TARGETS[k]}" for k in ("kill", "router", "stall"))
        lines += ["## SIGKILL, router restart, stalled source", "", f"Targets: {targets}.", ""]
        lines += markdown_table(["fault", "restarted after", "back after", "back means"], rows, left=1)
        lines.append("")
    if "stall" in results:
        lines += [f"Stalled source: `/health` 503 after {_s(results['stall']['health_503_s'])}.", ""]
    if "cameras" in results:
        c = results["cameras"]
        lines += [
            f"## {c['cameras']} camera ids at the gateway",
            "",
            f"Target: {TARGETS['cameras']}.",
            "",
            f"Gateway RSS {c['rss_before_mb']:.1f} MB before, {c['rss_after_mb']:.1f} MB after "
            f"({c['rss_growth_mb']:+.1f} MB); camera states forgotten {c['cameras_forgotten']}, cameras listed "
            f"{c['cameras_listed']}; the real camera served after: {'yes' if c['real_camera_served'] else 'NO'}.",
            "",
        ]
    if "stopped" in results:
        stopped = results["stopped"]
        lines += ["## Stopped", "", f"At {stopped['part']}: {stopped['reason']}; the parts after it did not run.", ""]
    return "\n".join(lines)


def _hostile_markdown(hostile: dict) -> list[str]:
    lines = [
        f"## Hostile messages: {hostile['messages_per_key']} per key on {len(hostile['keys'])} keys",
        "",
        f"Target: {TARGETS['hostile']}.",
        "",
        f"Processes {hostile['processes_before']} before, {hostile['processes_after']} after, restarts "
        f"{hostile['restarts']}; poses/s {hostile['pose_fps_before']:.1f} before, "
        f"{hostile['pose_fps_during']:.1f} during ({100 * hostile['pose_fps_ratio']:.0f} %), "
        f"{hostile['pose_fps_after']:.1f} after; {hostile['seconds']:.1f} s of sending.",
        "",
    ]
    lines += markdown_table(
        ["process", "RSS before (MB)", "after (MB)", "growth (MB)", "rejected"],
        [
            [
                name,
                f"{m['rss_before_mb']:.1f}",
                f"{m['rss_after_mb']:.1f}",
                f"{m['rss_growth_mb']:+.1f}",
                str(hostile["rejected"].get(name, 0)),
            ]
            for name, m in hostile["memory"].items()
        ],
    )
    return lines + ["", f"Rejected by reason (all services): {_reasons(hostile['rejected_by_reason'])}.", ""]


def _reasons(counts: dict[str, int]) -> str:
    return ", ".join(f"{k} {v}" for k, v in sorted(counts.items())) or "none"
