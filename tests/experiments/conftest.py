"""One small local sweep shared by the tests of a whole sweep: Fig. 4 for 0.5 s, two values
of d, two repeats, jittered starts, two swarms at once."""

from __future__ import annotations

import json
import os
import signal
import subprocess
from dataclasses import dataclass
from pathlib import Path

import pytest

from formation_swarm.experiments.results import read_csv
from tests.conftest import SCENARIOS, Launcher, kill_run, variant

SPEC = """[sweep]
scenario = "fig4.toml"
repeats = 2

[[axis]]
field = "control.d"
values = [0.45, 0.5]

[jitter]
start = 0.02
"""


class SweepProc(Launcher):
    """`formation sweep ARGS` as a child of the test (through `prefix`, e.g. a namespace),
    stopped by pid at the end with every run it started."""

    def __init__(self, args: list[str], out: Path, prefix: list[str] = ()):
        super().__init__(["sweep", *map(str, args), "--out", str(out)], out, prefix)
        self.out = out

    def wait(self, timeout: float = 300) -> subprocess.CompletedProcess:
        return super().wait(timeout)

    def cleanup(self) -> None:
        super().cleanup()
        for run_dir in (self.out / "runs").glob("*"):
            kill_run(run_dir)
            try:  # the runs' launchers are the sweep's children, not the test's
                pid = int(json.loads((run_dir / "run.json").read_text())["launcher_pid"])
                if b"launcher" in Path(f"/proc/{pid}/cmdline").read_bytes():
                    os.kill(pid, signal.SIGKILL)
            except (OSError, ValueError, KeyError):
                pass


@pytest.fixture
def sweeping():
    started: list[SweepProc] = []

    def start(args, out, prefix=()) -> SweepProc:
        sp = SweepProc(args, out, list(prefix))
        started.append(sp)
        return sp

    yield start
    for sp in started:
        sp.cleanup()


@dataclass
class LocalSweep:
    spec: Path
    out: Path
    rows: list[dict]  # results.csv as the first sweep wrote it
    stderr: str


@pytest.fixture(scope="session")
def local_sweep(tmp_path_factory) -> LocalSweep:
    work = tmp_path_factory.mktemp("sweep")
    variant(SCENARIOS / "paper-fig4.toml", work / "fig4.toml", duration="0.5")
    spec = work / "spec.toml"
    spec.write_text(SPEC)
    out = work / "out"
    sp = SweepProc([spec, "--jobs", "2"], out)
    try:
        done = sp.wait(300)
    finally:
        sp.cleanup()
    assert done.returncode == 0, done.stderr[-3000:]
    return LocalSweep(spec, out, read_csv(out / "results.csv"), done.stderr)
