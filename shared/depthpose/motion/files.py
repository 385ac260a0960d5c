"""Finding and loading motion clips by file name or CMU clip name.

A motion is given as a path to an ``.amc`` file (its skeleton is the ``.asf`` of the same
subject beside it: ``02_01.amc`` -> ``02.asf``), a ``.bvh`` file, or a bare CMU clip name
such as ``02_01``, looked up in ``<data>/cmu-asfamc`` (``02_01.amc``) and then in
``<data>/cmu-bvh`` (``05/05_01.bvh``).
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from depthpose.motion.asf import load_asf_amc
from depthpose.motion.bvh import load_bvh
from depthpose.motion.clip import Motion, SourceMotion
from depthpose.motion.retarget import retarget
from depthpose.paths import resolve_data_dir

_CLIP_NAME = re.compile(r"^(\d+)_(\d+)$")


#: Where the CMU clips lie in the data directory: ASF/AMC (subjects 01-03), BVH (05-09).
ASF_AMC_DIR = "cmu-asfamc"
BVH_DIR = "cmu-bvh"


def cmu_clip_names(data_dir: str | Path | None = None) -> list[str]:
    """The CMU clip names available in the data directory, ASF/AMC and BVH, sorted
    (``01_01``, ..., ``09_12``)."""
    root = resolve_data_dir(data_dir)
    names = {p.stem for p in (root / ASF_AMC_DIR).glob("*.amc") if _CLIP_NAME.match(p.stem)}
    names |= {p.stem for p in (root / BVH_DIR).glob("*/*.bvh") if _CLIP_NAME.match(p.stem)}
    return sorted(names)


def cmu_clip_file(name: str, data_dir: str | Path | None = None) -> Path:
    """The file of a CMU clip name: ``cmu-asfamc/NN_MM.amc``, else ``cmu-bvh/NN/NN_MM.bvh``.

    Raises
    ------
    FileNotFoundError
        Neither exists.
    """
    root = resolve_data_dir(data_dir)
    amc = root / ASF_AMC_DIR / f"{name}.amc"
    if amc.is_file():
        return amc
    bvh = root / BVH_DIR / name.split("_")[0] / f"{name}.bvh"
    if bvh.is_file():
        return bvh
    raise FileNotFoundError(f"no CMU clip {name!r}: neither {amc} nor {bvh} exists (see `depthpose data check`)")


def resolve_motion_file(spec: str | Path, data_dir: str | Path | None = None) -> tuple[Path, Path | None]:
    """(motion file, skeleton file or None for BVH) for a path or a CMU clip name."""
    text = str(spec)
    path = Path(text)
    if _CLIP_NAME.match(text) and not path.exists():
        path = cmu_clip_file(text, data_dir)
    if not path.is_file():
        raise FileNotFoundError(f"motion file {path} does not exist")
    suffix = path.suffix.lower()
    if suffix == ".bvh":
        return path, None
    if suffix == ".amc":
        match = _CLIP_NAME.match(path.stem)
        subject = match.group(1) if match else path.stem.split("_")[0]
        asf = path.with_name(f"{subject}.asf")
        if not asf.is_file():
            raise FileNotFoundError(f"{path.name}: its skeleton {asf} does not exist")
        return path, asf
    raise ValueError(f"`motion` must be an .amc or .bvh file or a CMU clip name like 02_01, got {text!r}")


def load_source_motion(spec: str | Path, data_dir: str | Path | None = None) -> SourceMotion:
    """The source skeleton's motion of a clip (see :func:`resolve_motion_file`)."""
    motion_file, skeleton = resolve_motion_file(spec, data_dir)
    if skeleton is None:
        return load_bvh(motion_file)
    return load_asf_amc(skeleton, motion_file)


def load_motion(
    spec: str | Path, rest_joints: np.ndarray, *, data_dir: str | Path | None = None, fps: float | None = None
) -> Motion:
    """A clip retargeted onto a body model's rest joints, optionally resampled to ``fps``."""
    motion = retarget(load_source_motion(spec, data_dir), rest_joints)
    return motion if fps is None else motion.resample(fps)
