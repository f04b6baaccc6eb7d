"""Experiments above a run: sweeps and Monte Carlo over any scenario field (`formation
sweep`, docs/experiments.md), and a Python API for notebooks.

    from formation_swarm import experiments
    r = experiments.run("scenarios/paper-fig4.toml")      # or a Scenario object
    r.summary["min_distance"], r.t.shape, r.s.shape        # (steps,), (steps, n, dim)
    sw = experiments.sweep("loss.toml", out="runs/loss")   # runs what is missing
    sw.rows[0]["min_distance"]; sw.dataframe()             # pandas, if installed
    fz = experiments.falsify("falsify.toml", out="runs/fz")   # the falsifier: falsify.json as a dict

Every run is a `formation run` process (or, `--engine inprocess` and the falsifier, a run
of the in-process reference in a worker process), never the launcher imported; nothing
imports this package (tests/test_layers.py).
"""

from __future__ import annotations

import subprocess
import sys
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from formation_swarm.bus.processes import stop_processes
from formation_swarm.rundir.summary import SUMMARY_FILE, SummaryError, read_summary
from formation_swarm.scenario import Scenario, ScenarioError, dumps

__all__ = ["RunResult", "SweepResult", "falsify", "open_run", "read_sweep", "run", "sweep"]


@dataclass(frozen=True)
class RunResult:
    run_dir: Path
    status: str
    summary: dict  # summary.json
    t: np.ndarray  # (steps,) simulated time, s
    s: np.ndarray  # (steps, n, dim) every agent's position, from the recording
    ids: tuple[int, ...]  # agent id of each column of s


def run(scenario: str | Path | Scenario, out: str | Path | None = None, flags: Sequence[str] = (),
        timeout: float | None = None) -> RunResult:
    """Run one scenario (a file, or a Scenario built in Python) with `formation run`, and
    read it back: its summary and its trajectories as numpy arrays. `out` defaults to a
    new temporary folder; `flags` go to `formation run` (e.g. ["--mode", "realtime"]).
    ScenarioError for a scenario it refuses; RuntimeError if the run left no summary.
    On an interrupt (a notebook's too) or after `timeout` s the swarm is stopped as Ctrl-C
    stops it, and the exception raised."""
    from formation_swarm.experiments.backends import STOP_GRACE, formation_run

    out = Path(out) if out is not None else Path(tempfile.mkdtemp(prefix="formation-run-"))
    with tempfile.TemporaryDirectory(prefix="formation-scenario-") as tmp:
        if isinstance(scenario, Scenario):
            path = Path(tmp) / f"{scenario.run.name}.toml"
            path.write_text(dumps(scenario))
        else:
            path = Path(scenario)
        errors = Path(tmp) / "stderr"  # a file, not a pipe: nothing blocks while the swarm stops
        with errors.open("w") as err_file:
            proc = subprocess.Popen(formation_run(path, out, *flags), stdout=subprocess.DEVNULL, stderr=err_file,
                                    stdin=subprocess.DEVNULL, start_new_session=True)
            try:
                proc.wait(timeout=timeout)
            except BaseException:
                stop_processes([proc], STOP_GRACE)
                raise
        err = errors.read_text(errors="replace")
    if proc.returncode == 2:
        lines = err.strip().splitlines()
        raise ScenarioError(lines[-1].removeprefix("error: ") if lines else f"{path}: refused by formation run")
    if not (out / SUMMARY_FILE).exists():
        raise RuntimeError(f"formation run exited with code {proc.returncode} and left no summary in {out}:\n"
                           f"{err[-2000:]}")
    return open_run(out)


def open_run(run_dir: str | Path) -> RunResult:
    """A finished run folder read back: its summary and its trajectories as numpy arrays
    (RuntimeError if the folder holds no summary or no recording)."""
    from formation_swarm.recording.read import read_trajectories

    out = Path(run_dir)
    try:
        summary = read_summary(out)
    except SummaryError as exc:
        raise RuntimeError(f"{out}: not a finished run folder ({exc})") from None
    tr = read_trajectories(out)
    return RunResult(run_dir=out, status=summary["status"], summary=summary, t=np.asarray(tr.t),
                     s=np.asarray(tr.s), ids=tuple(tr.ids))


@dataclass(frozen=True)
class SweepResult:
    out: Path
    rows: list[dict]  # results.csv: one per run
    points: list[dict]  # points.csv: one per point

    def dataframe(self, table: str = "results"):
        """The rows (or, `table="points"`, the points) as a pandas DataFrame; pandas is not
        a dependency of this project: ImportError if it is missing."""
        if table not in ("results", "points"):
            raise ValueError(f"table: expected 'results' or 'points', got {table!r}")
        try:
            import pandas as pd
        except ImportError:
            raise ImportError("SweepResult.dataframe needs pandas (pip install pandas); .rows are plain dicts") \
                from None
        return pd.DataFrame(self.rows if table == "results" else self.points)


def sweep(spec: str | Path, out: str | Path, jobs: int | None = None, cluster: str | None = None,
          fresh: bool = False, progress=sys.stderr, keys: str | Path | None = None,
          insecure: bool = False, engine: str = "swarm") -> SweepResult:
    """`formation sweep SPEC --out OUT [--engine inprocess]` in this process (the runs are
    processes, as there): SpecError for a bad spec or a scenario the in-process engine
    cannot reproduce, KeyboardInterrupt stops the runs in flight. A `cluster` is tls://
    with this machine's bundle `keys`, or plain with `insecure`, as `--cluster`
    (ValueError otherwise; experiments.cluster.ClusterError if it cannot run the sweep)."""
    from formation_swarm.experiments.sweeping import execute, open_sweep

    security = None
    if cluster:
        from formation_swarm.experiments.cluster import check_address

        security, warning = check_address(cluster, Path(keys) if keys is not None else None, insecure)
        if warning and progress is not None:
            progress.write(warning)
    sw = open_sweep(Path(spec), Path(out), fresh=fresh)
    execute(sw, jobs=jobs, cluster=cluster, stream=progress, security=security, engine=engine)
    return read_sweep(out)


def falsify(spec: str | Path, out: str | Path, jobs: int | None = None, worst: int = 3, confirm: bool = False,
            fresh: bool = False, progress=sys.stderr) -> dict:
    """`formation falsify SPEC --out OUT` in this process (its runs in worker processes):
    falsify.json's content as a dict (`methods`, `worst` with each run's `conditions`,
    `confirm`); the evaluations are OUT/evaluations.csv (`read_csv`). SpecError for a bad
    spec or a missing falsify extra."""
    from formation_swarm.experiments.falsify import falsify as run_falsify

    return run_falsify(Path(spec), Path(out), jobs=jobs, worst=worst, confirm=confirm, fresh=fresh, stream=progress)


def read_sweep(out: str | Path) -> SweepResult:
    """A sweep's tables as written in OUT (values typed back: numbers, lists, None)."""
    from formation_swarm.experiments.results import read_csv

    out = Path(out)
    return SweepResult(out, read_csv(out / "results.csv"), read_csv(out / "points.csv"))
