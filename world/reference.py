"""The in-process reference: every agent and the world in one loop, calling the same pure
functions the processes call, with the same stepping. The distributed lockstep run must
reproduce its trajectories (tests/world/test_equivalence.py)."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from agents.controller import build_model, command
from world.kinematics import euler_step, sense


class Trajectories(NamedTuple):
    t: np.ndarray  # (K+1,)
    s: np.ndarray  # (K+1, n, m), rows by agent id
    ids: tuple[int, ...]


def neighbour_rows(scenario) -> list[np.ndarray]:
    """For each agent row, the rows of its out-neighbours N_i (sorted by id)."""
    return [np.array([scenario.index(j) for j in scenario.out_neighbours(i)], dtype=int) for i in scenario.ids]


def run_reference(scenario, steps: int | None = None) -> Trajectories:
    """Run the scenario for `steps` steps (default: all) in this process."""
    sc = scenario
    K = sc.run.steps if steps is None else steps
    offsets = {a.id: np.array(a.offset, float) for a in sc.agents}
    models = [build_model(sc, i, offsets) for i in sc.ids]
    rows = neighbour_rows(sc)
    s = sc.start
    out = np.empty((K + 1,) + s.shape)
    out[0] = s
    v = np.empty_like(s)
    for k in range(K):
        t = k * sc.run.dt
        for r, model in enumerate(models):
            seen = sense(s, r, rows[r], sc.control.d)
            v[r] = command(model, t, seen.rel_neighbours, seen.rel_proximity, seen.rel_obstacles).v
        s = euler_step(s, v, sc.run.dt)
        out[k + 1] = s
    return Trajectories(np.arange(K + 1) * sc.run.dt, out, sc.ids)
