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
_IMPORT_NAMES = {
    "opencv-python-headless": "cv2",
    "eclipse-zenoh": "zenoh",
    "python-osc": "pythonosc",
    "prometheus-client": "prometheus_client",
}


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
    assert base == {"numpy", "eclipse-zenoh", "msgpack", "configargparse"}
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


# ------------------------------------------------------------------------------------------------
# The base install on its own: a venv of the wheel and the distributions the base requirements
# name (taken from this environment, offline), nothing else.

#: Modules that a game client's import must not load (the tracker's, the server's, pydantic's).
_NOT_FOR_A_CLIENT = (
    "numba", "scipy", "cv2", "matplotlib", "tqdm", "fastapi", "starlette", "uvicorn", "pydantic",
    "depthpose.tracker", "depthpose.body", "depthpose.services",
)  # fmt: skip
#: Runs of each import in the timing (interleaved).
_IMPORT_RUNS = 5
#: What ``import depthpose.client`` may take beyond numpy, zenoh and msgpack themselves (s, the
#: fastest run of each). Measured 0.05-0.07 s with the machine's other core busy (numpy, zenoh
#: and msgpack took 0.26-0.3 s then, 0.12 s on a quiet machine); with pydantic it was 0.29 s
#: there; numba and scipy (the tracker) add 0.5 s and more.
_CLIENT_OVERHEAD_S = 0.2


def _base_distributions() -> set[str]:
    """The distributions of the base requirements and of what they require (no extras)."""
    from importlib.metadata import distribution

    found: set[str] = set()
    todo = list(_requirement_names(PYPROJECT["project"]["dependencies"]))
    while todo:
        name = todo.pop()
        if name.lower() in found:
            continue
        found.add(name.lower())
        for requirement in distribution(name).requires or []:
            if "extra ==" not in requirement.replace("extra==", "extra =="):
                todo.extend(_requirement_names([requirement]))
    return found


@pytest.fixture(scope="module")
def client_venv(wheel, tmp_path_factory) -> Path:
    """A fresh venv with ``pip install depthpose[client]``, offline: the wheel installed by pip,
    the base requirements' distributions linked in from this environment (only those)."""
    import venv
    from importlib.metadata import distribution

    root = tmp_path_factory.mktemp("client-venv")
    venv.EnvBuilder(with_pip=False, symlinks=True).create(root / "venv")
    python = root / "venv" / "bin" / "python"
    site = Path(
        subprocess.run(
            [python, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
            capture_output=True,
            text=True,
            check=True,
        ).stdout.strip()
    )
    deps = root / "deps"
    deps.mkdir()
    for name in _base_distributions():
        dist = distribution(name)
        for top in {f.parts[0] for f in dist.files or [] if f.parts[0] != ".."}:
            if not (deps / top).exists():
                (deps / top).symlink_to(Path(str(dist.locate_file(top))))
    (site / "depthpose-client-deps.pth").write_text(f"{deps}\n", "utf-8")
    whl = Path(wheel.filename)
    run = subprocess.run(
        [sys.executable, "-m", "pip", "--python", str(python), "install", "--no-deps", "--no-index",
         "--disable-pip-version-check", "-q", str(whl)],
        capture_output=True, text=True, timeout=300, stdin=subprocess.DEVNULL,
    )  # fmt: skip
    assert run.returncode == 0, run.stdout + run.stderr
    return python


def _timed_import(python: Path, statement: str) -> tuple[float, str]:
    """Seconds ``statement`` takes in a new interpreter, and the modules of _NOT_FOR_A_CLIENT it loaded."""
    code = (
        "import sys, time; t = time.perf_counter(); "
        f"{statement}; t = time.perf_counter() - t; "
        f"print(t, *[m for m in {_NOT_FOR_A_CLIENT!r} if m in sys.modules])"
    )
    run = subprocess.run([python, "-c", code], capture_output=True, text=True, timeout=120, stdin=subprocess.DEVNULL)
    assert run.returncode == 0, run.stderr
    seconds, *loaded = run.stdout.split()
    return float(seconds), " ".join(loaded)


def test_the_base_install_alone_runs_the_client_and_the_cli(client_venv):
    """In a venv of numpy, zenoh and msgpack only, the client imports (no pydantic, tracker or
    server to be found), and the CLI runs its client commands and names the extra of the others."""
    packages = subprocess.run(
        [client_venv, "-c", "import importlib.metadata as m; print(*sorted(d.name for d in m.distributions()))"],
        capture_output=True,
        text=True,
        check=True,
    ).stdout.split()
    assert set(packages) == {"depthpose", "numpy", "eclipse-zenoh", "msgpack", "ConfigArgParse"}
    seconds, loaded = _timed_import(client_venv, "import depthpose.client, depthpose.commands.watch")
    assert loaded == ""
    cli = client_venv.parent / "depthpose"
    run = subprocess.run([cli, "watch", "--help"], capture_output=True, text=True, timeout=60)
    assert run.returncode == 0 and "--camera-id" in run.stdout, run.stderr
    run = subprocess.run([cli, "up"], capture_output=True, text=True, timeout=60)
    assert run.returncode == 1 and "needs the server extra: pip install 'depthpose[server]'" in run.stderr
    run = subprocess.run([cli, "osc", "--target", "127.0.0.1:7110"], capture_output=True, text=True, timeout=60)
    assert run.returncode == 1 and "needs the osc extra: pip install 'depthpose[osc]'" in run.stderr
    run = subprocess.run([client_venv, "-c", "import depthpose.osc"], capture_output=True, text=True, timeout=60)
    assert run.returncode == 1 and "depthpose.osc needs the osc extra: pip install 'depthpose[osc]'" in run.stderr


def test_importing_the_client_is_quick_in_the_base_install(client_venv, record_property):
    """``import depthpose.client`` against ``import numpy, zenoh, msgpack`` (what it cannot do
    without), interleaved: depthpose's own share stays small, so that a game starts quickly
    (the target: under 0.3 s in all on a quiet machine, where the dependencies take 0.12 s).

    The fastest of a few runs of each is compared (noise only ever adds time), against a limit
    with room for a loaded machine; the medians are reported (``-s``, or the JUnit XML).
    """
    client, base = [], []
    for _ in range(_IMPORT_RUNS):
        seconds, loaded = _timed_import(client_venv, "import depthpose.client")
        assert loaded == "", f"import depthpose.client loaded {loaded}"
        client.append(seconds)
        base.append(_timed_import(client_venv, "import numpy, zenoh, msgpack")[0])
    median = _IMPORT_RUNS // 2
    for name, times in (("import_depthpose_client_s", client), ("import_numpy_zenoh_msgpack_s", base)):
        record_property(name, round(sorted(times)[median], 3))
    print(
        f"\nimport depthpose.client {sorted(client)[median]:.3f} s, numpy, zenoh, msgpack "
        f"{sorted(base)[median]:.3f} s (medians of {_IMPORT_RUNS}; fastest {min(client):.3f} s, {min(base):.3f} s)"
    )
    overhead = min(client) - min(base)
    assert overhead < _CLIENT_OVERHEAD_S, (
        f"import depthpose.client takes {min(client):.3f} s, {overhead:.3f} s more than its "
        f"dependencies ({min(base):.3f} s): more than {_CLIENT_OVERHEAD_S} s"
    )
