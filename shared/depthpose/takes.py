"""Takes: the poses of one tracked person over time, written as Biovision BVH.

A :class:`Take` is one person's poses at the capture rate (a frame without the person holds
the nearest pose the take has).  It comes from a ``depthpose track`` result
(:func:`take_from_result`, ``depthpose export bvh``) or from the pose messages of the running
system (:class:`TakeRecorder`, ``depthpose watch --bvh``): one code path writes both
(:func:`write_bvh`).  A take is named by its person (:func:`take_paths`): the camera for the
first person a camera tracked, ``<camera>-<person id>`` for the others.

The BVH file (the reading of the format is :mod:`depthpose.motion.bvh`'s: a joint's local
rotation is the product of its rotation channels in the order listed, angles in degrees):

- **Units: centimetres** (:data:`UNIT_M`); angles in degrees.
- **Axes: the camera frame** (Kinect SDK axes: +X to the camera's left, +Y up, +Z away from the
  camera), so the root's positions are where the camera saw the person.
- **Rest pose**: a T-pose facing +Z, the person's left at +X (:data:`REST_DIRECTIONS`), with
  the person's bone lengths: the take's last pose's (after the tracker has learnt the person's
  shape, ``depthpose.tracker.personalise``).
- **Channels**: the root ``Xposition Yposition Zposition Zrotation Xrotation Yrotation``,
  every other joint ``Zrotation Xrotation Yrotation`` (:data:`CHANNEL_ORDER`, ZXY: ``Rz Rx Ry``).
- **Joints**: the 20 of :data:`depthpose.skeleton.JOINT_NAMES`, at the pivots (where the bones
  turn, :mod:`depthpose.orientations`).  A BVH joint turns the bone that starts at it; the two
  joints that start several bones (HipCenter, ShoulderCenter) have one zero-length joint per
  bone, ``<joint>To<child>`` (as CMU's ``LHipJoint``).  The hands, the feet and the head end in
  an ``End Site`` half their bone's length further on.
- **MOTION**: one frame per captured frame, ``Frame Time`` = 1 / the capture rate.
- **Bones**: rigid, the settled ones (above).  While the tracker learns the person's shape its
  bones change (by up to 1-2 cm in the first second), so in those first frames the take's
  joints differ from the tracked ones by that much; ``per_frame_bones`` (``--per-frame-bones``)
  adds position channels to every joint that carry each frame's bones, exact on every frame.

The joints of a pose (where the Kinect SDK puts them) lie a fixed offset from the pivots
(``joint_offsets``); the BVH carries the skeleton that turns.
"""

from __future__ import annotations

import argparse
import json
import math
import re
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from depthpose.messages import NO_PERSON, PoseMessage
from depthpose.orientations import Orientations, bone_axes, quaternion_to_matrix
from depthpose.skeleton import JOINT_INDEX, JOINT_NAMES, PARENTS, children

#: Metres per BVH unit: the file is in centimetres.
UNIT_M = 0.01
#: The rotation channels of every joint, in file order (``Rz Rx Ry``).
CHANNEL_ORDER = "ZXY"
#: Frame rate when a take's own cannot be measured (a single frame).
DEFAULT_FPS = 30.0

_UP, _DOWN, _LEFT, _RIGHT, _FORWARD = (0, 1, 0), (0, -1, 0), (1, 0, 0), (-1, 0, 0), (0, 0, 1)
#: Each bone's direction (parent -> joint) in the BVH's rest pose, a T-pose facing +Z.
REST_DIRECTIONS: dict[str, tuple[int, int, int]] = {
    "Spine": _UP,
    "ShoulderCenter": _UP,
    "Head": _UP,
    **{f"{j}Left": _LEFT for j in ("Shoulder", "Elbow", "Wrist", "Hand", "Hip")},
    **{f"{j}Right": _RIGHT for j in ("Shoulder", "Elbow", "Wrist", "Hand", "Hip")},
    **{f"{j}{side}": _DOWN for j in ("Knee", "Ankle") for side in ("Left", "Right")},
    "FootLeft": _FORWARD,
    "FootRight": _FORWARD,
}


class TakeError(ValueError):
    """A take that cannot be made: the message is one line, for the command line."""


#: (20, 3, 3) every bone's axes in the rest pose; the root's: the identity.
REST_FRAMES: np.ndarray = np.stack(
    [np.eye(3) if PARENTS[j] < 0 else bone_axes(REST_DIRECTIONS[n]) for j, n in enumerate(JOINT_NAMES)]
)


@dataclass(frozen=True)
class _Node:
    name: str
    parent: int  # index into the node list, -1 for the root
    bone: int  # the joint whose bone this node turns (its orientation drives it); 0: the root's
    offset_of: int  # the joint whose bone is this node's OFFSET from its parent (-1: zero offset)
    end_site: bool = False


def _hierarchy() -> tuple[_Node, ...]:
    """The BVH joints in file order (depth first), see the module docstring."""
    nodes: list[_Node] = []

    def add(joint: int, parent: int, offset_of: int) -> None:
        kids = children(joint)
        bone = joint if len(kids) != 1 else kids[0]
        index = len(nodes)
        nodes.append(_Node(JOINT_NAMES[joint], parent, bone, offset_of, end_site=not kids))
        if len(kids) == 1:
            add(kids[0], index, kids[0])
        elif kids:
            for kid in kids:
                connector = len(nodes)
                nodes.append(_Node(f"{JOINT_NAMES[joint]}To{JOINT_NAMES[kid]}", index, kid, -1))
                add(kid, connector, kid)

    add(0, -1, -1)
    return tuple(nodes)


#: The BVH joints (26: the 20 joints and 6 connectors).
NODES: tuple[_Node, ...] = _hierarchy()


@dataclass(frozen=True)
class Take:
    """One person's poses at ``fps``: ``frames[k]`` the orientations of frame k, None where the
    person was not seen."""

    person: str
    fps: float
    frames: tuple[Orientations | None, ...]
    #: How many frames had no pose of the person (held in the BVH).
    held: int = field(init=False)

    def __post_init__(self) -> None:
        if not (math.isfinite(self.fps) and self.fps > 0):
            raise TakeError(f"a take's frame rate must be > 0, got {self.fps!r}")
        if not any(f is not None for f in self.frames):
            raise TakeError(f"no pose of {self.person} to write: no frame has a person")
        object.__setattr__(self, "held", sum(f is None for f in self.frames))

    @property
    def bone_lengths(self) -> np.ndarray:
        """(20,) metres: the last pose's, the person's settled shape."""
        last = next(f for f in reversed(self.frames) if f is not None)
        return last.bone_lengths

    def filled(self) -> list[Orientations]:
        """Every frame's orientations, a frame without the person holding the nearest earlier
        pose (the first pose before it)."""
        first = next(f for f in self.frames if f is not None)
        out, last = [], first
        for f in self.frames:
            last = f if f is not None else last
            out.append(last)
        return out


def euler_zxy(matrix: np.ndarray) -> np.ndarray:
    """(..., 3) angles (z, x, y) in radians with ``matrix = Rz(z) Rx(x) Ry(y)``.

    ``x`` in [-pi/2, pi/2]; at the gimbal lock (``x = +-pi/2``) ``y`` is 0.
    """
    m = np.asarray(matrix, dtype=np.float64)
    cos_x = np.hypot(m[..., 0, 1], m[..., 1, 1])  # |cos x|, exact where arcsin(m21) is not (near +-pi/2)
    x = np.arctan2(m[..., 2, 1], cos_x)
    locked = cos_x < 1e-10
    z = np.where(locked, np.arctan2(m[..., 1, 0], m[..., 0, 0]), np.arctan2(-m[..., 0, 1], m[..., 1, 1]))
    y = np.where(locked, 0.0, np.arctan2(-m[..., 2, 0], m[..., 2, 2]))
    return np.stack([z, x, y], axis=-1)


def bvh_text(take: Take, *, per_frame_bones: bool = False) -> str:
    """The BVH file of a take (see the module docstring).

    With ``per_frame_bones`` every joint that ends a bone also has position channels
    (``Xposition Yposition Zposition`` before its rotations) that hold, per frame, its bone as
    the tracker had it in that frame: while the tracker learns the person's shape (the first
    seconds) the bones change by millimetres to centimetres, and a rigid skeleton cannot follow.
    The file then gives every frame's joints exactly; some tools ignore such channels.
    """
    lengths = take.bone_lengths / UNIT_M
    rest = REST_FRAMES[:, :, 1] * lengths[:, None]  # (20, 3) each bone at rest, BVH units
    lines = ["HIERARCHY"]
    depth_of: list[int] = []
    for i, node in enumerate(NODES):
        depth = 0 if node.parent < 0 else depth_of[node.parent] + 1
        depth_of.append(depth)
        pad = "\t" * depth
        offset = np.zeros(3) if node.offset_of < 0 else rest[node.offset_of]
        lines.append(f"{pad}{'ROOT' if node.parent < 0 else 'JOINT'} {node.name}")
        lines.append(pad + "{")
        lines.append(f"{pad}\tOFFSET {_numbers(offset)}")
        rotations = " ".join(f"{axis}rotation" for axis in CHANNEL_ORDER)
        if node.parent < 0 or (per_frame_bones and node.offset_of >= 0):
            lines.append(f"{pad}\tCHANNELS 6 Xposition Yposition Zposition {rotations}")
        else:
            lines.append(f"{pad}\tCHANNELS 3 {rotations}")
        if node.end_site:
            joint = JOINT_INDEX[node.name]
            lines += [f"{pad}\tEnd Site", pad + "\t{", f"{pad}\t\tOFFSET {_numbers(0.5 * rest[joint])}", pad + "\t}"]
        # Close this node and the parents it is the last descendant of.
        following = depth_of_next(i)
        for d in range(depth, following - 1, -1):
            lines.append("\t" * d + "}")
    frames = take.filled()
    values = _channel_values(frames, per_frame_bones=per_frame_bones)
    lines += ["MOTION", f"Frames: {len(frames)}", f"Frame Time: {1.0 / take.fps:.8f}"]
    lines += [_numbers(row) for row in values]
    return "\n".join(lines) + "\n"


def depth_of_next(i: int) -> int:
    """The depth of the node after ``i`` in file order (0 after the last: close everything)."""
    if i + 1 >= len(NODES):
        return 0
    depth, parent = 0, NODES[i + 1].parent
    while parent >= 0:
        depth, parent = depth + 1, NODES[parent].parent
    return depth


def _channel_values(frames: Sequence[Orientations], *, per_frame_bones: bool = False) -> np.ndarray:
    """(T, channels) the MOTION values: the root's position (BVH units) and every node's
    local rotation as ZXY angles in degrees, unwrapped over time (no 360-degree jumps); with
    ``per_frame_bones`` each bone's node its offset of the frame before its angles."""
    absolute = quaternion_to_matrix(np.stack([f.absolute for f in frames]))  # (T, 20, 3, 3)
    # Each node turns as its bone's orientation less the bone's axes at rest: W = Q B^T.
    bone_world = absolute @ np.swapaxes(REST_FRAMES, -1, -2)
    world = bone_world[:, [n.bone for n in NODES]]  # (T, nodes, 3, 3)
    parents = [max(n.parent, 0) for n in NODES]
    local = np.swapaxes(world[:, parents], -1, -2) @ world
    local[:, 0] = world[:, 0]
    angles = np.degrees(np.unwrap(euler_zxy(local), axis=0))  # (T, nodes, 3)
    root = np.stack([f.root_position for f in frames]) / UNIT_M
    if not per_frame_bones:
        return np.concatenate([root, angles.reshape(len(frames), -1)], axis=1)
    bones = np.stack([f.bone_lengths for f in frames])[:, :, None] * REST_FRAMES[:, :, 1] / UNIT_M  # (T, 20, 3)
    columns = [root, angles[:, 0]]
    for i, node in enumerate(NODES[1:], start=1):
        if node.offset_of >= 0:
            columns.append(bones[:, node.offset_of])
        columns.append(angles[:, i])
    return np.concatenate(columns, axis=1)


def _numbers(values: Iterable[float]) -> str:
    return " ".join(f"{v:.6f}" for v in values)


def add_per_frame_bones_option(parser: argparse.ArgumentParser, flag: str = "--per-frame-bones") -> None:
    """The command-line option of ``per_frame_bones`` (``export bvh``, ``watch --bvh``)."""
    parser.add_argument(
        flag,
        dest="per_frame_bones",
        action="store_true",
        help="give every joint position channels with the bones the tracker had in each frame (exact while it "
        "still learns the person's shape; some tools ignore them); default: a rigid skeleton, the settled bones",
    )


def write_bvh(take: Take, path: Path, *, per_frame_bones: bool = False) -> None:
    """Write a take's BVH file (:func:`bvh_text`) at ``path`` (``OSError`` as the file system says)."""
    Path(path).write_text(bvh_text(take, per_frame_bones=per_frame_bones), encoding="ascii")


def take_paths(out: Path, persons: Sequence[str]) -> dict[str, Path]:
    """The file of each person's take: ``out`` for one person, else ``<stem>-<person><suffix>``
    beside it (``take.bvh`` -> ``take-cam0.bvh``, ``take-cam1.bvh``)."""
    out = Path(out)
    if len(persons) == 1:
        return {persons[0]: out}
    return {p: out.with_name(f"{out.stem}-{re.sub(r'[^A-Za-z0-9_-]', '_', p)}{out.suffix}") for p in persons}


# ----------------------------------------------------------------------------- from a result


def take_from_result(document: Any, *, name: str = "result") -> Take:
    """The take of a ``depthpose track`` result (its parsed JSON); :class:`TakeError` naming
    what is wrong.  The frame rate is the recording's (its timestamps)."""
    if not isinstance(document, dict) or not isinstance(document.get("frames"), list):
        raise TakeError(f"{name}: not a depthpose track result (no `frames` list)")
    rows = document["frames"]
    if not rows:
        raise TakeError(f"{name}: the result has no frames")
    frames: list[Orientations | None] = []
    for k, row in enumerate(rows):
        data = row.get("orientations") if isinstance(row, dict) else None
        if data is None:
            frames.append(None)
            continue
        try:
            frames.append(Orientations.from_dict(data))
        except ValueError as exc:
            raise TakeError(f"{name}: frame {k}: {exc}") from None
    if all(f is None for f in frames):
        if any(isinstance(r, dict) and r.get("has_person") for r in rows):
            raise TakeError(f"{name}: no frame has orientations (written by an older depthpose track?): track it again")
        raise TakeError(f"{name}: no poses to export: no frame has a person")
    stamps = [r.get("timestamp") for r in rows if isinstance(r, dict)]
    return Take(person=str(document.get("person", "person")), fps=_rate(stamps), frames=tuple(frames))


def _rate(timestamps: Sequence[Any]) -> float:
    """Frames per second from (seconds) timestamps: 1 / the median step; the default if unknown."""
    t = np.array([s for s in timestamps if isinstance(s, (int, float))], dtype=np.float64)
    steps = np.diff(t)
    steps = steps[np.isfinite(steps) & (steps > 0)]
    return float(1.0 / np.median(steps)) if len(steps) else DEFAULT_FPS


def read_result(path: Path) -> Take:
    """The take of the result file at ``path``; :class:`TakeError` (one line) when it cannot be."""
    try:
        text = Path(path).read_text(encoding="utf-8")
    except FileNotFoundError:
        raise TakeError(f"{path}: no such file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise TakeError(f"{path}: cannot read it ({getattr(exc, 'strerror', None) or exc})") from None
    try:
        document = json.loads(text)
    except ValueError as exc:
        raise TakeError(f"{path}: not a depthpose track result (not JSON: {exc})") from None
    return take_from_result(document, name=str(path))


# ----------------------------------------------------------------------------- live


class TakeRecorder:
    """Takes from pose messages as they arrive, one per tracked person of each camera.

    A pose's frame is its ``seq`` (frames of one capture stream are numbered at the capture
    rate), so frames dropped on the way are held, and the take's timing stays the camera's.  A
    new stream (capture restarted) continues the take after its last frame.  A frame without
    anyone tracked is a frame without the person in each of the camera's takes.
    """

    def __init__(self) -> None:
        self._takes: dict[str, dict[str, Any]] = {}
        self._names: dict[tuple[str, int], str] = {}  # (camera, person id) -> take name

    def add(self, message: PoseMessage) -> None:
        names = [name for (camera, _), name in self._names.items() if camera == message.camera]
        if message.person == NO_PERSON:
            # Each of the camera's takes without their person; a camera without one yet: listed, no take.
            for name in names or [message.camera]:
                self._add(name, message, None)
            return
        key = (message.camera, message.person)
        if key not in self._names:
            self._names[key] = f"{message.camera}-{message.person}" if names else message.camera
        self._add(self._names[key], message, message.orientations if message.has_person else None)

    def _add(self, name: str, message: PoseMessage, frame: Orientations | None) -> None:
        take = self._takes.setdefault(
            name, {"frames": {}, "stream": None, "base": 0, "first": 0, "last": -1, "stamps": []}
        )
        if message.stream != take["stream"]:
            take["stream"], take["base"], take["first"] = message.stream, take["last"] + 1, message.seq
        index = take["base"] + message.seq - take["first"]
        if index < take["base"]:  # older than the stream's first message: out of order
            return
        take["frames"][index] = frame
        take["last"] = max(take["last"], index)
        take["stamps"].append((message.stream, message.seq, message.t_capture_ns))

    @property
    def persons(self) -> list[str]:
        return sorted(self._takes)

    def takes(self) -> list[Take]:
        """The takes with a pose so far (a person never seen has none)."""
        out = []
        for person in self.persons:
            t = self._takes[person]
            frames = tuple(t["frames"].get(k) for k in range(t["last"] + 1))
            if any(f is not None for f in frames):
                out.append(Take(person=person, fps=_capture_rate(t["stamps"]), frames=frames))
        return out


def _capture_rate(stamps: Sequence[tuple[int, int, int]]) -> float:
    """Frames per second of (stream, seq, t_capture_ns) samples: the median over steps of one stream."""
    rates = []
    ordered = sorted(stamps)
    for (s0, q0, t0), (s1, q1, t1) in zip(ordered, ordered[1:]):
        if s0 == s1 and q1 > q0 and t1 > t0:
            rates.append((q1 - q0) / ((t1 - t0) / 1e9))
    return float(np.median(rates)) if rates else DEFAULT_FPS
