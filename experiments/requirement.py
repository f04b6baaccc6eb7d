"""A run's signals and a requirement over them in Signal Temporal Logic, evaluated with
robustness semantics by RTAMT (the `falsify` extra): positive when the run meets it, by
how much; negative when it breaks it.

The signals, one sample per step k = 0..K at t = k dt:

    min_distance       m    the smallest distance between two agents (metrics/min_distance)
    obstacle_distance  m    the smallest signed distance of an agent to an obstacle or a
                            passage wall, negative inside (a large number without obstacles)
    formation_error    m    the world's formation error (metrics/formation_error)
    speed              m/s  the largest speed of an agent over the step that led to k
    sigma              1    the smallest scaling σ an agent holds (Algorithm 1; 1 without passages)

The default requirement is the paper's safety claim: always, no two agents closer than
`[control] collision_distance` and no agent inside an obstacle. Time bounds in a formula
are in seconds (`eventually[0:1] (formation_error <= 0.1)`).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from formation_swarm.core import metrics
from formation_swarm.core.kinematics import obstacle_distance_rows

SIGNALS = ("min_distance", "obstacle_distance", "formation_error", "speed", "sigma")
FAR = 1e6  # m: obstacle_distance of a scenario without obstacles (finite, for the STL library)
EXTRA = "falsify"  # the pyproject extra that brings rtamt and cma


class RequirementError(ValueError):
    """A formula the STL library does not accept: one line."""


def missing_extra() -> str | None:
    """Why the falsifier cannot run here (its extra is not installed), or None."""
    for module in ("rtamt", "cma"):
        try:
            __import__(module)
        except ImportError:
            return f"the falsifier needs the {EXTRA} extra ({module} is missing): pip install 'formation-swarm[{EXTRA}]'"
    return None


def default_requirement(sc) -> str:
    """The safety requirement: min distance at least the collision distance, and with
    obstacles never inside one."""
    text = f"min_distance >= {sc.control.collision_distance!r}"
    if sc.all_obstacles:
        text = f"({text}) and (obstacle_distance >= 0.0)"
    return f"always ({text})"


class Requirement:
    """An STL formula over SIGNALS, parsed once (RequirementError if it does not parse)."""

    def __init__(self, formula: str, dt: float):
        import rtamt

        self.formula, self.dt = formula, dt
        spec = rtamt.StlDiscreteTimeSpecification()
        for name in SIGNALS:
            spec.declare_var(name, "float")
        spec.set_sampling_period(dt, "s", 0.1)
        spec.spec = formula
        try:
            spec.parse()
        except Exception as exc:  # rtamt raises its own kinds, and some builtin ones, for a bad formula
            raise RequirementError(f"{formula!r}: {type(exc).__name__}: {str(exc).strip() or 'does not parse'}") \
                from None
        self.spec = spec

    def robustness(self, signals: dict[str, np.ndarray]) -> float:
        """The formula's robustness at t = 0 over the run's signals."""
        n = len(signals["min_distance"])
        data = {"time": [k * self.dt for k in range(n)]}
        for name in SIGNALS:
            data[name] = [float(x) for x in signals[name]]
        value = self.spec.evaluate(data)[0][1]
        return float(value) if math.isfinite(value) else float(np.sign(value)) * FAR


def signals(sc, s: np.ndarray, errors: np.ndarray, sigma: np.ndarray | None) -> dict[str, np.ndarray]:
    """SIGNALS of a run from its positions s (K+1, n, m), the world's formation error per
    step (K+1,) and the smallest σ per step (K+1,) (None: 1 throughout)."""
    t = np.arange(len(s)) * sc.run.dt
    md = metrics.min_distances(s)[0]
    if sc.all_obstacles:
        od = obstacle_distance_rows(s, sc.all_obstacles, t).reshape(len(s), -1).min(axis=1)
    else:
        od = np.full(len(s), FAR)
    step = np.sqrt(((s[1:] - s[:-1]) ** 2).sum(axis=2)).max(axis=1) / sc.run.dt
    return {"min_distance": md, "obstacle_distance": od, "formation_error": np.asarray(errors, float),
            "speed": np.concatenate([[0.0], step]), "sigma": np.ones(len(s)) if sigma is None else np.asarray(sigma)}


def signals_of_folder(sc, run_dir: Path) -> dict[str, np.ndarray]:
    """SIGNALS of a finished run folder of either engine, from its recording."""
    from formation_swarm.recording.read import read_run_series

    tr, series = read_run_series(run_dir, ("metrics",))
    s = np.asarray(tr.s)
    steps, err = series["/metrics/formation_error"]
    errors = np.full(len(s), np.nan)
    errors[steps] = err[:, 0]
    sigma = None
    per_agent = [v for e, v in series.items() if e.startswith("/metrics/sigma/")]
    if per_agent:
        sigma = np.ones(len(s))
        for k, v in per_agent:
            held = np.ones(len(s))
            held[k] = v[:, 0]
            sigma = np.minimum(sigma, held)
    return signals(sc, s, errors, sigma)
