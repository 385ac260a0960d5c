"""CMU / Acclaim ASF skeletons and AMC motions.

The ASF file describes the skeleton in its rest pose: per bone a unit ``direction`` and a
``length`` in the rest (world) frame, an ``axis`` giving the bone's local frame as Euler
angles, and the rotational degrees of freedom (``dof``) the AMC file animates.  The AMC
file gives, per frame, the root's translation and rotation and every animated bone's
angles.

Forward kinematics (the standard Acclaim formulation, as in the CMU viewer):
for a bone b with axis rotation ``C_b`` and the AMC angles turned into ``M_b``,
``L_b = C_b M_b C_b^-1`` and ``G_b = G_parent L_b``; the bone starts where its parent
ends and ends at ``start + G_b @ (direction_b * length_b)``.  The root's ``G`` comes from
its AMC rotation the same way (with ``C`` from the ``:root`` orientation).

Euler conventions: an ``axis`` with order ``XYZ`` and a ``dof rx ry rz`` both mean "first
about x, then y, then z, about fixed axes", i.e. ``R = Rz Ry Rx`` (the letters applied
right to left).  The root's ``order TX TY TZ RX RY RZ`` reads the same way.

Units: ASF lengths are in inches divided by ``:units length`` (CMU uses 0.45), so
metres = value / length * 0.0254; AMC root translations are in the same unit.  Angles are
in ``:units angle`` (``deg`` or ``rad``) in the ASF and in degrees when the AMC says
``:DEGREES``.  The CMU skeletons are +Y up with the floor at y = 0, facing +Z, their left
at +X in the rest pose; the data are recorded at 120 frames per second.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from depthpose.motion.clip import MotionFormatError, SourceMotion, compose_axis_rotations

#: Frame rate of the CMU Graphics Lab motion capture database.
CMU_FPS = 120.0
#: Metres per inch: ASF lengths are inches / ``:units length``.
_INCH_M = 0.0254

_ROTATION_DOFS = ("rx", "ry", "rz")
_ROOT_CHANNELS = ("TX", "TY", "TZ", "RX", "RY", "RZ")
#: Bone keys that carry nothing for kinematics (mass properties of some exporters).
_IGNORED_BONE_KEYS = frozenset({"bodymass", "cofmass"})


@dataclass(frozen=True)
class AsfBone:
    """One ASF bone.

    Attributes
    ----------
    name : str
    direction : (3,) float64
        Unit direction of the bone in the rest pose (world frame).
    length : float
        Metres.
    axis : (3, 3) float64
        ``C``: the bone's local frame in the rest (world) frame.
    dofs : tuple of str
        Animated rotations in AMC order, a subset of ``rx ry rz``; empty for a fixed bone.
    limits : tuple of (float, float)
        Joint limits per dof in the ASF's angle unit, as written (not enforced).
    """

    name: str
    direction: np.ndarray
    length: float
    axis: np.ndarray
    dofs: tuple[str, ...]
    limits: tuple[tuple[float, float], ...]


@dataclass(frozen=True)
class AsfSkeleton:
    """A parsed ASF file.  Bones are in hierarchy order: every parent before its children.

    Attributes
    ----------
    file : str
        The file's name, for messages.
    length_to_m : float
        Metres per ASF length unit.
    angle_in_degrees : bool
        The ASF's angle unit (``:units angle``).
    root_order : tuple of str
        The AMC root channels, e.g. ``("TX", "TY", "TZ", "RX", "RY", "RZ")``.
    root_position : (3,) float64
        Rest position of the root, metres.
    root_axis : (3, 3) float64
        The root's frame from ``:root orientation`` (its ``C``).
    bones : tuple of AsfBone
    parents : (n_bones,) int64
        Index into ``bones`` of every bone's parent, -1 for the root.
    """

    file: str
    length_to_m: float
    angle_in_degrees: bool
    root_order: tuple[str, ...]
    root_position: np.ndarray
    root_axis: np.ndarray
    bones: tuple[AsfBone, ...]
    parents: np.ndarray
    index: dict[str, int] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "index", {b.name: i for i, b in enumerate(self.bones)})


@dataclass(frozen=True)
class AmcClip:
    """A parsed AMC file.

    Attributes
    ----------
    file : str
    frame_numbers : (T,) int64
        As written; consecutive.
    root : (T, len(root_order)) float64
        Root channels in the skeleton's ``root_order``: translations in metres, rotations in radians.
    angles : dict of str to (T, len(dofs)) float64
        Every animated bone's angles in radians, in the bone's dof order.
    """

    file: str
    frame_numbers: np.ndarray
    root: np.ndarray
    angles: dict[str, np.ndarray]

    @property
    def n_frames(self) -> int:
        return len(self.frame_numbers)


# ---------------------------------------------------------------------------------------
# ASF


class _Lines:
    """The non-empty, comment-stripped lines of a file as (line number, tokens), with a cursor."""

    def __init__(self, path: str | os.PathLike):
        self.file = os.path.basename(os.fspath(path))
        self.items: list[tuple[int, list[str]]] = []
        with open(path, encoding="utf-8", errors="replace") as f:
            for lineno, line in enumerate(f, start=1):
                tokens = line.split("#", 1)[0].split()
                if tokens:
                    self.items.append((lineno, tokens))
        self.pos = 0
        self.last_line = self.items[-1][0] if self.items else 0

    def error(self, line: int | None, reason: str) -> MotionFormatError:
        return MotionFormatError(self.file, line, reason)

    def peek(self) -> tuple[int, list[str]] | None:
        return self.items[self.pos] if self.pos < len(self.items) else None

    def next(self, context: str) -> tuple[int, list[str]]:
        item = self.peek()
        if item is None:
            raise self.error(self.last_line, f"unexpected end of file in {context}")
        self.pos += 1
        return item

    def at_section(self) -> bool:
        item = self.peek()
        return item is None or item[1][0].startswith(":")


def _numbers(lines: _Lines, lineno: int, tokens: list[str], count: int, what: str) -> list[float]:
    if len(tokens) != count:
        raise lines.error(lineno, f"expected {count} values for {what}, got {len(tokens)}")
    try:
        return [float(t) for t in tokens]
    except ValueError:
        raise lines.error(lineno, f"{what}: cannot read {' '.join(tokens)!r} as numbers") from None


def _euler_frame(lines: _Lines, lineno: int, angles: list[float], order: str, degrees: bool) -> np.ndarray:
    """``C`` from ASF axis angles (x, y, z values) applied in ``order`` about fixed axes."""
    order = order.lower()
    if sorted(order) != ["x", "y", "z"]:
        raise lines.error(lineno, f"axis order must be a permutation of XYZ, got {order.upper()!r}")
    values = np.radians(angles) if degrees else np.asarray(angles, dtype=np.float64)
    by_axis = dict(zip("xyz", values))
    # First letter applied first about fixed axes: R = R_last ... R_first.
    return compose_axis_rotations(order[::-1], np.array([by_axis[a] for a in order[::-1]]))


def _parse_units(lines: _Lines, units: dict[str, str]) -> None:
    while not lines.at_section():
        lineno, tokens = lines.next(":units")
        if len(tokens) != 2:
            raise lines.error(lineno, f"a :units line is 'name value', got {' '.join(tokens)!r}")
        units[tokens[0].lower()] = tokens[1]


def _parse_root(lines: _Lines, root: dict[str, tuple[int, list[str]]]) -> None:
    while not lines.at_section():
        lineno, tokens = lines.next(":root")
        key = tokens[0].lower()
        if key not in ("order", "axis", "position", "orientation"):
            raise lines.error(lineno, f"unknown :root entry {tokens[0]!r}")
        root[key] = (lineno, tokens[1:])


def _parse_limits(lines: _Lines, lineno: int, tokens: list[str], n_dofs: int, bone: str) -> tuple:
    """``limits (lo hi)`` followed by one ``(lo hi)`` line per further dof."""
    text = " ".join(tokens)
    while text.count("(") < n_dofs:
        item = lines.peek()
        if item is None or not item[1][0].startswith("("):
            break
        lines.pos += 1
        text += " " + " ".join(item[1])
    values = text.replace("(", " ").replace(")", " ").split()
    if len(values) != 2 * n_dofs:
        raise lines.error(
            lineno, f"bone {bone!r}: expected {n_dofs} limits '(lo hi)' for its {n_dofs} dofs, got {text!r}"
        )
    numbers = _numbers(lines, lineno, values, 2 * n_dofs, f"the limits of {bone}")
    return tuple((numbers[2 * i], numbers[2 * i + 1]) for i in range(n_dofs))


def _parse_bone(lines: _Lines, begin_line: int, length_to_m: float, degrees: bool) -> AsfBone:
    entries: dict[str, tuple[int, list[str]]] = {}
    limits = None
    while True:
        lineno, tokens = lines.next(":bonedata")
        key = tokens[0].lower()
        if key == "end":
            break
        if key == "begin" or key.startswith(":"):
            raise lines.error(lineno, f"bone block opened at line {begin_line} has no 'end'")
        if key == "limits":
            if "dof" not in entries:
                raise lines.error(lineno, "'limits' before 'dof'")
            n = len(entries["dof"][1])
            name = entries.get("name", (0, ["?"]))[1][0]
            limits = _parse_limits(lines, lineno, tokens[1:], n, name)
        elif key in ("id", "name", "direction", "length", "axis", "dof"):
            if key in entries:
                raise lines.error(lineno, f"'{key}' given twice in one bone")
            entries[key] = (lineno, tokens[1:])
        elif key not in _IGNORED_BONE_KEYS:
            raise lines.error(lineno, f"unknown bone entry {tokens[0]!r}")
    for key in ("name", "direction", "length", "axis"):
        if key not in entries:
            raise lines.error(begin_line, f"bone block has no '{key}'")
    name_line, name_tokens = entries["name"]
    if len(name_tokens) != 1:
        raise lines.error(name_line, f"a bone name is one word, got {' '.join(name_tokens)!r}")
    name = name_tokens[0]
    direction = np.array(_numbers(lines, *entries["direction"], 3, f"the direction of {name}"))
    length = _numbers(lines, *entries["length"], 1, f"the length of {name}")[0]
    norm = np.linalg.norm(direction)
    if length < 0 or (length > 0 and norm < 1e-9):
        raise lines.error(
            entries["length"][0],
            f"bone {name!r} needs a length >= 0 and a nonzero direction, got length {length} direction {direction}",
        )
    axis_line, axis_tokens = entries["axis"]
    if len(axis_tokens) != 4:
        raise lines.error(axis_line, f"'axis' of {name} is 3 angles and an order, got {' '.join(axis_tokens)!r}")
    axis = _euler_frame(
        lines, axis_line, _numbers(lines, axis_line, axis_tokens[:3], 3, f"the axis of {name}"), axis_tokens[3], degrees
    )
    dofs: tuple[str, ...] = ()
    if "dof" in entries:
        dof_line, dof_tokens = entries["dof"]
        dofs = tuple(t.lower() for t in dof_tokens)
        bad = [d for d in dofs if d not in _ROTATION_DOFS]
        if bad or len(set(dofs)) != len(dofs) or not dofs:
            raise lines.error(
                dof_line,
                f"bone {name!r}: dofs must be distinct rotations rx ry rz "
                f"(translations and 'l' are not supported), got {' '.join(dof_tokens)!r}",
            )
    if dofs and limits is None:
        limits = tuple((-np.inf, np.inf) for _ in dofs)
    return AsfBone(
        name=name,
        direction=direction / max(norm, 1e-12),
        length=length * length_to_m,
        axis=axis,
        dofs=dofs,
        limits=limits or (),
    )


def _parse_hierarchy(lines: _Lines) -> list[tuple[int, list[str]]]:
    lineno, tokens = lines.next(":hierarchy")
    if tokens != ["begin"]:
        raise lines.error(lineno, f":hierarchy must start with 'begin', got {' '.join(tokens)!r}")
    rows: list[tuple[int, list[str]]] = []
    while True:
        lineno, tokens = lines.next(":hierarchy")
        if tokens == ["end"]:
            return rows
        if tokens[0].startswith(":"):
            raise lines.error(lineno, ":hierarchy has no 'end'")
        if len(tokens) < 2:
            raise lines.error(lineno, f"a hierarchy line is 'parent child...', got {tokens[0]!r}")
        rows.append((lineno, tokens))


def read_asf(path: str | os.PathLike) -> AsfSkeleton:
    """Parse an ASF skeleton file.

    Parameters
    ----------
    path : path-like

    Returns
    -------
    AsfSkeleton

    Raises
    ------
    MotionFormatError
        Missing sections (``:root``, ``:bonedata``, ``:hierarchy``), a bone block without
        ``end`` or without name/direction/length/axis, wrong value counts, unknown entries,
        hierarchy lines naming unknown bones, bones outside the hierarchy.
    """
    lines = _Lines(path)
    units: dict[str, str] = {}
    root: dict[str, tuple[int, list[str]]] = {}
    hierarchy: list[tuple[int, list[str]]] | None = None
    bonedata_pos = None
    seen: set[str] = set()
    while lines.peek() is not None:
        lineno, tokens = lines.next("the file")
        keyword = tokens[0].lower()
        if not keyword.startswith(":"):
            raise lines.error(lineno, f"expected a section keyword such as ':bonedata', got {tokens[0]!r}")
        if keyword in seen:
            raise lines.error(lineno, f"section {keyword} given twice")
        seen.add(keyword)
        if keyword in (":version", ":name"):
            continue
        if keyword == ":units":
            _parse_units(lines, units)
        elif keyword == ":documentation":
            while not lines.at_section():
                lines.next(":documentation")
        elif keyword == ":root":
            _parse_root(lines, root)
        elif keyword == ":bonedata":
            # Bone blocks need the units; remember where they are and parse them after the loop.
            bonedata_pos = lines.pos
            while not lines.at_section():
                lines.next(":bonedata")
        elif keyword == ":hierarchy":
            hierarchy = _parse_hierarchy(lines)
        else:
            raise lines.error(lineno, f"unknown section {tokens[0]!r}")
    if bonedata_pos is None:
        raise lines.error(None, "no :bonedata section")

    try:
        unit_length = float(units.get("length", "1.0"))
    except ValueError:
        raise lines.error(None, f":units length must be a number, got {units['length']!r}") from None
    if not unit_length > 0:
        raise lines.error(None, f":units length must be > 0, got {unit_length}")
    length_to_m = _INCH_M / unit_length
    angle_unit = units.get("angle", "deg").lower()
    if angle_unit not in ("deg", "rad"):
        raise lines.error(None, f":units angle must be 'deg' or 'rad', got {angle_unit!r}")
    degrees = angle_unit == "deg"

    # :bonedata, now that the units are known.
    end_pos = lines.pos
    lines.pos = bonedata_pos
    parsed: dict[str, AsfBone] = {}
    while not lines.at_section():
        lineno, tokens = lines.next(":bonedata")
        if tokens[0].lower() != "begin":
            raise lines.error(lineno, f"expected 'begin' of a bone block, got {tokens[0]!r}")
        bone = _parse_bone(lines, lineno, length_to_m, degrees)
        if bone.name in parsed or bone.name == "root":
            raise lines.error(lineno, f"bone name {bone.name!r} used twice")
        parsed[bone.name] = bone
    lines.pos = end_pos
    for section, present in ((":root", root), (":hierarchy", hierarchy is not None)):
        if not present:
            raise lines.error(None, f"no {section} section")

    bones, parents = _order_bones(lines, parsed, hierarchy)
    order_line, order = root.get("order", (None, list(_ROOT_CHANNELS)))
    order = [o.upper() for o in order]
    if any(o not in _ROOT_CHANNELS for o in order) or len(set(order)) != len(order):
        raise lines.error(
            order_line, f":root order must be distinct channels of {' '.join(_ROOT_CHANNELS)}, got {' '.join(order)!r}"
        )
    position = np.zeros(3)
    if "position" in root:
        position = np.array(_numbers(lines, root["position"][0], root["position"][1], 3, ":root position"))
    root_axis = np.eye(3)
    if "orientation" in root:
        axis_line, axis_tokens = root.get("axis", (root["orientation"][0], ["XYZ"]))
        angles = _numbers(lines, root["orientation"][0], root["orientation"][1], 3, ":root orientation")
        root_axis = _euler_frame(lines, axis_line, angles, axis_tokens[0], degrees)
    return AsfSkeleton(
        file=lines.file,
        length_to_m=length_to_m,
        angle_in_degrees=degrees,
        root_order=tuple(order),
        root_position=position * length_to_m,
        root_axis=root_axis,
        bones=tuple(bones),
        parents=np.array(parents, dtype=np.int64),
    )


def _order_bones(
    lines: _Lines, parsed: dict[str, AsfBone], hierarchy: list[tuple[int, list[str]]]
) -> tuple[list[AsfBone], list[int]]:
    """Bones depth-first from the root in hierarchy order, with parent indices (-1 = root)."""
    children: dict[str, list[str]] = {}
    parent_of: dict[str, str] = {}
    for lineno, (parent, *kids) in hierarchy:
        for name in (parent, *kids):
            if name != "root" and name not in parsed:
                raise lines.error(lineno, f"hierarchy names bone {name!r}, which is not in :bonedata")
        for kid in kids:
            if kid == "root" or kid in parent_of:
                raise lines.error(lineno, f"bone {kid!r} has two parents in :hierarchy")
            parent_of[kid] = parent
        children.setdefault(parent, []).extend(kids)
    bones: list[AsfBone] = []
    parents: list[int] = []
    index: dict[str, int] = {"root": -1}
    stack = list(reversed(children.get("root", [])))
    while stack:
        name = stack.pop()
        index[name] = len(bones)
        bones.append(parsed[name])
        parents.append(index[parent_of[name]])
        stack.extend(reversed(children.get(name, [])))
    missing = [name for name in parsed if name not in index]
    if missing:
        raise lines.error(None, f"bones not reachable from the root in :hierarchy: {', '.join(missing)}")
    return bones, parents


# ---------------------------------------------------------------------------------------
# AMC


def read_amc(path: str | os.PathLike, skeleton: AsfSkeleton) -> AmcClip:
    """Parse an AMC motion file of ``skeleton``.

    Every frame is a frame-number line followed by one ``bone value...`` line per animated
    bone (the root and every bone with dofs), each exactly once.

    Raises
    ------
    MotionFormatError
        A bone not in the skeleton (or without dofs), a wrong number of values, values that
        are not numbers, a bone given twice or missing in a frame (e.g. a truncated file),
        frame numbers that do not increase by one, no frames at all.
    """
    file = os.path.basename(os.fspath(path))

    def error(line: int | None, reason: str) -> MotionFormatError:
        return MotionFormatError(file, line, reason)

    # Every animated bone owns a slice of one flat row of numbers per frame.
    slots: dict[str, tuple[int, int]] = {"root": (0, len(skeleton.root_order))}
    width = len(skeleton.root_order)
    for bone in skeleton.bones:
        if bone.dofs:
            slots[bone.name] = (width, len(bone.dofs))
            width += len(bone.dofs)
    n_slots = len(slots)
    degrees = skeleton.angle_in_degrees
    rows: list[list[float]] = []
    numbers: list[int] = []
    row: list[float] | None = None
    seen: set[str] = set()
    frame_line = 0

    def close_frame(at_line: int) -> None:
        if len(seen) != n_slots:
            missing = [name for name in slots if name not in seen]
            raise error(
                at_line, f"frame {numbers[-1]} (line {frame_line}) lacks {', '.join(missing)}; a truncated file?"
            )
        rows.append(row)

    lineno = 0
    with open(path, encoding="utf-8", errors="replace") as f:
        for lineno, line in enumerate(f, start=1):
            tokens = line.split()
            if not tokens or tokens[0].startswith("#"):
                continue
            head = tokens[0]
            if head.startswith(":"):
                if numbers:
                    raise error(lineno, f"keyword {head!r} after the first frame")
                keyword = head.upper()
                if keyword == ":DEGREES":
                    degrees = True
                elif keyword == ":RADIANS":
                    degrees = False
                elif keyword != ":FULLY-SPECIFIED":
                    raise error(lineno, f"unknown keyword {head!r}")
                continue
            if len(tokens) == 1 and head.isdigit():
                if row is not None:
                    close_frame(lineno)
                number = int(head)
                if numbers and number != numbers[-1] + 1:
                    raise error(
                        lineno, f"frame {number} follows frame {numbers[-1]}; frame numbers must increase by one"
                    )
                numbers.append(number)
                row = [0.0] * width
                seen = set()
                frame_line = lineno
                continue
            if row is None:
                raise error(lineno, f"{head!r} before the first frame number")
            slot = slots.get(head)
            if slot is None:
                reason = "has no dofs" if head in skeleton.index else "is not"
                raise error(lineno, f"bone {head!r} {reason} in skeleton {skeleton.file}")
            start, count = slot
            if len(tokens) - 1 != count:
                raise error(lineno, f"expected {count} values for {head}, got {len(tokens) - 1}")
            if head in seen:
                raise error(lineno, f"bone {head!r} given twice in frame {numbers[-1]}")
            seen.add(head)
            try:
                row[start : start + count] = [float(v) for v in tokens[1:]]
            except ValueError:
                raise error(lineno, f"values of {head} are not numbers: {' '.join(tokens[1:])!r}") from None
    if row is None:
        raise error(None, "no frames")
    close_frame(lineno)

    values = np.array(rows, dtype=np.float64)
    root = values[:, : len(skeleton.root_order)].copy()
    for k, channel in enumerate(skeleton.root_order):
        if channel.startswith("T"):
            root[:, k] *= skeleton.length_to_m
        elif degrees:
            root[:, k] = np.radians(root[:, k])
    angles = {}
    for name, (start, count) in slots.items():
        if name != "root":
            block = values[:, start : start + count]
            angles[name] = np.radians(block) if degrees else block
    return AmcClip(file=file, frame_numbers=np.array(numbers, dtype=np.int64), root=root, angles=angles)


# ---------------------------------------------------------------------------------------
# Forward kinematics


def _dof_rotations(axes: tuple[str, ...], angles: np.ndarray) -> np.ndarray:
    """(T, 3, 3) ``M`` of AMC angles (T, k) for dofs ``axes`` (first listed applied first)."""
    letters = "".join(a[-1].lower() for a in axes)
    return compose_axis_rotations(letters[::-1], angles[:, ::-1])


def asf_amc_motion(
    skeleton: AsfSkeleton, clip: AmcClip, *, fps: float = CMU_FPS, source: str | None = None
) -> SourceMotion:
    """Forward kinematics of an AMC clip on its ASF skeleton, vectorised over frames.

    Parameters
    ----------
    skeleton : AsfSkeleton
    clip : AmcClip
    fps : float, keyword-only
        Frames per second (AMC files do not say; CMU records at 120).
    source : str, keyword-only
        Name for the result; the AMC file's name by default.

    Returns
    -------
    SourceMotion
        Bone 0 is the root (length 0), then ``skeleton.bones`` in order; ``rotations`` are
        the bones' ``G`` (identity in the rest pose).
    """
    n = len(skeleton.bones)
    t = clip.n_frames
    heads = np.empty((t, n + 1, 3))
    tails = np.empty((t, n + 1, 3))
    rotations = np.empty((t, n + 1, 3, 3))
    order = skeleton.root_order
    translation = np.zeros((t, 3))
    rot_channels = []
    for k, channel in enumerate(order):
        if channel.startswith("T"):
            translation[:, "XYZ".index(channel[1])] = clip.root[:, k]
        else:
            rot_channels.append(k)
    c_root = skeleton.root_axis
    m_root = _dof_rotations(tuple(order[k] for k in rot_channels), clip.root[:, rot_channels])
    rotations[:, 0] = c_root @ m_root @ c_root.T
    heads[:, 0] = translation
    tails[:, 0] = translation
    rest_heads = np.empty((n + 1, 3))
    rest_tails = np.empty((n + 1, 3))
    rest_heads[0] = rest_tails[0] = skeleton.root_position
    for i, (bone, parent) in enumerate(zip(skeleton.bones, skeleton.parents), start=1):
        p = int(parent) + 1
        if bone.dofs:
            local = bone.axis @ _dof_rotations(bone.dofs, clip.angles[bone.name]) @ bone.axis.T
            rotations[:, i] = rotations[:, p] @ local
        else:
            rotations[:, i] = rotations[:, p]
        vector = bone.direction * bone.length
        heads[:, i] = tails[:, p]
        tails[:, i] = tails[:, p] + rotations[:, i] @ vector
        rest_heads[i] = rest_tails[p]
        rest_tails[i] = rest_tails[p] + vector
    return SourceMotion(
        fps=float(fps),
        source=source or clip.file,
        bone_names=("root",) + tuple(b.name for b in skeleton.bones),
        parents=np.concatenate([[-1], skeleton.parents + 1]),
        rest_heads=rest_heads,
        rest_tails=rest_tails,
        heads=heads,
        tails=tails,
        rotations=rotations,
    )


def load_asf_amc(asf_path: str | os.PathLike, amc_path: str | os.PathLike, *, fps: float = CMU_FPS) -> SourceMotion:
    """Load a CMU ASF skeleton and one of its AMC clips as a :class:`SourceMotion`.

    Examples
    --------
    >>> from depthpose.paths import resolve_data_dir
    >>> d = resolve_data_dir() / "cmu-asfamc"
    >>> walk = load_asf_amc(d / "02.asf", d / "02_01.amc")
    >>> walk.n_frames, walk.fps
    (343, 120.0)
    """
    skeleton = read_asf(asf_path)
    return asf_amc_motion(skeleton, read_amc(amc_path, skeleton), fps=fps, source=Path(amc_path).name)
