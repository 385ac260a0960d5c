"""Biovision BVH motion files (as converted from the CMU database, e.g. by cgspeed).

A BVH file is a joint tree (``HIERARCHY``: ``ROOT``/``JOINT`` blocks with an ``OFFSET``
from the parent, the ``CHANNELS`` it animates, in any order, and ``End Site`` leaves)
followed by ``MOTION``: ``Frames: N``, ``Frame Time: dt`` and N lines of channel values in
the order the channels were declared.

Kinematics (the common reading of the format): a joint's local rotation is the product of
its rotation channels in the order listed (``Zrotation Yrotation Xrotation`` gives
``Rz Ry Rx``), angles in degrees; a joint's translation from its parent is its ``OFFSET``,
with any position channel replacing the matching offset component (so the root's
``Xposition Yposition Zposition`` are its world position).  The rest pose has every channel
zero except the root's position, which is its offset; its bones lie along the offsets.

As a :class:`~depthpose.motion.clip.SourceMotion`, every joint is a bone: its head is the
joint, its tail the first child joint (or its End Site; the joint itself for a bare leaf),
its rotation the joint's world rotation.  In a CMU conversion a BVH joint is the start of
the ASF bone of the same meaning (``LeftUpLeg`` = ``lfemur`` starts at the hip), so the
bones agree with :func:`depthpose.motion.asf.load_asf_amc`.

Units are not stored in BVH.  Unless ``scale`` is given, the unit is guessed from the size
of the rest figure: the candidate unit (:data:`UNIT_CANDIDATES`) that makes the figure's
largest extent closest (by ratio) to :data:`NOMINAL_FIGURE_SIZE_M`.  Between neighbouring
candidates the sizes differ by a factor of 2.2 or more, so any figure between about 1.1 m
and 2.5 m tall (or wide, in a T-pose) is read in the right unit; a child or a fragment of a
skeleton needs an explicit ``scale``.
"""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass

import numpy as np

from depthpose.motion.clip import MotionFormatError, SourceMotion, compose_axis_rotations

log = logging.getLogger(__name__)

#: Metres per unit of the units a BVH body is found in.  cgspeed's CMU conversions keep
#: the ASF unit (inches / 0.45); exporters write metres, centimetres, millimetres or inches.
UNIT_CANDIDATES: dict[str, float] = {
    "m": 1.0,
    "cmu": 0.0254 / 0.45,
    "inch": 0.0254,
    "cm": 0.01,
    "mm": 0.001,
}
#: The largest extent of a standing adult's joints (height from the toes to the top of the
#: head, or the arm span in a T-pose): the size the unit guess aims at.
NOMINAL_FIGURE_SIZE_M = 1.65

_CHANNELS = {f"{axis}{kind}": (kind, axis.lower()) for axis in "XYZ" for kind in ("position", "rotation")}


@dataclass
class _Joint:
    name: str
    parent: int
    line: int
    offset: np.ndarray | None = None
    channels: tuple[tuple[str, str], ...] = ()  # (kind, axis) in file order
    end_site: np.ndarray | None = None


class _Tokens:
    """Whitespace tokens of the HIERARCHY part, each with its line number."""

    def __init__(self, file: str, items: list[tuple[str, int]], last_line: int):
        self.file, self.items, self.pos, self.last_line = file, items, 0, last_line

    def error(self, line: int | None, reason: str) -> MotionFormatError:
        return MotionFormatError(self.file, line, reason)

    def next(self, context: str) -> tuple[str, int]:
        if self.pos >= len(self.items):
            raise self.error(self.last_line, f"unexpected end of the HIERARCHY in {context}")
        self.pos += 1
        return self.items[self.pos - 1]

    def expect(self, word: str, context: str) -> int:
        token, line = self.next(context)
        if token != word:
            raise self.error(line, f"expected {word!r} in {context}, got {token!r}")
        return line

    def numbers(self, count: int, what: str) -> np.ndarray:
        values = []
        for _ in range(count):
            token, line = self.next(what)
            try:
                values.append(float(token))
            except ValueError:
                raise self.error(line, f"expected {count} numbers for {what}, got {token!r}") from None
        return np.array(values)


def _parse_joint(tokens: _Tokens, joints: list[_Joint], name: str, parent: int, line: int) -> None:
    index = len(joints)
    joint = _Joint(name=name, parent=parent, line=line)
    joints.append(joint)
    context = f"joint {name!r}"
    tokens.expect("{", context)
    while True:
        token, line = tokens.next(context)
        if token == "OFFSET":
            if joint.offset is not None:
                raise tokens.error(line, f"{context} has two OFFSETs")
            joint.offset = tokens.numbers(3, f"the OFFSET of {name}")
        elif token == "CHANNELS":
            if joint.channels:
                raise tokens.error(line, f"{context} has two CHANNELS lines")
            count_token, _ = tokens.next(context)
            names = []
            while tokens.pos < len(tokens.items) and tokens.items[tokens.pos][1] == line:
                names.append(tokens.next(context)[0])
            if not count_token.isdigit() or int(count_token) != len(names):
                raise tokens.error(
                    line, f"CHANNELS of {name} says {count_token} but names {len(names)} channels: {' '.join(names)!r}"
                )
            unknown = [t for t in names if t not in _CHANNELS]
            if unknown:
                raise tokens.error(
                    line, f"unknown channel {unknown[0]!r} for {name} (expected Xposition ... Zrotation)"
                )
            if len(set(names)) != len(names):
                raise tokens.error(line, f"CHANNELS of {name} repeat a channel")
            joint.channels = tuple(_CHANNELS[t] for t in names)
        elif token == "JOINT":
            child, child_line = tokens.next(context)
            _parse_joint(tokens, joints, child, index, child_line)
        elif token == "End":
            tokens.expect("Site", context)
            if joint.end_site is not None:
                raise tokens.error(line, f"{context} has two End Sites")
            tokens.expect("{", f"the End Site of {name}")
            tokens.expect("OFFSET", f"the End Site of {name}")
            joint.end_site = tokens.numbers(3, f"the End Site OFFSET of {name}")
            tokens.expect("}", f"the End Site of {name}")
        elif token == "}":
            if joint.offset is None:
                raise tokens.error(line, f"{context} (line {joint.line}) has no OFFSET")
            return
        else:
            raise tokens.error(line, f"unexpected {token!r} in {context}")


def _read_frames(file: str, lines: list[str], start: int, width: int) -> tuple[np.ndarray, float]:
    """``Frames:``, ``Frame Time:`` and the frame lines from 0-based line ``start`` on."""
    rows = [(i + 1, line.split()) for i, line in enumerate(lines[start:], start=start)]
    rows = [(n, t) for n, t in rows if t]
    if len(rows) < 2:
        raise MotionFormatError(file, len(lines), "unexpected end of file before 'Frames:' and 'Frame Time:'")
    (frames_line, frames_tokens), (time_line, time_tokens) = rows[0], rows[1]
    if frames_tokens[:1] != ["Frames:"] or len(frames_tokens) != 2 or not frames_tokens[1].isdigit():
        raise MotionFormatError(file, frames_line, f"expected 'Frames: N', got {' '.join(frames_tokens)!r}")
    if time_tokens[:2] != ["Frame", "Time:"] or len(time_tokens) != 3:
        raise MotionFormatError(file, time_line, f"expected 'Frame Time: seconds', got {' '.join(time_tokens)!r}")
    try:
        frame_time = float(time_tokens[2])
    except ValueError:
        frame_time = np.nan
    if not (np.isfinite(frame_time) and frame_time > 0):
        raise MotionFormatError(file, time_line, f"Frame Time must be > 0 seconds, got {time_tokens[2]!r}")
    n_frames = int(frames_tokens[1])
    if n_frames == 0:
        raise MotionFormatError(file, frames_line, "no frames ('Frames: 0')")
    data = rows[2:]
    if len(data) > n_frames:
        raise MotionFormatError(file, data[n_frames][0], f"more frame lines than 'Frames: {n_frames}'")
    if len(data) < n_frames:
        raise MotionFormatError(
            file, len(lines), f"'Frames: {n_frames}' but the file ends after {len(data)} frame lines"
        )
    values = np.empty((n_frames, width))
    for k, (lineno, tokens) in enumerate(data):
        if len(tokens) != width:
            raise MotionFormatError(file, lineno, f"expected {width} channel values, got {len(tokens)}")
        try:
            values[k] = np.array(tokens, dtype=np.float64)
        except ValueError:
            raise MotionFormatError(file, lineno, "frame values are not all numbers") from None
    return values, frame_time


def guess_unit_scale(figure_size: float) -> tuple[str, float]:
    """The unit of :data:`UNIT_CANDIDATES` that makes a figure ``figure_size`` units large
    closest (by ratio) to :data:`NOMINAL_FIGURE_SIZE_M`; returns (name, metres per unit)."""
    if not (np.isfinite(figure_size) and figure_size > 0):
        raise ValueError(f"`figure_size` must be > 0, got {figure_size!r}")
    name = min(UNIT_CANDIDATES, key=lambda u: abs(np.log(figure_size * UNIT_CANDIDATES[u] / NOMINAL_FIGURE_SIZE_M)))
    return name, UNIT_CANDIDATES[name]


def load_bvh(path: str | os.PathLike, *, scale: float | None = None) -> SourceMotion:
    """Load a BVH file as a :class:`SourceMotion` in metres.

    Parameters
    ----------
    path : path-like
    scale : float, keyword-only
        Metres per file unit; by default guessed from the rest figure's size (see the module
        docstring).

    Returns
    -------
    SourceMotion
        One bone per BVH joint (End Sites are tails, not bones), ``fps = 1 / Frame Time``.

    Raises
    ------
    MotionFormatError
        Malformed hierarchy (missing braces, OFFSET, unknown channels, a CHANNELS count that
        does not match the names), a frame line whose value count is not the total channel
        count, more or fewer frame lines than ``Frames:``.
    """
    file = os.path.basename(os.fspath(path))
    with open(path, encoding="utf-8", errors="replace") as f:
        lines = f.read().splitlines()
    motion_line = next((i for i, line in enumerate(lines) if line.split()[:1] == ["MOTION"]), None)
    if motion_line is None:
        raise MotionFormatError(file, None, "no MOTION section")
    items = [(token, i + 1) for i, line in enumerate(lines[:motion_line]) for token in line.split()]
    tokens = _Tokens(file, items, motion_line + 1)
    tokens.expect("HIERARCHY", "the header")
    tokens.expect("ROOT", "HIERARCHY")
    root_name, root_line = tokens.next("HIERARCHY")
    joints: list[_Joint] = []
    _parse_joint(tokens, joints, root_name, -1, root_line)
    if tokens.pos < len(tokens.items):
        token, line = tokens.items[tokens.pos]
        raise tokens.error(line, f"unexpected {token!r} after the ROOT joint (one ROOT is supported)")

    width = sum(len(j.channels) for j in joints)
    values, frame_time = _read_frames(file, lines, motion_line + 1, width)
    n_frames, n_joints = len(values), len(joints)

    parents = np.array([j.parent for j in joints], dtype=np.int64)
    rest_heads = np.empty((n_joints, 3))
    for i, j in enumerate(joints):
        rest_heads[i] = j.offset if j.parent < 0 else rest_heads[j.parent] + j.offset
    ends = [rest_heads[i] + j.end_site for i, j in enumerate(joints) if j.end_site is not None]
    if scale is None:
        points = np.concatenate([rest_heads, np.reshape(ends, (-1, 3))])
        unit, scale = guess_unit_scale(float(np.max(np.ptp(points, axis=0))))
        log.info("%s: BVH unit guessed as %r (%g m) from the figure size", file, unit, scale)
    elif not (np.isfinite(scale) and scale > 0):
        raise ValueError(f"`scale` must be > 0 metres per unit, got {scale!r}")

    # Strategy: per joint, (T, 3) translations and (T, 3, 3) rotations from its channel
    # columns, then one pass from the root down, every step vectorised over the frames.
    heads = np.empty((n_frames, n_joints, 3))
    rotations = np.empty((n_frames, n_joints, 3, 3))
    column = 0
    for i, j in enumerate(joints):
        translation = np.broadcast_to(j.offset, (n_frames, 3)).copy()
        axes, angle_columns = "", []
        for kind, axis in j.channels:
            if kind == "position":
                translation[:, "xyz".index(axis)] = values[:, column]
            else:
                axes += axis
                angle_columns.append(column)
            column += 1
        local = compose_axis_rotations(axes, np.radians(values[:, angle_columns]))
        if j.parent < 0:
            rotations[:, i] = local
            heads[:, i] = translation * scale
        else:
            rotations[:, i] = rotations[:, j.parent] @ local
            heads[:, i] = heads[:, j.parent] + (rotations[:, j.parent] @ translation[..., None])[..., 0] * scale

    tails = heads.copy()
    rest_tails = rest_heads.copy()
    first_child = {}
    for i in range(n_joints - 1, 0, -1):
        first_child[int(parents[i])] = i
    for i, j in enumerate(joints):
        if i in first_child:
            tails[:, i] = heads[:, first_child[i]]
            rest_tails[i] = rest_heads[first_child[i]]
        elif j.end_site is not None:
            tails[:, i] = heads[:, i] + rotations[:, i] @ (j.end_site * scale)
            rest_tails[i] = rest_heads[i] + j.end_site
    return SourceMotion(
        fps=1.0 / frame_time,
        source=file,
        bone_names=tuple(j.name for j in joints),
        parents=parents,
        rest_heads=rest_heads * scale,
        rest_tails=rest_tails * scale,
        heads=heads,
        tails=tails,
        rotations=rotations,
    )
