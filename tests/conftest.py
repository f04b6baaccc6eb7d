"""Shared helpers for tests that start real processes.

Every process a test starts is stopped by its pid, even when the test fails: the
launcher's own pid, and the pids of the processes it started (from `run.json`), checked
against the run id so that a reused pid is never hit.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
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
