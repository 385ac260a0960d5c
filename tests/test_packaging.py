"""The distribution: every package is listed, and the wheel installs only `depthpose`."""

from __future__ import annotations

import shutil
import subprocess
import sys
import tomllib
import zipfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
PYPROJECT = tomllib.loads((REPO / "pyproject.toml").read_text("utf-8"))
SETUPTOOLS = PYPROJECT["tool"]["setuptools"]


def _package_folders() -> dict[str, Path]:
    """Every folder with an ``__init__.py`` under the mapped roots, by its installed name."""
    found = {}
    for name, folder in SETUPTOOLS["package-dir"].items():
        root = REPO / folder
        for init in root.rglob("__init__.py"):
            rel = init.parent.relative_to(root)
            found[".".join((name, *rel.parts))] = init.parent
    return found


def test_package_dir_maps_shared_and_services_into_depthpose():
    assert SETUPTOOLS["package-dir"] == {
        "depthpose": "shared/depthpose",
        "depthpose.services": "services/depthpose/services",
    }


def test_every_package_folder_is_listed():
    listed = set(SETUPTOOLS["packages"])
    folders = _package_folders()
    missing = sorted(set(folders) - listed)
    assert not missing, f"add to [tool.setuptools] packages in pyproject.toml: {missing}"
    stale = sorted(listed - set(folders))
    assert not stale, f"listed in pyproject.toml but no such folder with __init__.py: {stale}"


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> zipfile.ZipFile:
    """The wheel built offline from a copy of the source tree (the checkout stays clean)."""
    tmp = tmp_path_factory.mktemp("wheel")
    src = tmp / "src"
    src.mkdir()
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc", "*.egg-info", "build")
    for name in ("pyproject.toml", "README.md", "LICENSE"):
        if (REPO / name).exists():
            shutil.copy2(REPO / name, src / name)
    for folder in set(SETUPTOOLS["package-dir"].values()):
        shutil.copytree(REPO / folder, src / folder, ignore=ignore)
    out = tmp / "dist"
    run = subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "wheel",
            "--no-deps",
            "--no-build-isolation",
            "--no-index",
            "--disable-pip-version-check",
            "-q",
            "-w",
            str(out),
            str(src),
        ],
        capture_output=True,
        text=True,
        timeout=300,
        stdin=subprocess.DEVNULL,
    )
    assert run.returncode == 0, run.stdout + run.stderr
    wheels = list(out.glob("depthpose-*.whl"))
    assert len(wheels) == 1, wheels
    with zipfile.ZipFile(wheels[0]) as zf:
        yield zf


def test_wheel_holds_only_depthpose(wheel):
    version = PYPROJECT["project"]["version"]
    tops = {name.split("/", 1)[0] for name in wheel.namelist()}
    assert tops == {"depthpose", f"depthpose-{version}.dist-info"}


def test_wheel_holds_every_package_and_the_data_manifest(wheel):
    names = set(wheel.namelist())
    for package in SETUPTOOLS["packages"]:
        assert f"{package.replace('.', '/')}/__init__.py" in names, package
    assert "depthpose/data_manifest.json" in names
    version = PYPROJECT["project"]["version"]
    entry_points = wheel.read(f"depthpose-{version}.dist-info/entry_points.txt").decode()
    assert "depthpose = depthpose.cli:main" in entry_points


def test_test_module_names_are_unique():
    """pytest imports test modules by basename (rootdir-relative, no __init__ files): two
    test_x.py in different folders break collection of the whole suite."""
    names = {}
    for path in sorted(Path(__file__).parent.rglob("test_*.py")):
        assert path.name not in names, f"{path} and {names[path.name]} share a module name"
        names[path.name] = path


#: The import name of each distribution the extras name (where the two differ).
_IMPORT_NAMES = {"opencv-python-headless": "cv2", "eclipse-zenoh": "zenoh"}


def _requirement_names(requirements: list[str]) -> set[str]:
    """Distribution names of requirement strings, the extras of depthpose[...] expanded."""
    extras = PYPROJECT["project"]["optional-dependencies"]
    names: set[str] = set()
    for requirement in requirements:
        if requirement.startswith("depthpose["):
            for extra in requirement[len("depthpose[") :].rstrip("]").split(","):
                names |= _requirement_names(extras[extra.strip()])
        else:
            names.add(requirement.split(";")[0].split("[")[0].split("<")[0].split(">")[0].split("=")[0].strip())
    return names


def test_the_base_install_is_the_client_and_each_extra_adds_what_the_cli_expects():
    from depthpose.cli import EXTRA_MODULES

    base = _requirement_names(PYPROJECT["project"]["dependencies"])
    assert base == {"numpy", "eclipse-zenoh", "msgpack", "pydantic"}
    extras = PYPROJECT["project"]["optional-dependencies"]
    assert extras["client"] == []
    for extra, modules in EXTRA_MODULES.items():
        added = _requirement_names(extras[extra]) - base
        assert {_IMPORT_NAMES.get(name, name) for name in added} == set(modules), extra
    assert _requirement_names(extras["server"]) >= _requirement_names(extras["tracker"])
    assert _requirement_names(extras["test"]) >= _requirement_names(extras["server"])


def test_the_wheel_declares_the_extras(wheel):
    version = PYPROJECT["project"]["version"]
    metadata = wheel.read(f"depthpose-{version}.dist-info/METADATA").decode()
    for extra in ("client", "tracker", "server", "test"):
        assert f"Provides-Extra: {extra}" in metadata
    assert 'Requires-Dist: numba>=0.59; extra == "tracker"' in metadata
    assert not any(line.startswith("Requires-Dist: numba") and "extra" not in line for line in metadata.splitlines())
