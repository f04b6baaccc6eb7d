"""The in-process reference: every agent and the world in one loop, each agent changed only
by `core.step`, as in the agent processes, with messages delivered at once. The
distributed lockstep run must reproduce its trajectories (tests/swarm/test_swarm.py): the
bus, the timing, lockstep and the faults' plumbing change nothing.

Delivery is synchronous: when any agent asks for an agreement at step k, all agents'
proposals go through the instance's rounds of max (`agreement.algorithm1`), and each
agent applies the result from step k+1; an agent whose Ω_i changes at step k is muted
(or followed again) by the agents that sense it from step k+1. The agent processes do
the same by messages, holding their command until the others have answered.

`scenario` is any object with the interface of `scenario.Scenario`.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from formation_swarm.core import noise, step as agent_step
from formation_swarm.core.agreement import algorithm1
from formation_swarm.core.faultschedule import FaultSchedule, sensed
from formation_swarm.core.kinematics import (
    NeighbourIndex,
    clip_speed,
    euler_step,
    gather,
    neighbour_index,
    obstacles_at,
    passage_rows,
    sense_around,
)


class Trajectories(NamedTuple):
    t: np.ndarray  # (K+1,)
    s: np.ndarray  # (K+1, n, m), rows by agent id
    ids: tuple[int, ...]
    law_failures: dict | None = None  # agent -> why its law failed (it stood still from then on)
    agreed: np.ndarray | None = None  # (K+1, n, 2): the (σ, θ) each agent applied at each step


def run_reference(scenario, steps: int | None = None, faults=None, observe=None) -> Trajectories:
    """Run the scenario for `steps` steps (default: all) in this process.

    `faults` (default: the scenario's) apply as in the world: a sensing cut sets A_ij = 0,
    an agent inside a `kill` window stands still (v = 0), and an Algorithm 1 value that a
    comm cut or a kill stops never arrives (the round goes on without it). Loss and delay
    change nothing here. A killed agent that restarts is taken to rejoin at once, with its
    old state, when its window ends; a real restart rejoins later, with a fresh one.
    `[control] max_speed` clips each agent's velocity as the world does (`clip_speed`).
    `[sensing] noise` is added to each agent's percept as the world adds it
    (`core.noise.perturb`, the generator of (seed, agent, step)).
    An agent whose law fails (`core.step.LawFailure`) stands still from that step on, as
    the world stops it, and takes part in no agreement; the reasons are in `law_failures`.
    `observe(k, v, states)`, if given, sees each step's commanded velocities (before the
    speed limit) and the agents' states as their commands report them (before an agreement
    of step k applies): what the world records (experiments/inprocess.py).
    """
    sc = scenario
    K = sc.run.steps if steps is None else steps
    schedule = FaultSchedule(sc.faults if faults is None else faults, sc.run.dt, sc.ids)
    offsets = {a.id: np.array(a.offset, float) for a in sc.agents}
    params = [sc.agent_params(i) for i in sc.ids]
    states = [agent_step.initial_state(p, offsets) for p in params]
    passages = passage_rows(sc.passages)
    levels, seed = sc.sensing_noise, sc.run.seed
    noisy = noise.is_on(levels)
    s = sc.start
    out = np.empty((K + 1,) + s.shape)
    out[0] = s
    agreed = np.empty((K + 1, len(states), 2))
    agreed[0] = [st.agreed for st in states]
    v = np.empty_like(s)
    failed: dict[int, str] = {}
    indexes: dict[frozenset, tuple[list[tuple[int, ...]], NeighbourIndex]] = {}

    def sensed_index(cut) -> tuple[list[tuple[int, ...]], NeighbourIndex]:
        """Each agent's sensed neighbours under the sensing cut `cut`, and their rows as the
        world gathers them (`kinematics.gather`: bit-identical to one `sense` per agent)."""
        key = frozenset(cut)
        if key not in indexes:
            keeps = [sensed(p.id, p.neighbours, cut) for p in params]
            rows = [sc.neighbour_rows[r] if len(keeps[r]) == len(p.neighbours) else np.array(
                [sc.index(j) for j in keeps[r]], dtype=int) for r, p in enumerate(params)]
            indexes[key] = (keeps, neighbour_index(rows))
        return indexes[key]

    for k in range(K):
        t = k * sc.run.dt
        obstacles = obstacles_at(sc.all_obstacles, t)
        cut, killed = schedule.sensing_cut(k), schedule.killed(k)
        if failed:
            killed = killed | set(failed)
        proposals, margins, evasions, start = {}, {}, [], False
        around = sense_around(s, obstacles, sc.sensing_range, passages)  # all agents at once, as the world senses
        keeps, index = sensed_index(cut)
        g = gather(s, index, sc.control.d)  # its neighbours and the agents within d, every agent at once
        for r, p in enumerate(params):
            if p.id in killed:
                v[r] = 0.0
                proposals[p.id] = states[r].agreed  # a dead agent asks for nothing new
                continue
            keep = keeps[r]
            rel_neighbours = g.rel_neighbours[g.ends[r]:g.ends[r + 1]]
            rel_proximity = g.rel_near[g.near_ends[r]:g.near_ends[r + 1]]
            around_r = around[r]
            if noisy:
                rel_neighbours, rel_proximity, around_r = noise.perturb(levels, seed, p.id, k, rel_neighbours,
                                                                        rel_proximity, around_r)
            try:
                states[r], o = agent_step.step(p, states[r], agent_step.Percept(
                    k, t, keep, rel_neighbours, rel_proximity, *around_r))
            except agent_step.LawFailure as exc:
                failed[p.id] = str(exc)
                v[r] = 0.0
                proposals[p.id] = states[r].agreed
                continue
            v[r] = o.terms.v
            proposals[p.id], margins[p.id] = o.proposal, o.margin
            start |= o.start_agreement
            if o.evasion is not None:
                evasions.append((p.id, o.evasion))
        for i, evading in evasions:  # the agents that sense i stop (or resume) following it from k+1
            for j in sc.in_neighbours(i):
                r = sc.index(j)
                states[r] = agent_step.follow(params[r], states[r], i, evading)
        if observe is not None:
            observe(k, v, states)
        if start:
            ccut = schedule.comm_cut(k)
            gone = killed | set(failed)
            heard = {p.id: tuple(j for j in p.comm if (p.id, j) not in ccut and j not in gone) for p in params}
            result = algorithm1(proposals, heard, sc.agreement_rounds, sc.agreement.tolerate, margins)[-1]
            for r, p in enumerate(params):
                states[r] = agent_step.agree(p, agent_step.joined(states[r], k), result[p.id])
        agreed[k + 1] = [st.agreed for st in states]
        s = euler_step(s, clip_speed(v, sc.control.max_speed)[0], sc.run.dt)  # the world's actuator limit
        out[k + 1] = s
    return Trajectories(np.arange(K + 1) * sc.run.dt, out, sc.ids, failed, agreed)
