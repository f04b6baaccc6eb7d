"""The in-process reference: every agent and the world in one loop, calling the same pure
functions the processes call, with the same stepping. The distributed lockstep run must
reproduce its trajectories (tests/launcher/test_swarm.py).

Algorithm 1 runs here synchronously: when any agent asks for an agreement at step k,
all agents' proposals go through L_G rounds of max (`agents.agreement.algorithm1`) and
each agent applies its result from step k+1, as the agent processes do.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from agents.agreement import agreement_rounds, algorithm1, passage_proposal, passed_any, retry_steps, should_start
from agents.controller import build_model, command, velocity_estimate
from world.faults import FaultSchedule, sensed
from world.kinematics import euler_step, obstacles_at, passage_rows, sense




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
    passages = passage_rows(sc.passages)
    comm = {i: sc.comm_neighbours(i) for i in sc.ids}
    retry = retry_steps(sc.run.dt)
    agreed = {i: (1.0, 0.0) for i in sc.ids}
    last_instance = -(10**9)
    memory = {i: {} for i in sc.ids}
    evading = {i: False for i in sc.ids}
    muted = {i: frozenset() for i in sc.ids}  # Algorithm 2: who agent i stops following
    v_est = np.zeros_like(sc.start)
    held = [None] * sc.n
    s = sc.start
    out = np.empty((K + 1,) + s.shape)
    out[0] = s
    v = np.empty_like(s)
    for k in range(K):
        t = k * sc.run.dt
        obstacles = obstacles_at(sc.all_obstacles, t)
        cut, killed = schedule.sensing_cut(k), schedule.killed(k)
        proposals = {}
        changed: set[int] = set()
        for r, model in enumerate(models):
            i = sc.ids[r]
            if i in killed:
                v[r] = 0.0
                proposals[i] = agreed[i]  # a dead agent asks for nothing new
                continue
            keep = sensed(i, model.neighbours, cut)
            nrows = rows[r] if len(keep) == len(model.neighbours) else np.array([sc.index(j) for j in keep], dtype=int)
            seen = sense(s, r, nrows, sc.control.d, obstacles, sc.sensing_range, passages)
            terms = command(model, t, seen.rel_neighbours, seen.rel_proximity, seen.rel_obstacles,
                            seen.rel_circles, seen.circle_radii, seen.circle_velocities, v_est[r], held[r], keep)
            v[r] = terms.v
            held[r] = terms.hold
            v_est[r] = velocity_estimate(v_est[r], terms.v, sc.run.dt)
            if terms.omega != evading[i]:
                evading[i] = terms.omega
                for j in sc.in_neighbours(i):  # they stop (or resume) following it from k+1
                    muted[j] = muted[j] | {i} if terms.omega else muted[j] - {i}
                    changed.add(j)
            proposals[i], memory[i] = passage_proposal(seen.passages, model.known_offsets, sc.control.d, memory[i])
        if any(should_start(proposals[i], agreed[i], k - last_instance, retry, passed_any(memory[i])) for i in sc.ids):
            last_instance = k
            # A value that a comm fault cuts never arrives: the round goes on without it.
            ccut = schedule.comm_cut(k)
            heard = {i: tuple(j for j in comm[i] if (i, j) not in ccut and j not in killed) for i in sc.ids}
            result = algorithm1(proposals, heard, agreement_rounds(sc))[-1]
            changed |= {i for i in sc.ids if result[i] != agreed[i]}
            agreed.update(result)
        for i in changed:
            models[sc.index(i)] = build_model(sc, i, offsets, *agreed[i], muted[i])
        s = euler_step(s, v, sc.run.dt)
        out[k + 1] = s
    return Trajectories(np.arange(K + 1) * sc.run.dt, out, sc.ids)
