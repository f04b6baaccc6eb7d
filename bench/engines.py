"""The in-process engine and the falsifier (issue 38), measured in one benchmark run:

- runs per hour of `formation sweep --engine inprocess` against `formation sweep` (swarms)
  on the same spec, for paper-fig4 and paper-fig6 whole (goal: at least 8 times more);
- the falsifier's runs to its first violation (CMA-ES) against uniform sampling on the
  same budget, median over seeds: `formation falsify` of Fig. 3's law (6) with agent 2's
  start searched within ±0.5 m (a search that found nothing counts as budget + 1).

The experiments package is started as a process (`formation sweep`, `formation falsify`),
never imported: it is a layer above this one."""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

import numpy as np

from bench.sweep import ROOT, _timed

SCENARIOS = ("paper-fig4", "paper-fig6")
RUNS = 4  # repeats of each scenario, per engine
RATE_GOAL = 8.0  # in-process runs per hour over the swarm's
SEEDS = (1, 2, 3, 4, 5)
BUDGET = 20  # runs per method and seed
FALSIFY_DURATION = 0.3  # s of Fig. 3: the collision is near t = 0.1 s

FALSIFY_SPEC = """[falsify]
scenario = {scenario}
budget = {budget}
seed = {seed}

[[axis]]
field = "agent[1].start[0]"
uniform = [0.1, 1.1]

[[axis]]
field = "agent[1].start[1]"
uniform = [-0.95, 0.05]
"""


def _spec(folder: Path, name: str, runs: int) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    spec = folder / f"{name}.toml"
    spec.write_text(f'[sweep]\nscenario = {json.dumps(str(ROOT / "scenarios" / f"{name}.toml"))}\nrepeats = {runs}\n')
    return spec


def rate(folder: Path, name: str, runs: int = RUNS, timeout: float = 1800.0) -> dict:
    """Runs per hour of each engine on `runs` repeats of `name` (each engine's default --jobs)."""
    spec = _spec(folder, name, runs)
    out: dict = {"scenario": name, "runs": runs}
    for engine in ("inprocess", "swarm"):
        wall, done = _timed(["sweep", str(spec), "--out", str(folder / f"{name}-{engine}"), "--fresh",
                             "--engine", engine], timeout)
        if done.returncode != 0:
            raise RuntimeError(f"formation sweep --engine {engine} exited with {done.returncode}: {done.stderr[-1500:]}")
        rec = json.loads((folder / f"{name}-{engine}" / "sweep.json").read_text())
        out[engine] = {"wall_s": wall, "jobs": rec["jobs"], "runs_per_hour": runs / wall * 3600}
    out["ratio"] = out["inprocess"]["runs_per_hour"] / out["swarm"]["runs_per_hour"]
    return out


def falsifier(folder: Path, seeds: tuple[int, ...] = SEEDS, budget: int = BUDGET, timeout: float = 1800.0) -> dict:
    """Runs to the first violation, CMA-ES and uniform, per seed; medians and their ratio."""
    folder.mkdir(parents=True, exist_ok=True)
    lines = (ROOT / "scenarios" / "paper-fig3.toml").read_text().splitlines()
    k = next(k for k, line in enumerate(lines) if line.split("=")[0].strip() == "duration")
    lines[k] = f"duration = {FALSIFY_DURATION!r}"
    scenario = folder / "fig3.toml"
    scenario.write_text("\n".join(lines) + "\n")
    per: dict = {"cma": [], "uniform": []}
    walls = []
    for seed in seeds:
        spec = folder / f"seed{seed}.toml"
        spec.write_text(FALSIFY_SPEC.format(scenario=json.dumps(str(scenario)), budget=budget, seed=seed))
        t0 = time.perf_counter()
        _, done = _timed(["falsify", str(spec), "--out", str(folder / f"seed{seed}"), "--fresh", "--worst", "1"],
                         timeout)
        walls.append(time.perf_counter() - t0)
        if done.returncode != 0:
            raise RuntimeError(f"formation falsify exited with {done.returncode}: {done.stderr[-1500:]}")
        rec = json.loads((folder / f"seed{seed}" / "falsify.json").read_text())
        for m in per:
            fv = rec["methods"][m]["first_violation"]
            per[m].append(budget + 1 if fv is None else fv)
    med = {m: float(np.median(v)) for m, v in per.items()}
    return {"scenario": "paper-fig3", "duration": FALSIFY_DURATION, "budget": budget, "seeds": list(seeds),
            "first_violation": per, "median": med, "uniform_over_cma": med["uniform"] / med["cma"],
            "wall_s": walls, "cores": os.cpu_count()}
