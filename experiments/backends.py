"""Where a sweep's runs run, behind one interface: `LocalBackend` (`--jobs` processes on
this machine) and `ClusterBackend` (experiments/cluster.py: tasks on a Dask scheduler).
A backend starts each run and reports its end; the sweep keeps the books (`Sweep.begin`,
`Sweep.end`) and writes the tables, so every backend's rows mean the same."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from collections import deque
from collections.abc import Callable
from pathlib import Path
from typing import Protocol

from formation_swarm.bus.access import open_file
from formation_swarm.bus.processes import stop_processes
from formation_swarm.experiments.spec import PlannedRun

STOP_GRACE = 30.0  # s a `formation run` gets to stop its swarm after SIGTERM before SIGKILL


class Sweep(Protocol):
    """What a backend needs of the sweep (experiments/sweeping.py's `Sweep`): its folders
    and its books."""

    out: Path

    def run_dir(self, run: PlannedRun) -> Path: ...
    def scenario_file(self, run: PlannedRun) -> Path: ...
    def log_file(self, run: PlannedRun) -> Path: ...
    def begin(self, run: PlannedRun, **fields) -> None: ...
    def end(self, run: PlannedRun, **fields) -> None: ...
    def save(self) -> None: ...


class Backend(Protocol):
    def run(self, sw: Sweep, todo: list[PlannedRun], on_end: Callable[[PlannedRun], None]) -> None:
        """Run `todo`, calling `sw.begin` as each starts and `sw.end` then `on_end` as each
        ends; on an exception (Ctrl-C too) stop what runs, as Ctrl-C stops a run, and raise."""


def formation_run(scenario_file: Path, run_dir: Path, *flags: str) -> list[str]:
    """`formation run FILE --out DIR FLAGS`, through bus.lifecycle so that it gets SIGTERM
    if this process dies (and stops its swarm as on Ctrl-C)."""
    return [sys.executable, "-P", "-m", "formation_swarm.bus.lifecycle", str(os.getpid()), sys.executable, "-P", "-m", "formation_swarm",
            "run", str(scenario_file), "--out", str(run_dir), *flags]


def _stop(procs: list[subprocess.Popen]) -> None:
    """SIGTERM each `formation run` (it stops its swarm and writes an interrupted summary),
    SIGKILL what is left after STOP_GRACE."""
    stop_processes(procs, STOP_GRACE)


class LocalBackend:
    """`jobs` runs at a time as `formation run` processes on this machine."""

    def __init__(self, jobs: int):
        self.jobs = jobs

    def run(self, sw: Sweep, todo: list[PlannedRun], on_end: Callable[[PlannedRun], None]) -> None:
        _run_local(sw, todo, self.jobs, on_end)


def _run_local(sw: Sweep, todo: list[PlannedRun], jobs: int, on_end: Callable[[PlannedRun], None]) -> None:
    pending = deque(todo)
    running: dict[str, tuple[PlannedRun, subprocess.Popen, object]] = {}
    try:
        while pending or running:
            while pending and len(running) < jobs:
                r = pending.popleft()
                sw.begin(r, started=time.time(), where="local")
                log = os.fdopen(open_file(sw.log_file(r)), "wb")  # 0640, never through a symlink
                proc = subprocess.Popen(formation_run(sw.scenario_file(r), sw.run_dir(r)), stdout=log,
                                        stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                        start_new_session=True)
                running[r.name] = (r, proc, log)
            time.sleep(0.05)  # a child's exit has no event to wait on here
            for name, (r, proc, log) in list(running.items()):
                if proc.poll() is None:
                    continue
                log.close()
                del running[name]
                sw.end(r, exit_code=proc.returncode)
                on_end(r)
    except BaseException:
        _stop([p for _, p, _ in running.values()])
        for r, proc, log in running.values():
            log.close()
            sw.end(r, exit_code=proc.returncode)
        raise
