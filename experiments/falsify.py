"""`formation falsify SPEC --out DIR`: search a scenario's fields for the run that breaks a
requirement (docs/experiments.md, "Falsification"), as S-TaLiRo, Breach and PSY-TaLiRo do
for cyber-physical systems: an STL requirement over the run's signals, its robustness the
objective (experiments/requirement.py), an optimiser over the fields (CMA-ES from `cma`),
each evaluation a run of the in-process engine (experiments/inprocess.py), and uniform
random sampling on the same budget as the baseline.

```toml
[falsify]
scenario = "base.toml"      # relative to the spec file
budget = 60                 # runs per method (the optimiser's, the baseline's)
seed = 1                    # of the optimiser and the baseline
requirement = "always (min_distance >= 0.03)"   # optional: the default is the safety requirement
optimizer = "cma"           # optional: "cma" (default) or "uniform" (the baseline alone)

[[axis]]
field = "agent[1].start[0]" # a dotted path, as a sweep's axis; may name one coordinate
uniform = [-0.5, 0.5]       # searched within [lo, hi]
```

The folder:

    DIR/falsify.json          the spec's hash, each method's first violation and best robustness, the worst runs
    DIR/evaluations.csv       every evaluation: method, its field values, robustness, the summary's columns
    DIR/runs/<method>-<n>/    each evaluation's run folder (`formation report`, `export`, `view`)
    DIR/worst/<k>/scenario.toml   the K worst, each runnable as it is with `formation run`
    DIR/worst/<k>/conditions.json which of the paper's conditions the run breaks
    DIR/report.png            robustness against evaluations; the worst run's paths and distances
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import sys
import time
import tomllib
from concurrent.futures import as_completed
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from formation_swarm.experiments import inprocess
from formation_swarm.experiments.requirement import (
    Requirement,
    RequirementError,
    default_requirement,
    signals_of_folder,
)
from formation_swarm.experiments.results import METRIC_COLUMNS, row as result_row, write_csv
from formation_swarm.experiments.spec import Axis, PlannedRun, Spec, SpecError, _base, _check, _keys, _with, parse_path
from formation_swarm.rundir.summary import read_summary
from formation_swarm.rundir.verdict import entered_band
from formation_swarm.scenario import ScenarioError, loads
from formation_swarm.scenario.files import tables_to_toml

OPTIMIZERS = ("cma", "uniform")
DEFAULT_OPTIMIZER = "cma"
DEFAULT_WORST = 3  # K: the worst runs written to DIR/worst/
CMA_SIGMA0 = 0.3  # CMA-ES's initial step, in the unit box of the axes
CONFIRM_TOLERANCE = 1e-9  # --confirm: a swarm's robustness within this of the in-process one agrees
FILE = "falsify.json"
OUR_NAMES = (FILE, "evaluations.csv", "runs", "worst", "report.png")


@dataclass(frozen=True)
class FalsifySpec:
    path: Path
    scenario_path: Path
    scenario_text: str
    text: str
    budget: int
    seed: int
    requirement: str | None
    optimizer: str
    axes: tuple[Axis, ...]

    @property
    def sha256(self) -> str:
        return hashlib.sha256(self.text.encode()).hexdigest()

    def as_sweep(self) -> Spec:
        """The same scenario and axes as a sweep's spec, for its expansion helpers."""
        return Spec(path=self.path, scenario_path=self.scenario_path, repeats=1, axes=self.axes, jitter_start=0.0,
                    samples=self.budget, text=self.text, scenario_text=self.scenario_text)


def _int(t: dict, key: str, low: int, default=None) -> int:
    v = t.get(key, default)
    if isinstance(v, bool) or not isinstance(v, int) or v < low:
        raise SpecError(f"falsify.{key}: expected an integer >= {low}, got {v!r}")
    return v


def load_falsify(path: str | Path) -> FalsifySpec:
    """Read and check a falsifier spec; SpecError in one line naming the file and the field."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise SpecError(f"{path}: cannot read: {exc.strerror}") from None
    try:
        spec = _parse(path, text)
        _check_spec(spec)
        return spec
    except SpecError as exc:
        msg = str(exc)
        raise SpecError(msg if msg.startswith(f"{path}: ") else f"{path}: {msg}") from None


def _parse(path: Path, text: str) -> FalsifySpec:
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise SpecError(f"TOML syntax error: {exc}") from None
    _keys(raw, "<top>", {"falsify", "axis"}, set())
    f = _keys(raw["falsify"], "falsify", {"scenario", "budget", "seed"}, {"requirement", "optimizer"})
    if not isinstance(f["scenario"], str):
        raise SpecError(f"falsify.scenario: expected a path, got {f['scenario']!r}")
    budget, seed = _int(f, "budget", 1), _int(f, "seed", 0)
    requirement = f.get("requirement")
    if requirement is not None and (not isinstance(requirement, str) or not requirement.strip()):
        raise SpecError(f"falsify.requirement: expected an STL formula, got {requirement!r}")
    optimizer = f.get("optimizer", DEFAULT_OPTIMIZER)
    if optimizer not in OPTIMIZERS:
        raise SpecError(f"falsify.optimizer: expected one of {', '.join(OPTIMIZERS)}, got {optimizer!r}")
    if not isinstance(raw["axis"], list) or not raw["axis"]:
        raise SpecError("axis: give the fields to search as [[axis]] tables")
    axes = []
    for k, t in enumerate(raw["axis"]):
        where = f"axis[{k}]"
        _keys(t, where, {"field", "uniform"}, set())
        where = f"axis {t['field']}" if isinstance(t["field"], str) else where
        p = parse_path(t["field"], where)
        u = t["uniform"]
        if not (isinstance(u, list) and len(u) == 2 and all(isinstance(x, (int, float)) and not isinstance(x, bool)
                                                            for x in u) and u[0] < u[1]):
            raise SpecError(f"{where}: uniform: expected [lo, hi] with lo < hi, got {u!r}")
        if any(a.field == t["field"] for a in axes):
            raise SpecError(f"{where}: given twice")
        axes.append(Axis(t["field"], p, uniform=(float(u[0]), float(u[1]))))
    scenario_path = Path(f["scenario"]) if Path(f["scenario"]).is_absolute() else (path.parent / f["scenario"]).resolve()
    try:
        scenario_text = scenario_path.read_text(encoding="utf-8")
    except OSError as exc:
        raise SpecError(f"falsify.scenario: {scenario_path}: cannot read: {exc.strerror}") from None
    return FalsifySpec(path, scenario_path, scenario_text, text, budget, seed, requirement, optimizer, tuple(axes))


def _check_spec(spec: FalsifySpec) -> None:
    """Each axis's ends make a valid scenario the in-process engine reproduces; the
    requirement parses."""
    sweep = spec.as_sweep()
    base = _base(sweep)
    for ax in spec.axes:
        for v in ax.uniform or ():
            _check(_with(base, sweep, (ax,), (v,)), sweep, f"axis {ax.field} = {json.dumps(v)}")
    sc = loads(tables_to_toml(base), str(spec.scenario_path))
    why = inprocess.refusal(sc)
    if why is not None:
        raise SpecError(f"falsify.scenario: {why}")
    try:
        Requirement(spec.requirement or default_requirement(sc), sc.run.dt)
    except RequirementError as exc:
        raise SpecError(f"falsify.requirement: {exc}") from None


# --- the paper's conditions of a run -------------------------------------------------


def conditions(sc, summary: dict) -> dict:
    """Which of the paper's conditions a run broke: each `holds` true, false, or None where
    it does not apply; `verdict` tells a counterexample to the safety claim (every
    condition held) from a run outside its assumptions."""
    a = summary.get("assumptions") or {}
    out: dict[str, dict] = {}

    def put(name: str, holds: bool | None, why: str) -> None:
        out[name] = {"holds": holds, "why": why}

    repulsion = sc.control.law == "eq7"
    put("law", repulsion, "eq. (7)-(8): the repulsion the safety claim rests on" if repulsion else
        f"law {sc.control.law!r}: the safety claim is about eq. (7)-(8) (eq. (6) has no repulsion)")
    put("assumption1", not (a.get("assumption1") or {}).get("steps"),
        "every follower had a sensing path to the leader at every step (graph checked at load, cuts while running)"
        if not (a.get("assumption1") or {}).get("steps") else
        f"no sensing path to the leader for agents {a['assumption1']['agents']} during {a['assumption1']['steps']} steps")
    unchecked = [u for u in sc.unchecked if u.startswith("Assumption 2")]
    put("assumption2", None if unchecked else True,
        "; ".join(unchecked) + " (not checked)" if unchecked else
        "the leader's path keeps more than eps from every stationary obstacle (checked at load)")
    a3 = (a.get("assumption3") or {}).get("steps")
    put("assumption3", not a3, "no agent evaded while all it senses evaded (while running; circles checked at load)"
        if not a3 else f"agents {a['assumption3']['agents']} evaded with no one to follow during {a3} steps")
    beta = summary.get("remark2_bound")
    put("theorem1_beta", True if sc.control.beta is not None else None,
        "|f(t)| < beta in every coordinate (checked at load)" if sc.control.beta is not None else "no beta: a plugin law")
    conv = summary.get("convergence_time")
    if beta is None:
        put("remark2", None, "Remark 2 is about eq. (6)-(7)")
    else:
        put("remark2", conv is not None and conv <= beta,
            f"converged at t = {conv:.3g} s within Remark 2's bound {beta:.3g} s" if conv is not None and conv <= beta
            else f"converged {'never' if conv is None else f'at t = {conv:.3g} s'}, Remark 2 bounds it by {beta:.3g} s")
    band = entered_band(summary)
    st = summary.get("stiffness")
    put("stiffness", None if st is None else not band,
        "no Euler step in the overshoot band of eq. (8)" if st is not None and not band else band or
        "no repulsion stiffness check for this law")
    broken = [k for k, v in out.items() if v["holds"] is False]
    return {"conditions": out, "broken": broken,
            "verdict": ("outside the paper's assumptions: " + ", ".join(broken)) if broken else
            "every condition held: a counterexample to the safety claim" if summary.get("status") == "unsafe" else
            "every condition held"}


# --- the search -----------------------------------------------------------------------


@dataclass
class Evaluation:
    method: str
    n: int  # 1-based, in the method's order
    values: tuple[float, ...]
    run: str
    robustness: float | None
    row: dict  # results.csv's metric columns
    error: str | None = None


def _evaluate(text: str, name: str, run_dir: str, formula: str | None) -> tuple[dict, float | None, str | None]:
    """One evaluation in a worker: its summary's row, its robustness (None if it failed)."""
    try:
        sc = loads(text, name)
    except ScenarioError as exc:
        return {}, None, str(exc)
    summary, signals = inprocess.run_with_signals(sc, Path(run_dir))
    if signals is None:
        return summary, None, summary.get("failure")
    req = Requirement(formula or default_requirement(sc), sc.run.dt)
    return summary, req.robustness(signals), None


class Search:
    """The evaluations of one falsification, in DIR."""

    def __init__(self, spec: FalsifySpec, out: Path, jobs: int):
        self.spec, self.out, self.jobs = spec, out, jobs
        self.sweep = spec.as_sweep()
        self.base = _base(self.sweep)
        self.evaluations: list[Evaluation] = []

    def text(self, values: tuple[float, ...], name: str) -> str:
        tables = _with(self.base, self.sweep, self.spec.axes, values)
        comment = f"# {name} of {self.spec.path}: " + ", ".join(f"{a.field} = {v!r}" for a, v in zip(self.spec.axes, values))
        return tables_to_toml(tables, comment)

    def scale(self, unit: np.ndarray) -> tuple[float, ...]:
        return tuple(float(lo + u * (hi - lo)) for u, (lo, hi) in zip(unit, (a.uniform for a in self.spec.axes)))

    def batch(self, ex, method: str, units: list[np.ndarray]) -> list[Evaluation]:
        """Evaluate points of the unit box, in parallel; in the order given."""
        todo = {}
        for u in units:
            n = sum(e.method == method for e in self.evaluations) + len(todo) + 1
            values = self.scale(u)
            name = f"{method}-{n:03d}"
            fut = ex.submit(_evaluate, self.text(values, name), name, str(self.out / "runs" / name),
                            self.spec.requirement)
            todo[fut] = (n, values, name)
        got = {}
        for fut in as_completed(todo):
            n, values, name = todo[fut]
            try:
                summary, rob, err = fut.result()
            except inprocess.NotReproducible as exc:
                summary, rob, err = {}, None, str(exc)
            metrics = {c: v for c, v in result_row(self.sweep, _planned(name), self.out / "runs" / name, None).items()
                       if c in METRIC_COLUMNS} if summary else dict.fromkeys(METRIC_COLUMNS)
            got[n] = Evaluation(method, n, values, name, rob, metrics, err)
        out = [got[n] for n in sorted(got)]
        self.evaluations += out
        return out

    def uniform(self, ex) -> None:
        rng = np.random.default_rng(np.random.SeedSequence(self.spec.seed, spawn_key=(1,)))
        units = [rng.uniform(0.0, 1.0, len(self.spec.axes)) for _ in range(self.spec.budget)]
        for k in range(0, len(units), 4 * self.jobs):
            self.batch(ex, "uniform", units[k:k + 4 * self.jobs])

    def cma(self, ex) -> None:
        """CMA-ES (`cma`) over the unit box. It needs two dimensions at least: one axis gets
        a second coordinate that changes nothing."""
        import cma

        d = len(self.spec.axes)
        dims = max(2, d)
        # From a point drawn with the seed, not the box's centre (the scenario's own values,
        # often): the search has to find what it finds.
        x0 = np.random.default_rng(np.random.SeedSequence(self.spec.seed, spawn_key=(2,))).uniform(0.2, 0.8, dims)
        es = cma.CMAEvolutionStrategy(list(x0), CMA_SIGMA0, {
            "bounds": [0.0, 1.0], "seed": self.spec.seed + 1,  # cma takes seed 0 for "from the clock"
            "verbose": -9, "maxfevals": self.spec.budget})
        done = 0
        while done < self.spec.budget:
            xs = es.ask()
            xs = xs[: self.spec.budget - done]
            evs = self.batch(ex, "cma", [np.asarray(x[:d]) for x in xs])
            done += len(evs)
            worst_seen = max((e.robustness for e in self.evaluations if e.robustness is not None), default=1.0)
            f = [e.robustness if e.robustness is not None else worst_seen + 1.0 for e in evs]
            if len(xs) == es.popsize:
                es.tell(xs, f)


def _planned(name: str) -> PlannedRun:
    return PlannedRun(name=name, point=0, repeat=0, seed=0, values=(), text="")


def first_violation(evs: list[Evaluation]) -> int | None:
    """Runs to the first violation (robustness < 0) of a method, 1-based; None if none."""
    return next((e.n for e in evs if e.robustness is not None and e.robustness < 0), None)


def evaluation_columns(spec: FalsifySpec) -> list[str]:
    return ["evaluation", "method", "run", *(a.field for a in spec.axes), "robustness", "violated", *METRIC_COLUMNS,
            "error"]


def falsify(spec_path: Path, out: Path, jobs: int | None = None, worst: int = DEFAULT_WORST, confirm: bool = False,
            confirm_flags: tuple[str, ...] = (), fresh: bool = False, stream=sys.stderr) -> dict:
    """Run the falsification of `spec_path` into `out`; falsify.json's content."""
    from formation_swarm.experiments.requirement import missing_extra

    why = missing_extra()
    if why is not None:
        raise SpecError(why)
    spec = load_falsify(spec_path)
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise SpecError(f"--out {out}: exists and is not a folder")
    if out.is_dir() and any(out.iterdir()):
        if not (out / FILE).exists():
            raise SpecError(f"--out {out}: holds files and no {FILE}; choose a new or empty folder")
        if not fresh:
            raise SpecError(f"--out {out}: holds a falsification already; give --fresh to replace it, or another --out")
        for name in OUR_NAMES:
            p = out / name
            if p.is_dir():
                shutil.rmtree(p)
            elif p.exists():
                p.unlink()
    (out / "runs").mkdir(parents=True, exist_ok=True)
    jobs = jobs or os.cpu_count() or 1
    search = Search(spec, out, jobs)
    t0 = time.monotonic()
    methods = [spec.optimizer] + (["uniform"] if spec.optimizer != "uniform" else [])
    timing = {}
    with inprocess.pool(jobs) as ex:
        for method in methods:
            t = time.monotonic()
            getattr(search, method)(ex)
            timing[method] = time.monotonic() - t
            evs = [e for e in search.evaluations if e.method == method]
            if stream is not None:
                best = min((e.robustness for e in evs if e.robustness is not None), default=None)
                fv = first_violation(evs)
                stream.write(f"[falsify] {method}: {len(evs)} runs, lowest robustness "
                             + (f"{best:.4g}" if best is not None else "none")
                             + (f", first violation at run {fv}" if fv else ", no violation") + "\n")
    rows = []
    for k, e in enumerate(search.evaluations):
        rows.append({"evaluation": k + 1, "method": e.method, "run": e.run}
                    | {a.field: v for a, v in zip(spec.axes, e.values)}
                    | {"robustness": e.robustness, "violated": None if e.robustness is None else e.robustness < 0}
                    | e.row | {"error": e.error})
    write_csv(out / "evaluations.csv", rows, evaluation_columns(spec))
    ranked = sorted((e for e in search.evaluations if e.robustness is not None), key=lambda e: (e.robustness, e.run))
    worst_list = []
    for k, e in enumerate(ranked[:worst]):
        folder = out / "worst" / str(k)
        folder.mkdir(parents=True, exist_ok=True)
        text = (out / "runs" / e.run / "scenario.toml").read_text()
        (folder / "scenario.toml").write_text(f"# worst {k} of {spec.path}: {e.run}, robustness {e.robustness!r}\n"
                                              + text)
        sc = loads(text, e.run)
        cond = conditions(sc, read_summary(out / "runs" / e.run))
        entry = {"k": k, "run": e.run, "method": e.method, "robustness": e.robustness,
                 "values": dict(zip((a.field for a in spec.axes), e.values))} | cond
        (folder / "conditions.json").write_text(json.dumps(entry, indent=2))
        worst_list.append(entry)
        if stream is not None:
            stream.write(f"[falsify] worst {k}: {e.run} robustness {e.robustness:.4g}; {cond['verdict']}\n")
    record = {"spec": str(spec.path), "spec_sha256": spec.sha256, "scenario": str(spec.scenario_path),
              "requirement": spec.requirement or default_requirement(loads(spec.scenario_text, "base")),
              "budget": spec.budget, "seed": spec.seed, "optimizer": spec.optimizer, "jobs": jobs,
              "seconds": time.monotonic() - t0, "method_seconds": timing,
              "methods": {m: {"runs": sum(e.method == m for e in search.evaluations),
                              "first_violation": first_violation([e for e in search.evaluations if e.method == m]),
                              "lowest_robustness": min((e.robustness for e in search.evaluations
                                                        if e.method == m and e.robustness is not None), default=None)}
                          for m in methods},
              "worst": worst_list}
    if confirm:
        record["confirm"] = confirm_worst(out, worst_list, record["requirement"], confirm_flags, stream)
    (out / FILE).write_text(json.dumps(record, indent=2))
    if search.evaluations:
        from formation_swarm.experiments import falsifyfigure

        falsifyfigure.draw(out / "report.png", spec, search.evaluations, out / "runs" / ranked[0].run if ranked else None)
    return record


def confirm_worst(out: Path, worst: list[dict], formula: str, flags: tuple[str, ...] = (), stream=None) -> list[dict]:
    """`--confirm`: each worst run again as a distributed swarm (`formation run`, lockstep
    unless `flags` say otherwise), its robustness from its recording against the in-process one."""
    from formation_swarm.experiments import run as swarm_run

    res = []
    for w in worst:
        folder = out / "worst" / str(w["k"])
        got = swarm_run(folder / "scenario.toml", out=folder / "swarm", flags=list(flags))
        sc = loads((folder / "swarm" / "scenario.toml").read_text(), w["run"])
        rob = Requirement(formula, sc.run.dt).robustness(signals_of_folder(sc, folder / "swarm"))
        entry = {"k": w["k"], "run": w["run"], "flags": list(flags), "swarm_status": got.status, "swarm_robustness": rob,
                 "inprocess_robustness": w["robustness"], "difference": abs(rob - w["robustness"])}
        entry["agrees"] = entry["difference"] <= CONFIRM_TOLERANCE
        res.append(entry)
        if stream is not None:
            stream.write(f"[confirm] worst {w['k']} as a swarm ({' '.join(flags) or 'lockstep'}): {got.status}, "
                         f"robustness {rob:.6g} (in-process {w['robustness']:.6g}, difference {entry['difference']:.3g})\n")
    return res
