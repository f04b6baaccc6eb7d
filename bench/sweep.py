"""The sweep against the same runs started by hand (issue 25): `formation sweep` of one
point of `paper-fig4` repeated 8 times, at its default --jobs and at other values, and the
same 8 expanded scenarios run one after another with `formation run`, in the same
benchmark run. The experiments package is started as a process, never imported: it is a
layer above this one."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

from bench import rtt
from formation_swarm.rundir.summary import Status, read_summary

ROOT = Path(__file__).resolve().parents[1]
RUNS = 8
JOBS = (1, 2, 4)  # besides the default, which the sweep itself picks (read back from sweep.json)
OVERHEAD_GOAL_S = 0.5  # the sweep's own time per run: expanding, validating, collecting, tables
RATIO_GOAL = 1.0  # the sweep at its default --jobs over the same runs one after another


def spec_toml(scenario: Path, runs: int = RUNS) -> str:
    """One point, `runs` repeats: the same scenario with `runs` seeds (no fault draws from
    them in paper-fig4, so the same work each)."""
    return f'[sweep]\nscenario = {json.dumps(str(scenario))}\nrepeats = {runs}\n'


def write_inputs(folder: Path, duration: float | None) -> Path:
    """The spec (and, with `duration`, the shortened copy of paper-fig4 it sweeps)."""
    folder.mkdir(parents=True, exist_ok=True)
    scenario = ROOT / "scenarios" / "paper-fig4.toml"
    if duration is not None:
        lines = scenario.read_text().splitlines()
        k = next(k for k, line in enumerate(lines) if line.split("=")[0].strip() == "duration")
        lines[k] = f"duration = {duration!r}"
        scenario = folder / "paper-fig4.toml"
        scenario.write_text("\n".join(lines) + "\n")
    spec = folder / "spec.toml"
    spec.write_text(spec_toml(scenario))
    return spec


def _timed(args: list[str], timeout: float) -> tuple[float, subprocess.CompletedProcess]:
    t0 = time.perf_counter()
    proc = subprocess.Popen([sys.executable, "-m", "formation_swarm", *args], cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    try:
        out, err = proc.communicate(timeout=timeout)
    finally:
        rtt.stop(proc, grace=40.0)  # a sweep stops its runs on SIGTERM
    return time.perf_counter() - t0, subprocess.CompletedProcess(proc.args, proc.returncode, out, err)


def sweep(spec: Path, out: Path, jobs: int | None, timeout: float) -> dict:
    """`formation sweep SPEC --out OUT [--jobs N]` from nothing: its wall time, and the sum
    of its runs' own wall times (from sweep.json), whose difference over the runs is the
    sweep's overhead when they ran one at a time; and the sweep process's own CPU time per
    run, the same overhead on a machine too loaded for wall times to say much."""
    wall, done = _timed(["sweep", str(spec), "--out", str(out), "--fresh",
                         *(["--jobs", str(jobs)] if jobs else [])], timeout)
    if done.returncode != 0:
        raise RuntimeError(f"formation sweep exited with {done.returncode}: {done.stderr[-1500:]}")
    record = json.loads((out / "sweep.json").read_text())
    runs = record["runs"].values()
    statuses = [read_summary(out / "runs" / name)["status"] for name in record["runs"]]
    if statuses != [Status.COMPLETED] * len(statuses):
        raise RuntimeError(f"the sweep's runs ended {statuses}")
    busy = sum(r["ended"] - r["started"] for r in runs)
    return {"jobs": record["jobs"], "runs": len(statuses), "wall_s": wall, "runs_wall_sum_s": busy,
            "overhead_per_run_s": (wall - busy) / len(statuses) if record["jobs"] == 1 else None,
            "cpu_per_run_s": record["process_cpu_seconds"] / len(statuses)}


def one_after_another(scenarios: list[Path], out: Path, timeout: float) -> dict:
    """The same expanded scenarios, each `formation run` started when the last one ended."""
    walls = []
    for path in scenarios:
        wall, done = _timed(["run", str(path), "--out", str(out / path.stem)], timeout)
        if done.returncode != 0:
            raise RuntimeError(f"formation run {path.name} exited with {done.returncode}: {done.stderr[-1500:]}")
        walls.append(wall)
    return {"runs": len(walls), "wall_s": sum(walls), "run_wall_s": walls}


def measure(folder: Path, duration: float | None = None, jobs: tuple[int, ...] = JOBS,
            timeout: float = 900.0) -> dict:
    """The default sweep first (its expanded scenarios are the hand-run ones), then the
    runs one after another, then the sweep at each other --jobs; ratios to the hand-run."""
    spec = write_inputs(folder, duration)
    res: dict = {"scenario": "paper-fig4", "duration": duration, "sweeps": {}}
    default = sweep(spec, folder / "sweep-default", None, timeout)
    res["default_jobs"] = default["jobs"]
    res["sweeps"]["default"] = default
    scenarios = sorted((folder / "sweep-default" / "scenarios").glob("*.toml"))
    res["one_after_another"] = one_after_another(scenarios, folder / "by-hand", timeout)
    for j in jobs:
        if j != default["jobs"]:  # the default is measured already
            res["sweeps"][str(j)] = sweep(spec, folder / f"sweep-jobs{j}", j, timeout)
    base = res["one_after_another"]["wall_s"]
    for r in res["sweeps"].values():
        r["vs_one_after_another"] = r["wall_s"] / base
    res["overhead_per_run_s"] = next((r["overhead_per_run_s"] for r in res["sweeps"].values()
                                      if r["overhead_per_run_s"] is not None), None)
    return res
