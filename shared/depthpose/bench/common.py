"""Helpers shared by the benchmarks: progress reporting and Markdown tables."""

from __future__ import annotations

from collections.abc import Callable, Sequence

#: ``progress(frames, label)``: ``frames`` more frames done, in the step named ``label``.
Progress = Callable[[int, str], None]


def stepper(progress: Progress | None, label: str) -> Callable[[int], None] | None:
    """A per-frame callback taking the cumulative count (as :func:`~depthpose.tracker.evaluate.track_recording`
    and :func:`~depthpose.sim.simulate.simulate_clip` call it) that reports increments to ``progress``."""
    if progress is None:
        return None
    done = [0]

    def step(count: int) -> None:
        progress(count - done[0], label)
        done[0] = count

    return step


def markdown_table(headers: Sequence[str], rows: Sequence[Sequence[str]], *, left: int = 1) -> list[str]:
    """The lines of a Markdown table; the first ``left`` columns are text (left-aligned), the others numbers."""
    if any(len(row) != len(headers) for row in rows):
        raise ValueError(f"every row must have {len(headers)} cells")
    aligns = ["---"] * left + ["---:"] * (len(headers) - left)
    out = ["| " + " | ".join(headers) + " |", "| " + " | ".join(aligns) + " |"]
    out += ["| " + " | ".join(row) + " |" for row in rows]
    return out


def mm_cell(value: float | None) -> str:
    """A length in millimetres as a table cell, to the millimetre ('-' for none)."""
    return "-" if value is None else f"{value:.0f}"


def int_cell(value: int | None) -> str:
    """A count as a table cell ('-' for none)."""
    return "-" if value is None else str(value)
