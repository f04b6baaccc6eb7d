"""`formation laws`: the installed control laws; `formation laws check NAME [--scenario FILE]`:
the conformance check a law's author runs (docs/laws.md).

The pure checks (`pure_checks`) call the law through `core.controller.command`, the code an
agent runs, on random percepts; `run_check` then runs a short distributed swarm with it and
compares it with the in-process reference (`core.reference`), as tests/swarm does.
"""

from __future__ import annotations

import io
import tempfile
from collections.abc import Mapping
from pathlib import Path
from typing import NamedTuple

import numpy as np

from formation_swarm.core.controller import AgentParams, LawFailure, Percept, build_model, command
from formation_swarm.rundir.summary import SUMMARY_FILE, Status, read_summary
from formation_swarm.scenario import ScenarioError, loads, registry as laws
from formation_swarm.scenario.files import tables_to_toml, to_tables

TOLERANCE = 1e-9  # m: the distributed run against the reference, as the swarm tests allow
CHECK_STEPS = 100  # steps of the distributed run at most
SEED = 26

# The standard scenario of the check: Fig. 4's five agents and graphs, 1 s at dt = 0.01.
STANDARD = """
[scenario]
name = "law-check"
dim = 2
dt = 0.01
duration = 1.0

[control]
law = "eq7"
alpha = 1.0
beta = 3.0

[leader]
id = 1
trajectory = "sine"
velocity = [1.0, 0.0]
amplitude = [0.0, 1.0]
omega = 1.0

[[agent]]
id = 1
start = [0.0, 0.0]
offset = [0.0, 0.0]

[[agent]]
id = 2
start = [0.6, -0.45]
offset = [-1.0, 1.0]

[[agent]]
id = 3
start = [1.3, 1.2]
offset = [1.0, 1.0]

[[agent]]
id = 4
start = [-0.6, 0.45]
offset = [1.0, -1.0]

[[agent]]
id = 5
start = [-1.2, -1.3]
offset = [-1.0, -1.0]

[graph]
sensing = [[2, 1], [3, 1], [4, 1], [5, 1], [2, 3], [4, 5]]
communication = [[1, 2], [2, 3], [3, 4], [4, 5]]
"""


class Result(NamedTuple):
    what: str
    ok: bool
    detail: str = ""


# --- formation laws -------------------------------------------------------------------


def listing() -> list[tuple[str, str, str, str]]:
    """(name, distribution, version, first docstring line) of every installed law; a law
    that cannot be loaded says why in the last column."""
    rows = []
    for name, eps in laws.installed().items():
        try:
            law = laws.get(name)
            rows.append((name, law.dist, law.version, law.summary))
        except ScenarioError as exc:
            dist = getattr(eps[0], "dist", None)
            rows.append((name, dist.metadata["Name"] if dist else "", dist.version if dist else "",
                         f"(cannot be used: {str(exc).partition(': ')[2]})"))
    return rows


def print_listing(out) -> int:
    rows = listing()
    if not rows:
        out.write(f"no laws installed (entry-point group {laws.GROUP})\n")
        return 0
    head = ("law", "distribution", "version", "what it is")
    widths = [max(len(r[k]) for r in [head, *rows]) for k in range(3)]
    for r in [head, *rows]:
        out.write("  ".join(r[k].ljust(widths[k]) for k in range(3)) + "  " + r[3] + "\n")
    return 0


# --- the pure checks --------------------------------------------------------------------


def _params_for(law: laws.Law, dim: int, rng: np.random.Generator, k: int, params: Mapping) -> tuple:
    """An AgentParams of a follower with k neighbours, its model, and a random percept."""
    offsets = {j: rng.uniform(-2, 2, dim) for j in range(3, 3 + k)}
    p = AgentParams(id=2, law=law.fn, law_params=laws.law_view(params), law_name=law.name, d=0.5, dt=0.01,
                    offset=rng.uniform(-2, 2, dim), neighbours=tuple(offsets), senses_me=(), comm=(), rounds=1,
                    retry_steps=1)
    near = rng.uniform(-0.5, 0.5, (int(rng.integers(0, 4)), dim))
    x = Percept(int(rng.integers(0, 1000)), float(rng.uniform(0, 10)), tuple(offsets),
                rng.uniform(-3, 3, (k, dim)), near, rng.uniform(-0.5, 0.5, (int(rng.integers(0, 2)), dim)),
                np.zeros((0, dim)), np.zeros(0), np.zeros((0, dim)), np.zeros((0, 8)))
    return p, build_model(p, offsets), x


def _copy(x: Percept) -> Percept:
    return Percept(*(v.copy() if isinstance(v, np.ndarray) else v for v in x))


def pure_checks(law: laws.Law, params: dict[int, Mapping], samples: int = 20) -> list[Result]:
    """Finite (dim,) velocities for random percepts in 2D and 3D with no neighbour, one and
    many; the same (x, c) twice gives the same v, and leaves x as it was; validate accepts
    `params` ({dim: the law's c.params}) and refuses, naming a key, what the law cannot take."""
    rng = np.random.default_rng(SEED)
    out = []
    for dim in (2, 3):
        try:
            laws.check_params(law, params[dim], dim)
        except ScenarioError as exc:
            out.append(Result(f"validate accepts the check's parameters ({dim}D)", False, str(exc)))
            continue
        for k, label in ((0, "no neighbour"), (1, "one neighbour"), (5, "many neighbours")):
            what = f"finite ({dim},) velocity, {dim}D, {label}"
            bad = deterministic = None
            for _ in range(samples):
                p, model, x = _params_for(law, dim, rng, k, params[dim])
                v_est = rng.uniform(-1, 1, dim)
                before = _copy(x)
                try:
                    a = command(model, x, v_est.copy(), None)
                    b = command(model, _copy(before), v_est.copy(), None)
                except LawFailure as exc:
                    bad = str(exc)
                    break
                if not all(np.array_equal(u, w) for u, w in zip(x, before) if isinstance(u, np.ndarray)):
                    deterministic = "the law changed its percept x in place"
                elif not np.array_equal(a.v, b.v):
                    deterministic = f"the same (x, c) gave {a.v.tolist()} and then {b.v.tolist()}"
            out.append(Result(what, bad is None, bad or ""))
            if bad is None:
                out.append(Result(f"deterministic and pure, {dim}D, {label}", deterministic is None,
                                  deterministic or ""))
    out += _validate_checks(law, params[2], rng)
    return out


def _validate_checks(law: laws.Law, params: Mapping, rng) -> list[Result]:
    """validate refuses, with ValueError("key: reason"), what makes the law fail: each
    parameter missing, NaN, or of the other kind (a number for an array and back)."""
    if law.validate is None:
        return [Result("validate(params, dim)", True, "none (optional): any [control.params] reach the law")]
    own = set(law.control_fields)
    trials = []
    for key, value in params.items():
        if key in own:
            continue  # a built-in's [control] fields are checked by the scenario itself
        trials.append((f"without {key}", {k: v for k, v in params.items() if k != key}))
        trials.append((f"{key} = nan", {**params, key: float("nan") if isinstance(value, float)
                                         else (float("nan"),) * len(value)}))
        trials.append((f"{key} of the other kind", {**params, key: (1.0, 2.0, 3.0, 4.0)
                                                    if isinstance(value, float) else 1.0}))
    problems = []
    for label, trial in trials:
        try:
            law.validate(laws.law_view(trial), 2)
        except ValueError as exc:
            key, sep, _ = str(exc).partition(":")
            if not (sep and key.strip().isidentifier()):
                problems.append(f"{label}: its message {str(exc)!r} does not begin with 'key:'")
            continue
        except Exception as exc:
            problems.append(f"{label}: raised {type(exc).__name__}, not ValueError")
            continue
        # Accepted: then the law must cope with it.
        p, model, x = _params_for(law, 2, rng, 2, trial)
        try:
            command(model, x, np.zeros(2), None)
        except LawFailure as exc:
            problems.append(f"{label}: accepted, and then {exc}")
    return [Result(f"validate refuses what the law cannot take ({len(trials)} trials)", not problems,
                   "; ".join(problems))]


# --- the whole check ---------------------------------------------------------------------


def check_scenario(name: str, scenario: Path | None):
    """The scenario of the check: the given one (or the standard one) with law NAME, and at
    most CHECK_STEPS steps. The law's `example_params` fill [control.params] when no
    scenario is given."""
    text = scenario.read_text() if scenario is not None else STANDARD
    sc = loads(text, str(scenario or "the standard scenario"))
    tables = to_tables(sc)
    control = tables["control"]
    if control["law"] != name:
        control["law"] = name
        if scenario is None:
            control.pop("params", None)
            example = getattr(laws.get(name).fn, "example_params", None)
            if example:
                control["params"] = dict(example)
    run = tables["scenario"]
    run["duration"] = min(run["duration"], CHECK_STEPS * run["dt"])
    tables["fault"] = [f for f in tables["fault"] if f.get("at", 0.0) < run["duration"]]
    return loads(tables_to_toml(tables), str(scenario or "the standard scenario"))


def distributed_check(sc) -> Result:
    """A lockstep swarm of `sc` (its processes, the bus) against the in-process reference."""
    from formation_swarm.core.reference import run_reference
    from formation_swarm.launcher.run import LaunchOptions, launch
    from formation_swarm.recording.read import read_trajectories

    what = f"a distributed run of {sc.source} ({sc.run.steps} steps) equals the reference to {TOLERANCE:g}"
    with tempfile.TemporaryDirectory(prefix="formation-law-check-") as tmp:
        run_dir = Path(tmp) / "run"
        log = io.StringIO()
        code = launch(sc, run_dir, LaunchOptions(stream=log))
        summary = read_summary(run_dir) if (run_dir / SUMMARY_FILE).exists() else {}
        failures = (summary.get("faults") or {}).get("law_failures") or {}
        if failures:
            return Result(what, False, "; ".join(f"agent {i}: {r}" for i, r in failures.items()))
        if summary.get("status") not in {s for s in Status if s.ran_to_the_end}:
            return Result(what, False, f"the run ended {summary.get('status', 'without a summary')} (exit {code}): "
                                       f"{summary.get('failure') or log.getvalue().strip().splitlines()[-1:]}")
        got = read_trajectories(run_dir)
    ref = run_reference(sc)
    if got.s.shape != ref.s.shape:
        return Result(what, False, f"the run recorded {got.s.shape[0]} states, the reference {ref.s.shape[0]}")
    gap = float(np.abs(got.s - ref.s).max())
    return Result(what, gap <= TOLERANCE, f"largest difference {gap:.3g} m")


def run_check(name: str, scenario: Path | None, out) -> int:
    """Every check, one line each; 0 when all hold, 1 otherwise (naming what failed)."""
    law = laws.get(name)  # ScenarioError (exit 2): no such law
    out.write(f"law {law.name} from {law.dist or '?'} {law.version}: {law.summary}\n")
    sc = check_scenario(name, scenario)
    params = sc.control.law_params  # for 2D and 3D alike: a scenario has one dim
    results = pure_checks(law, {2: params, 3: params})
    failed = [r for r in results if not r.ok]
    if failed:
        results.append(Result("distributed run", False, "not run: the checks above failed"))
    else:
        results.append(distributed_check(sc))
    for r in results:
        out.write(f"  {'ok  ' if r.ok else 'FAIL'}  {r.what}" + (f": {r.detail}" if r.detail else "") + "\n")
    failed = [r.what for r in results if not r.ok]
    if failed:
        out.write(f"{len(failed)} of {len(results)} checks failed: {'; '.join(failed)}\n")
        return 1
    out.write(f"all {len(results)} checks hold\n")
    return 0


__all__ = ["Result", "check_scenario", "distributed_check", "listing", "print_listing", "pure_checks", "run_check"]
