"""The in-process reference: every agent and the world in one loop, calling the same pure
functions the processes call, with the same stepping. The distributed lockstep run must
reproduce its trajectories (tests/world/test_equivalence.py)."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from agents.controller import build_model, command_sensed
from world.faults import FaultSchedule, sensed
from world.kinematics import euler_step, sense


class Trajectories(NamedTuple):
    t: np.ndarray  # (K+1,)
    s: np.ndarray  # (K+1, n, m), rows by agent id
    ids: tuple[int, ...]


def neighbour_rows(scenario) -> list[np.ndarray]:
    """For each agent row, the rows of its out-neighbours N_i (sorted by id)."""
    return [np.array([scenario.index(j) for j in scenario.out_neighbours(i)], dtype=int) for i in scenario.ids]


def run_reference(scenario, steps: int | None = None, faults=None) -> Trajectories:
    """Run the scenario for `steps` steps (default: all) in this process.

    `faults` (default: the scenario's) apply as in the world: a sensing cut sets A_ij = 0,
    and an agent inside a `kill` window stands still (v = 0). Comm faults change nothing
    here (no agent-to-agent messages in a step). A killed agent that restarts is taken to
    rejoin at once when its window ends; a real restart rejoins later.
    """
    sc = scenario
    K = sc.run.steps if steps is None else steps
    schedule = FaultSchedule(sc.faults if faults is None else faults, sc.run.dt, sc.ids)
    offsets = {a.id: np.array(a.offset, float) for a in sc.agents}
    models = [build_model(sc, i, offsets) for i in sc.ids]
    rows = neighbour_rows(sc)
    s = sc.start
    out = np.empty((K + 1,) + s.shape)
    out[0] = s
    v = np.empty_like(s)
    for k in range(K):
        t = k * sc.run.dt
        cut, killed = schedule.sensing_cut(k), schedule.killed(k)
        for r, model in enumerate(models):
            i = sc.ids[r]
            if i in killed:
                v[r] = 0.0
                continue
            keep = sensed(i, model.neighbours, cut)
            nrows = rows[r] if len(keep) == len(model.neighbours) else np.array([sc.index(j) for j in keep], dtype=int)
            seen = sense(s, r, nrows, sc.control.d)
            v[r] = command_sensed(model, t, keep, seen.rel_neighbours, seen.rel_proximity, seen.rel_obstacles).v
        s = euler_step(s, v, sc.run.dt)
        out[k + 1] = s
    return Trajectories(np.arange(K + 1) * sc.run.dt, out, sc.ids)
