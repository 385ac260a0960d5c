"""The layers: every module in one, no import upwards, the client light, no import cycle.

The contracts are those of ``[tool.importlinter]`` in pyproject.toml (``bash deploy/run.sh lint``
runs import-linter on them); this test reads the source itself (every ``import`` statement,
those inside functions and under ``TYPE_CHECKING`` too) so that pytest alone enforces them.
"""

from __future__ import annotations

import ast
import subprocess
import sys
import tomllib
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
PYPROJECT = tomllib.loads((REPO / "pyproject.toml").read_text("utf-8"))
CONTRACTS = {c["id"]: c for c in PYPROJECT["tool"]["importlinter"]["contracts"]}
#: Package folders, by the import name they install as (pyproject's package-dir).
ROOTS = {name: REPO / folder for name, folder in PYPROJECT["tool"]["setuptools"]["package-dir"].items()}
#: Packages that hold modules of several layers; their ``__init__`` imports nothing.
CONTAINERS = {"depthpose", "depthpose.commands"}
#: What a wire-layer module may import besides the standard library and depthpose (the base
#: install: configargparse for the configuration that depthpose health reads too).
CLIENT_PACKAGES = {"numpy", "msgpack", "zenoh", "configargparse"}
#: Wire-layer modules of an extra of their own, and what that extra adds (depthpose[osc]).
CLIENT_EXTRAS = {"depthpose.osc": {"pythonosc"}, "depthpose.commands.osc": {"pythonosc"}}


def source_modules(roots: dict[str, Path] = ROOTS) -> dict[str, Path]:
    """Every module of the distribution by its import name."""
    found = {}
    for name, root in roots.items():
        for path in sorted(root.rglob("*.py")):
            parts = path.relative_to(root).with_suffix("").parts
            if parts[-1] == "__init__":
                parts = parts[:-1]
            found[".".join((name, *parts))] = path
    return found


def imports_of(module: str, path: Path, modules: set[str]) -> set[str]:
    """The modules ``module`` imports: depthpose modules by name, others by top-level package."""
    is_package = path.name == "__init__.py"
    found = set()
    for node in ast.walk(ast.parse(path.read_text("utf-8"), str(path))):
        if isinstance(node, ast.Import):
            found |= {alias.name for alias in node.names}
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                package = module if is_package else module.rpartition(".")[0]
                for _ in range(node.level - 1):
                    package = package.rpartition(".")[0]
                base = f"{package}.{node.module}" if node.module else package
            else:
                base = node.module or ""
            for alias in node.names:  # `from depthpose import bus` imports a module
                found.add(f"{base}.{alias.name}" if f"{base}.{alias.name}" in modules else base)
    resolved = set()
    for name in found:
        if name.split(".")[0] != "depthpose":
            resolved.add(name.split(".")[0])
            continue
        while name not in modules and "." in name:  # `import depthpose.x.y` of a name in a module
            name = name.rpartition(".")[0]
        resolved.add(name)
    return resolved - {module}


def import_graph(roots: dict[str, Path] = ROOTS) -> dict[str, set[str]]:
    modules = source_modules(roots)
    return {m: imports_of(m, p, set(modules)) for m, p in modules.items()}


def _layer_entries() -> list[list[str]]:
    """The layers of the contract, highest first, each a list of full module names."""
    contract = CONTRACTS["layers"]
    (container,) = contract["containers"]
    return [
        [f"{container}.{tail.strip()}" for tail in layer.replace("|", ":").split(":")] for layer in contract["layers"]
    ]


def layer_of(module: str, layers: list[list[str]]) -> int | None:
    """Index of the layer holding ``module`` (0 = the highest), None when in none."""
    best, best_len = None, -1
    for i, entries in enumerate(layers):
        for entry in entries:
            if (module == entry or module.startswith(entry + ".")) and len(entry) > best_len:
                best, best_len = i, len(entry)
    return best


def upward_imports(graph: dict[str, set[str]]) -> list[str]:
    layers = _layer_entries()
    found = []
    for module, imported in sorted(graph.items()):
        mine = layer_of(module, layers)
        for other in sorted(imported & set(graph)):
            theirs = layer_of(other, layers)
            if mine is not None and theirs is not None and theirs < mine:
                found.append(f"{module} imports {other}")
    return found


def import_cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The groups of files that import each other, directly or through others (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    groups: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph[v] & set(graph)):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            group = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                group.append(w)
                if w == v:
                    break
            if len(group) > 1:
                groups.append(sorted(group))

    for module in sorted(graph):
        if module not in index:
            visit(module)
    return groups


GRAPH = import_graph()


def test_every_module_is_in_one_layer():
    layers = _layer_entries()
    unplaced = sorted(m for m in GRAPH if m not in CONTAINERS and layer_of(m, layers) is None)
    assert not unplaced, f"add these modules to a layer of [tool.importlinter] in pyproject.toml: {unplaced}"
    for container in CONTAINERS:
        assert not (GRAPH[container] & set(GRAPH)), f"{container} holds several layers: it must import none"


def test_no_module_imports_a_higher_layer():
    assert upward_imports(GRAPH) == []


def test_the_wire_and_the_client_import_only_numpy_msgpack_and_zenoh():
    contract = CONTRACTS["client-light"]
    stdlib = set(sys.stdlib_module_names) | {"__future__"}
    for module in contract["source_modules"]:
        external = {m for m in GRAPH[module] if not m.startswith("depthpose")} - stdlib
        allowed = CLIENT_PACKAGES | CLIENT_EXTRAS.get(module, set())
        assert external <= allowed, f"{module} imports {sorted(external - allowed)}"
        assert not (external & set(contract["forbidden_modules"]))


def test_the_library_imports_no_http_server():
    contract = CONTRACTS["library-no-server"]
    for module, imported in GRAPH.items():
        if any(module == s or module.startswith(s + ".") for s in contract["source_modules"]):
            assert not (imported & set(contract["forbidden_modules"])), module


def test_no_two_files_import_each_other():
    assert import_cycles(GRAPH) == []


def test_importing_the_client_loads_no_tracker_and_no_server():
    """In a fresh interpreter: what ``import depthpose.client`` brings into sys.modules."""
    heavy = (
        "numba",
        "scipy",
        "cv2",
        "fastapi",
        "matplotlib",
        "starlette",
        "uvicorn",
        "tqdm",
        "pydantic",
        "depthpose.tracker",
        "depthpose.body",
        "depthpose.services",
    )
    code = (
        f"import sys, depthpose.client, depthpose.commands.watch; "
        f"print(' '.join(m for m in {heavy!r} if m in sys.modules))"
    )
    run = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=60, stdin=subprocess.DEVNULL
    )
    assert run.returncode == 0, run.stderr
    assert run.stdout.split() == []
