"""The layers of the tree, read from the source itself (docs/architecture.md):

    core  <  scenario, recording  <  bus  <  rundir  <  security, agents, world, bridge, tools
          <  hosts  <  launcher  <  experiments, bench  <  cli

Each room (a top-level folder, installed as `formation_swarm.<room>`) imports only from
layers below it (and itself); `agents` and `world` never import each other; nothing imports
`cli`, `bench` or `experiments` (which starts runs as processes), and only the CLI imports
the launcher; the tools on finished runs load no zenoh; the pure core imports nothing but
numpy and the standard library, and no clock, logging or threads.
"""

from __future__ import annotations

import ast
import subprocess
import sys
import tomllib
from collections import defaultdict
from pathlib import Path

import pytest

from tests.conftest import ROOT

LAYER = {"core": 0, "scenario": 1, "recording": 1, "bus": 2, "rundir": 3, "security": 4, "agents": 4, "world": 4,
         "bridge": 4, "tools": 4, "hosts": 5, "launcher": 6, "experiments": 7, "bench": 7, "cli": 8}
# Rooms of one layer import each other only where named here (none of these pairs may).
SIBLINGS_APART = {("agents", "world"), ("world", "agents"), ("scenario", "recording"),
                  ("bridge", "agents"), ("bridge", "world"), ("agents", "bridge"), ("world", "bridge")}
PACKAGE = "formation_swarm"  # the one import package; its rooms are the top-level folders
PURE_EXTRA_FORBIDDEN = {"time", "logging", "threading", "zenoh", "rerun", "msgpack"}


def _packages() -> list[str]:
    """Every top-level folder of the tree that is a Python package (tests aside)."""
    return sorted(p.parent.name for p in ROOT.glob("*/__init__.py") if p.parent.name not in ("tests", PACKAGE))


def _top(module: str, names: tuple[str, ...] = ()) -> set[str]:
    """The room a module path names: `formation_swarm.bus.keys` -> bus (`from
    formation_swarm import bus, world` -> both), any other -> its first part."""
    parts = module.split(".")
    if parts[0] != PACKAGE:
        return {parts[0]}
    if len(parts) > 1:
        return {parts[1]}
    return set(names) or {PACKAGE}


def _imports(path: Path) -> set[str]:
    """Rooms and top-level names imported by a file, relative imports resolved to its room."""
    names = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            for a in node.names:
                names |= _top(a.name)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                names.add(path.relative_to(ROOT).parts[0])
            elif node.module:
                names |= _top(node.module, tuple(a.name for a in node.names))
    return names


def _graph() -> dict[str, dict[str, set[str]]]:
    """package -> imported project package -> the files that import it."""
    ours = set(_packages())
    graph: dict[str, dict[str, set[str]]] = defaultdict(lambda: defaultdict(set))
    for pkg in ours:
        for f in (ROOT / pkg).rglob("*.py"):
            for name in _imports(f) & ours - {pkg}:
                graph[pkg][name].add(str(f.relative_to(ROOT)))
    return graph


def test_every_package_has_a_layer():
    assert set(_packages()) <= set(LAYER), f"give {set(_packages()) - set(LAYER)} a layer in this test and the docs"


def test_no_cycle_between_packages():
    graph = _graph()
    state: dict[str, int] = {}

    def visit(p: str, path: list[str]) -> None:
        state[p] = 1
        for q in graph.get(p, {}):
            if state.get(q) == 1:
                pytest.fail(f"import cycle: {' -> '.join(path + [q])}")
            if q not in state:
                visit(q, path + [q])
        state[p] = 2

    for p in _packages():
        if p not in state:
            visit(p, [p])


def _module_name(path: Path) -> str:
    rel = path.relative_to(ROOT).with_suffix("")
    parts = rel.parts[:-1] if rel.name == "__init__" else rel.parts
    return ".".join((PACKAGE, *parts))


def test_no_import_circle_between_modules():
    """Imports, those inside functions too (TYPE_CHECKING ones aside), form no circle between
    modules: a lazy import hides a circle from Python, not from the reader."""
    files = {_module_name(f): f for pkg in _packages() if pkg != "bench" for f in (ROOT / pkg).rglob("*.py")}
    graph: dict[str, set[str]] = {}
    for name, f in files.items():
        deps = set()
        tree = ast.parse(f.read_text(), str(f))
        typing_only = {id(n) for block in ast.walk(tree) if isinstance(block, ast.If)
                       and ast.unparse(block.test).endswith("TYPE_CHECKING") for n in ast.walk(block)}
        for node in ast.walk(tree):
            if id(node) in typing_only:
                continue
            found = [node.module] if isinstance(node, ast.ImportFrom) and node.module and not node.level else \
                [a.name for a in node.names] if isinstance(node, ast.Import) else []
            if isinstance(node, ast.ImportFrom) and node.module:
                found += [f"{node.module}.{a.name}" for a in node.names]
            deps |= {m for m in found if m in files and m != name and not name.startswith(m + ".")}  # its own package aside
        graph[name] = deps
    state: dict[str, int] = {}

    def visit(m: str, path: list[str]) -> None:
        state[m] = 1
        for q in graph[m]:
            if state.get(q) == 1:
                pytest.fail(f"import circle: {' -> '.join(path[path.index(q):] + [q]) if q in path else q}")
            if q not in state:
                visit(q, path + [q])
        state[m] = 2

    for m in sorted(graph):
        if m not in state:
            visit(m, [m])


@pytest.mark.parametrize("pkg", _packages())
def test_imports_go_down_the_layers_only(pkg):
    wrong = {q: sorted(files) for q, files in _graph().get(pkg, {}).items()
             if LAYER[q] >= LAYER[pkg] or (pkg, q) in SIBLINGS_APART}
    assert not wrong, f"{pkg} (layer {LAYER[pkg]}) imports {wrong}"


def test_nothing_imports_the_cli_the_experiments_or_the_benchmark():
    graph = _graph()
    for top, allowed in (("cli", set()), ("bench", set()), ("experiments", set()), ("launcher", {"cli"})):
        users = {p: sorted(files) for p, deps in graph.items() for q, files in deps.items() if q == top
                 and p not in allowed}
        assert not users, f"{top} is imported by {users}"


def test_the_tools_on_finished_runs_load_no_zenoh():
    """`formation report`, `export` and `view` may not open a zenoh session: importing them
    (and all they import) loads no zenoh at all."""
    modules = sorted(f"formation_swarm.tools.{p.stem}" for p in (ROOT / "tools").glob("*.py") if p.stem != "__init__")
    code = ("import sys\n" + "".join(f"import {m}\n" for m in modules)
            + "print(sorted(m for m in sys.modules if m == 'zenoh' or m.startswith('zenoh.')))")
    out = subprocess.run([sys.executable, "-P", "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[]", f"{modules} load {out.stdout.strip()}"


def test_one_package_is_installed():
    """pyproject installs every room as formation_swarm.<room>, and nothing else at the top."""
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    assert set(project["packages"]) == {PACKAGE} | {f"{PACKAGE}.{r}" for r in _packages() if r != "bench"}
    assert project["package-dir"] == {f"{PACKAGE}.{r}": r for r in _packages() if r != "bench"}


@pytest.mark.parametrize("path", sorted(str(p.relative_to(ROOT)) for p in (ROOT / "core").rglob("*.py")))
def test_the_core_is_pure(path):
    allowed = set(sys.stdlib_module_names) - PURE_EXTRA_FORBIDDEN | {"numpy", "core", "__future__"}
    assert _imports(ROOT / path) <= allowed, f"{path} imports {_imports(ROOT / path) - allowed}"


def test_the_checker_sees_a_violation(tmp_path, monkeypatch):
    """The rules fail on a tree that breaks them (so this test can fail)."""
    for pkg, body in {"core": "import rerun\nfrom formation_swarm.world import node\n", "world": "from formation_swarm import agents\n",
                      "agents": "from formation_swarm.launcher import cli\n", "launcher": "", "bus": "from formation_swarm.world import x\n"}.items():
        (tmp_path / pkg).mkdir()
        (tmp_path / pkg / "__init__.py").write_text(body)
    monkeypatch.setattr(sys.modules[__name__], "ROOT", tmp_path)
    g = _graph()
    assert "world" in g["core"] and "agents" in g["world"] and "launcher" in g["agents"] and "world" in g["bus"]
    assert _imports(tmp_path / "core" / "__init__.py") - set(sys.stdlib_module_names) >= {"rerun"}


ROS2_USERS_BELOW_THE_LAUNCHER = {"world/ros2.py", "bridge/ros2.py"}  # the ROS 2 world and the live bridge


def test_rclpy_is_imported_only_where_it_is_used():
    """No module the fork server preloads, nor the simulated world or the agents, imports
    rclpy (its import costs a quarter of a second of CPU and its threads must start in the
    child): below the launcher, only the ROS 2 world's module and the bridge's do."""
    users = {str(f.relative_to(ROOT)) for pkg in _packages() if LAYER[pkg] < LAYER["launcher"]
             for f in (ROOT / pkg).rglob("*.py") if "rclpy" in _imports(f)}
    assert users <= ROS2_USERS_BELOW_THE_LAUNCHER, users


def test_no_room_holds_more_than_a_fifth_of_the_code():
    """A room that grows past a fifth of the package's lines holds more than one job (the
    launcher held 26 % before it was cut along its seams)."""
    lines = {pkg: sum(len(f.read_text().splitlines()) for f in (ROOT / pkg).rglob("*.py"))
             for pkg in _packages() if pkg != "bench"}
    total = sum(lines.values())
    big = {pkg: f"{100 * n / total:.0f} %" for pkg, n in lines.items() if n > 0.2 * total}
    assert not big, big
