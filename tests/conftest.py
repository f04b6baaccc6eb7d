"""Shared helpers for tests that start real processes.

Every process a test starts is stopped by its pid, even when the test fails: the
launcher's own pid, and the pids of the processes it started (from `run.json`), checked
against the run id so that a reused pid is never hit.
"""

from __future__ import annotations

import ast
import functools
import inspect
import json
import os
import signal
import subprocess
import sys
import threading
import time
import warnings
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SCENARIOS = ROOT / "scenarios"


def pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    # A zombie still answers kill(0); it is gone for our purposes.
    try:
        return Path(f"/proc/{pid}/stat").read_text().split(")")[-1].split()[0] != "Z"
    except OSError:
        return False


def run_pids(run_dir: Path) -> dict[str, int]:
    try:
        return json.loads((run_dir / "run.json").read_text())["processes"]
    except (OSError, ValueError, KeyError):
        return {}


def kill_run(run_dir: Path) -> None:
    """SIGKILL every process of a run that is still alive and still ours: the world and the
    agents (their command line holds the run id), the fork server they came from, and the
    live view's Rerun proxy and viewer (their command line holds the rerun binary)."""
    try:
        info = json.loads((run_dir / "run.json").read_text())
        run_id = info["run_id"]
    except (OSError, ValueError, KeyError):
        return
    marks = [(pid, run_id.encode()) for pid in run_pids(run_dir).values()]
    marks += [(pid, b"rerun") for pid in info.get("live_processes", {}).values()]
    if info.get("fork_server"):
        marks.append((info["fork_server"], b"hosts.forkserver"))
    for pid, mark in marks:
        try:
            cmdline = Path(f"/proc/{pid}/cmdline").read_bytes()
        except OSError:
            continue
        if mark in cmdline:
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass


class Launcher:
    """`python -m formation_swarm ARGS` as a child of the test (through `prefix`, e.g. `ip netns
    exec NS`), stopped by pid at the end with the run in `run_dir`."""

    def __init__(self, args: list[str], run_dir: Path, prefix: list[str] = ()):
        self.run_dir = run_dir
        self.proc = subprocess.Popen([*prefix, sys.executable, "-m", "formation_swarm", *args], cwd=ROOT,
                                     stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)

    def wait(self, timeout: float) -> subprocess.CompletedProcess:
        out, err = self.proc.communicate(timeout=timeout)
        return subprocess.CompletedProcess(self.proc.args, self.proc.returncode, out, err)

    def wait_for(self, predicate, timeout: float, what: str) -> None:
        deadline = time.monotonic() + timeout
        while not predicate():
            if self.proc.poll() is not None:
                raise AssertionError(f"launcher exited ({self.proc.returncode}) before {what}")
            if time.monotonic() > deadline:
                raise AssertionError(f"timed out after {timeout} s waiting for {what}")
            time.sleep(0.05)

    def cleanup(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()
        kill_run(self.run_dir)
        for stream in (self.proc.stdout, self.proc.stderr):
            if stream:
                stream.close()


@pytest.fixture
def launcher():
    started: list[Launcher] = []

    def start(args: list[str], run_dir: Path) -> Launcher:
        lz = Launcher(args, run_dir)
        started.append(lz)
        return lz

    yield start
    for lz in started:
        lz.cleanup()


def run_scenario(scenario: Path, run_dir: Path, *extra: str, timeout: float = 240.0) -> subprocess.CompletedProcess:
    lz = Launcher(["run", str(scenario), "--out", str(run_dir), *extra], run_dir)
    try:
        return lz.wait(timeout)
    finally:
        lz.cleanup()


@pytest.fixture(scope="session")
def readme_run(tmp_path_factory) -> tuple[Path, subprocess.CompletedProcess]:
    """The README's first command, `formation run scenarios/paper-fig4.toml`, run once for
    every test that only reads its finished folder (none may write into it)."""
    run_dir = tmp_path_factory.mktemp("paper-fig4")
    out = run_scenario(SCENARIOS / "paper-fig4.toml", run_dir)
    assert out.returncode == 0, out.stderr
    return run_dir, out


def grab_session(endpoint: list[str], cred) -> tuple[object, threading.Event, object]:
    """A zenoh session with credential `cred` under a zid of nobody's (an insider's), an
    event set when the router closes it, and the listener that sets it (keep it
    referenced). Closed before it opened: None for the session, the event set."""
    import zenoh

    from formation_swarm.bus import access
    from formation_swarm.bus.session import client_config

    closed = threading.Event()
    try:
        session = zenoh.open(access.authenticate(client_config(endpoint), cred))
    except zenoh.ZError:
        closed.set()
        return None, closed, None
    listener = session.info.declare_transport_events_listener(
        lambda e: closed.set() if e.kind == zenoh.SampleKind.DELETE else None)
    return session, closed, listener


def variant(src: Path, dst: Path, **replace: str) -> Path:
    """A copy of a scenario file with `key = value` lines replaced (first match each)."""
    lines = src.read_text().splitlines()
    for key, value in replace.items():
        for k, line in enumerate(lines):
            if line.split("=")[0].strip() == key:
                lines[k] = f"{key} = {value}"
                break
        else:
            raise KeyError(key)
    dst.write_text("\n".join(lines) + "\n")
    return dst


def not_warnings(stderr: str) -> list[str]:
    """The lines of a command's stderr that are not `warning: …` lines (e.g. stiff repulsion)."""
    return [line for line in stderr.splitlines() if not line.startswith("warning: ")]


PLUGINS = Path(__file__).resolve().parent / "plugins"


@pytest.fixture
def law_plugins(tmp_path, monkeypatch):
    """tests/plugins/brokenlaws.py as an installed distribution `formation-test-laws`
    (a dist-info folder on sys.path and PYTHONPATH, for this test and the processes it
    starts): entry points `broken` and `wrong_shape` of group formation_swarm.laws."""
    import shutil

    from formation_swarm.scenario import registry as laws

    site = tmp_path / "site"
    site.mkdir()
    shutil.copy(PLUGINS / "brokenlaws.py", site)
    info = site / "formation_test_laws-0.0.1.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: formation-test-laws\nVersion: 0.0.1\n")
    (info / "entry_points.txt").write_text("[formation_swarm.laws]\nbroken = brokenlaws:broken\n"
                                           "wrong_shape = brokenlaws:wrong_shape\n")
    monkeypatch.syspath_prepend(str(site))
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join(filter(None, [str(site), os.environ.get("PYTHONPATH")])))
    laws.installed.cache_clear()
    laws.get.cache_clear()
    yield site
    monkeypatch.undo()
    laws.installed.cache_clear()
    laws.get.cache_clear()



# --- Lanes ----------------------------------------------------------------------------------
# Each test gets the markers of its kind here, from where it is and what it uses, so that a
# test that is moved or added is sorted without a marker of its own. pyproject.toml registers
# the markers (--strict-markers refuses any other); `pytest -m "not slow"` is the fast lane.

KINDS = {"swarm", "netns", "browser", "ros2"}  # a test of any of these kinds is also `slow`
FOLDER_KIND = {"swarm": "swarm"}  # tests/<folder>/
# Fixtures that start a swarm (a `formation run`, or a sweep of them), by name.
FIXTURE_KIND = {"launcher": "swarm", "readme_run": "swarm", "sweeping": "swarm", "local_sweep": "swarm"}
# The helper modules whose use (by the test, a fixture of its, or a helper function of the
# tests that either calls) makes a test of their kind.
HELPER_KIND = {"tests.netns": "netns", "tests.browser": "browser"}
# A test in a file that imports one of these (at its top, in a function or by importorskip).
ROS2_IMPORTS = {"rclpy", "rosbags", "mcap", "mcap_ros2"}
# A test skipped when one of these is missing (named in its skipif's reason): the headless
# rerun viewer renders on Mesa's Vulkan software renderer, and chromium is chromium.
BROWSER_PACKAGES = ("mesa-vulkan-drivers", "chromium")
# Tests over ~2 s on a 2-core machine that nothing above tells apart, by node id (a
# parametrized test by its function's), each with its kind besides slow, if it has one.
# Plain unit tests near 2 s (core's eq. 10 rotation, a sweep spec's expansion) stay fast.
SLOW = {
    # experiments.run, the notebook API, runs three swarms (~12 s).
    "tests/experiments/test_api.py::test_a_run_from_a_file_and_from_a_scenario_object_gives_the_same_arrays": "swarm",
    # The installed `formation` entry point runs a swarm (and `formation report`; 3-5 s).
    "tests/rundir/test_run_folder.py::test_a_folder_of_look_alike_packages_cannot_shadow_the_project": "swarm",
    "tests/rundir/test_run_folder.py::test_the_run_folder_holds_the_resolved_scenario_every_reader_uses": "swarm",
    # `formation laws check linear` ends with a distributed run of the law (~4 s).
    "tests/cli/test_lawcheck.py::test_laws_check_passes_for_the_example_law": "swarm",
    # `formation run --serve` refused on a port nobody holds: the CLI's and rerun's imports (~3 s).
    "tests/launcher/test_live_doors.py::test_a_port_another_user_listens_on_is_refused_before_the_run_streams_to_it":
        None,
    # A TLS Dask scheduler on loopback (and a lying worker, and a sweep; 3-12 s).
    "tests/experiments/test_cluster_doors.py::test_a_plain_cluster_is_refused_before_anything_is_sent": None,
    "tests/experiments/test_cluster_doors.py::"
    "test_a_client_without_the_swarms_certificate_is_refused_and_a_sweep_without_workers_ends": None,
    "tests/experiments/test_cluster_doors.py::test_a_worker_result_that_is_not_plain_data_is_refused_by_the_sweep":
        None,
    # The falsifier's search (20 in-process runs) and its --confirm swarm (~20 s).
    "tests/experiments/test_falsify.py::test_the_falsifier_finds_law6s_collision_and_a_swarm_confirms_it": "swarm",
    # An in-process run read back with rerun and drawn by `formation report` (~2.5 s).
    "tests/experiments/test_inprocess.py::test_an_inprocess_run_folder_opens_as_a_swarms": None,
    # Waits out a 1 s --startup-timeout for a host that never answers (~2 s).
    "tests/hosts/test_placement.py::test_a_host_that_does_not_answer_fails_the_run_naming_it": None,
}


def _helper_kind(obj) -> str | None:
    """The kind of a helper: tests/netns.py's and tests/browser.py's (the module or a name
    from it), or the launcher of a `formation run` (run_scenario, Launcher and subclasses)."""
    if isinstance(obj, type(sys)):
        return HELPER_KIND.get(obj.__name__)
    if getattr(obj, "__module__", None) in HELPER_KIND:
        return HELPER_KIND[obj.__module__]
    if obj is run_scenario or (isinstance(obj, type) and issubclass(obj, Launcher)):
        return "swarm"
    return None


def _code_kinds(func, seen: set) -> set[str]:
    """The kinds of the helpers that `func` names (in its code or the code nested in it),
    and of those named by the tests' own functions that it calls."""
    func = getattr(func, "__wrapped__", func)
    code = getattr(func, "__code__", None)
    if code is None or code in seen:
        return set()
    seen.add(code)
    names, stack = set(), [code]
    while stack:
        c = stack.pop()
        names.update(c.co_names)
        stack += [k for k in c.co_consts if hasattr(k, "co_names")]
    kinds = set()
    for obj in (func.__globals__[n] for n in names if n in func.__globals__):
        if (kind := _helper_kind(obj)) is not None:
            kinds.add(kind)
        elif inspect.isfunction(obj) and obj.__module__.startswith("tests."):
            kinds |= _code_kinds(obj, seen)
    return kinds


@functools.cache
def _imports(path: Path) -> frozenset[str]:
    """The top-level names of the modules a test file imports anywhere in it, also by
    pytest.importorskip("NAME")."""
    out = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            out.update(a.name.split(".")[0] for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and not node.level:
            out.add(node.module.split(".")[0])
        elif (isinstance(node, ast.Call) and getattr(node.func, "attr", getattr(node.func, "id", None)) == "importorskip"
              and node.args and isinstance(node.args[0], ast.Constant)):
            out.add(str(node.args[0].value).split(".")[0])
    return frozenset(out)


def _kinds(item: pytest.Item) -> set[str]:
    """The kinds of a collected test, and "slow" if it is slow."""
    kinds = set()
    if item.path.is_relative_to(ROOT / "tests") and len(parts := item.path.relative_to(ROOT / "tests").parts) > 1:
        kinds.add(FOLDER_KIND.get(parts[0]))
    if item.path.suffix == ".py" and _imports(item.path) & ROS2_IMPORTS:
        kinds.add("ros2")
    seen: set = set()
    kinds |= _code_kinds(getattr(item, "function", None), seen)
    fixtures = getattr(item, "_fixtureinfo", None)
    for name, defs in (fixtures.name2fixturedefs.items() if fixtures else ()):
        kinds.add(FIXTURE_KIND.get(name))
        for d in defs:
            kinds |= _code_kinds(d.func, seen)
    if any(p in str(m.kwargs.get("reason", "")) for m in item.iter_markers("skipif") for p in BROWSER_PACKAGES):
        kinds.add("browser")
    name = item.nodeid.split("[")[0]
    if item.nodeid in SLOW or name in SLOW:
        kinds |= {"slow", SLOW.get(item.nodeid, SLOW.get(name))}
    kinds.discard(None)
    if kinds & KINDS:
        kinds.add("slow")
    return kinds


def pytest_collection_modifyitems(config, items):
    for item in items:
        for kind in sorted(_kinds(item)):
            item.add_marker(kind)
    # A test in SLOW that was moved or renamed would fall into the fast lane unseen.
    if config.args_source is pytest.Config.ArgsSource.TESTPATHS:
        stale = SLOW.keys() - {i.nodeid for i in items} - {i.nodeid.split("[")[0] for i in items}
        if stale:
            warnings.warn(pytest.PytestWarning(f"tests/conftest.py SLOW names no test: {', '.join(sorted(stale))}"), stacklevel=2)
