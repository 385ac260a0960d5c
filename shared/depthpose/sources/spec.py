"""SPEC strings: which source to open (``--source SPEC``, ``depthpose track SPEC``); ``docs/cameras.md``.

==============================  ===============================================================
SPEC                            source
==============================  ===============================================================
``REC.npz``, ``recording:REC``  a recording file (:class:`~depthpose.sources.recording.RecordingSource`)
``sim``, ``sim:CLIP``           a motion clip through the simulator (default clip 02_05)
``realsense``                   the first RealSense camera connected
``realsense:SERIAL``            the RealSense camera with that serial number
``realsense:FILE.bag|.db3``     a RealSense recording
``k4a``                         a live Azure Kinect (needs Microsoft's SDK and pyk4a)
``k4a:FILE.mkv``                an Azure Kinect (or Orbbec Femto) recording
``plugin:MODULE:FACTORY``       a plug-in: ``FACTORY(options)`` returns the source
==============================  ===============================================================
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from depthpose.sources.base import FrameSource, SourceError

KINDS: tuple[str, ...] = ("recording", "sim", "realsense", "k4a", "plugin")
#: The clip of ``sim`` without one (and of ``depthpose up`` without --motion).
DEFAULT_CLIP = "02_05"
#: One line of the syntax, for help texts and errors.
SYNTAX = "REC.npz, sim[:CLIP], realsense[:SERIAL|:FILE.bag|:FILE.db3], k4a[:FILE.mkv] or plugin:MODULE:FACTORY"
_REALSENSE_FILES = (".bag", ".db3")


@dataclass(frozen=True)
class SourceSpec:
    """A parsed SPEC: the kind of source and its target (path, serial, clip, MODULE:FACTORY; None: the default)."""

    kind: str
    target: str | None = None

    @property
    def is_file(self) -> bool:
        """Whether the source reads a file (so it ends; live cameras do not)."""
        if self.kind == "recording":
            return True
        if self.kind == "realsense":
            return self.target is not None and Path(self.target).suffix.lower() in _REALSENSE_FILES
        return self.kind == "k4a" and self.target is not None

    def __str__(self) -> str:
        return self.kind if self.target is None else f"{self.kind}:{self.target}"


def parse_spec(spec: str) -> SourceSpec:
    """The :class:`SourceSpec` of a SPEC string; :class:`SourceError` naming the syntax when it is none."""
    text = spec.strip()
    kind, sep, target = text.partition(":")
    if kind in KINDS:
        target_or_none = target if sep and target else None
        if kind in ("recording", "plugin") and target_or_none is None:
            raise SourceError(
                f"source {spec!r}: `{kind}:` needs a {'file' if kind == 'recording' else 'MODULE:FACTORY'}"
            )
        if kind == "realsense" and target_or_none is not None:
            if Path(target_or_none).suffix.lower() not in _REALSENSE_FILES and (
                "/" in target_or_none or "." in target_or_none
            ):
                raise SourceError(
                    f"source {spec!r}: RealSense recordings are .bag or .db3 files; a serial is alphanumeric"
                )
        if kind == "k4a" and target_or_none is not None and Path(target_or_none).suffix.lower() != ".mkv":
            raise SourceError(f"source {spec!r}: Azure Kinect recordings are .mkv files")
        return SourceSpec(kind, target_or_none)
    if text.lower().endswith(".npz"):
        return SourceSpec("recording", text)
    hint = ""
    suffix = Path(text).suffix.lower()
    if suffix in _REALSENSE_FILES:
        hint = f" (a RealSense recording: realsense:{text})"
    elif suffix == ".mkv":
        hint = f" (an Azure Kinect recording: k4a:{text})"
    raise SourceError(f"unknown source {spec!r}{hint}; a SPEC is {SYNTAX}")


def check_spec(spec: str) -> SourceSpec:
    """Parse ``spec`` and check what can be checked without opening it: a file exists, the SDK
    imports, a live camera is connected (``depthpose up`` before it starts anything)."""
    parsed = parse_spec(spec)
    if parsed.is_file and not Path(parsed.target or "").is_file():
        raise SourceError(f"source {spec!r}: no such file {parsed.target}")
    if parsed.kind == "realsense":
        from depthpose.sources.realsense import check_connected, import_pyrealsense2

        rs = import_pyrealsense2(str(parsed))
        if not parsed.is_file:
            check_connected(rs, str(parsed), parsed.target)
    elif parsed.kind == "k4a" and parsed.target is not None:
        from depthpose.sources.k4a import import_av

        import_av(str(parsed))
    elif parsed.kind == "k4a":
        from depthpose.sources.k4a import import_pyk4a

        import_pyk4a()
    return parsed


@dataclass(frozen=True)
class SimulatorOptions:
    """The simulator's options (``sim[:CLIP]``): camera preset, actor, length, noise seed."""

    camera: str = "sr4000"
    actor: str = "male1591"
    seconds: float | None = None
    seed: int = 0


@dataclass(frozen=True)
class SourceOptions:
    """What ``open_source`` needs besides the SPEC."""

    fps: float | None = None  # pacing: the simulator's rate (default 30), a recording's instead of its timestamps
    loop: bool = False  # a file or the simulator: start again after the last frame
    simulator: SimulatorOptions = SimulatorOptions()
    plugin_options: dict[str, str] = field(default_factory=dict)
    data_dir: Path | None = None


def parse_plugin_options(items: list[str]) -> dict[str, str]:
    """``KEY=VALUE`` strings (``--plugin-option``) as a dict; :class:`SourceError` for another form."""
    options = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise SourceError(f"`--plugin-option` takes KEY=VALUE, got {item!r}")
        options[key] = value
    return options


def open_source(spec: str | SourceSpec, options: SourceOptions = SourceOptions()) -> FrameSource:
    """The source a SPEC names, opened.  Every failure to open raises :class:`SourceError` (one line)."""
    parsed = parse_spec(spec) if isinstance(spec, str) else spec
    kind, target = parsed.kind, parsed.target
    if kind == "recording":
        from depthpose.sources.recording import RecordingSource

        assert target is not None
        return RecordingSource.from_file(target, fps=options.fps, loop=options.loop)
    if kind == "sim":
        from depthpose.sources.recording import simulated_source

        sim = options.simulator
        return simulated_source(
            target or DEFAULT_CLIP,
            camera=sim.camera,
            actor=sim.actor,
            fps=options.fps or 30.0,
            seconds=sim.seconds,
            seed=sim.seed,
            loop=options.loop,
            data_dir=options.data_dir,
        )
    if kind == "realsense":
        from depthpose.sources.realsense import RealSenseSource

        if parsed.is_file:
            return RealSenseSource(path=target, fps=options.fps, loop=options.loop)
        return RealSenseSource(serial=target)
    if kind == "k4a":
        from depthpose.sources import k4a

        if target is None:
            return k4a.K4aDeviceSource()
        return k4a.K4aRecordingSource(target, fps=options.fps, loop=options.loop)
    from depthpose.sources.plugin import plugin_source

    assert kind == "plugin" and target is not None
    return plugin_source(target, options.plugin_options)
