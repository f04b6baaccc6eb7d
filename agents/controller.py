"""One agent's control law, bound to its parameters: the pure core both the agent process
and the in-process reference call, so that the two compute bit-identical commands."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from agents import laws, trajectory


@dataclass(frozen=True)
class AgentModel:
    """What agent `id` knows: its own law and offset, its neighbours' offsets, and (leader
    only) the trajectory."""

    id: int
    is_leader: bool
    law: str
    alpha: float
    beta: float
    d: float
    neighbours: tuple[int, ...]  # N_i, sorted by id; rows of every rel_neighbours array
    A_i: np.ndarray  # (k,)
    u_i: np.ndarray  # (m,), eq. (5)
    leg_end: np.ndarray  # leader with waypoints: end time of each leg
    leg_velocity: np.ndarray  # leader with waypoints: (legs, m)
    leader: object = None  # launcher.scenario.Leader, the leader's only
    delta_i: np.ndarray = None  # (m,) its own offset, for u_i with links down
    delta_N: np.ndarray = None  # (k, m) its neighbours' offsets, rows as `neighbours`

    @property
    def dim(self) -> int:
        return self.u_i.shape[0]


def build_model(scenario, agent_id: int, neighbour_offsets: dict[int, np.ndarray]) -> AgentModel:
    """Agent `agent_id`'s model from the scenario and the offsets δ_j its neighbours told it."""
    neighbours = scenario.out_neighbours(agent_id)
    missing = [j for j in neighbours if j not in neighbour_offsets]
    if missing:
        raise ValueError(f"neighbour_offsets: no offset for neighbour(s) {missing}")
    A_i = np.ones(len(neighbours))
    m = scenario.run.dim
    delta_N = np.array([neighbour_offsets[j] for j in neighbours], float).reshape(len(neighbours), m)
    me = scenario.agent(agent_id)
    is_leader = agent_id == scenario.leader.id
    leg_end, leg_velocity = np.zeros(0), np.zeros((0, m))
    if is_leader and scenario.leader.trajectory == "waypoints":
        leg_end, leg_velocity = trajectory.waypoint_legs(
            np.array(me.start), np.array(scenario.leader.waypoints), scenario.leader.speed
        )
    c = scenario.control
    return AgentModel(
        id=agent_id,
        is_leader=is_leader,
        law=c.law,
        alpha=c.alpha,
        beta=c.beta,
        d=c.d,
        neighbours=neighbours,
        A_i=A_i,
        u_i=laws.u(A_i, np.array(me.offset, float), delta_N),
        leg_end=leg_end,
        leg_velocity=leg_velocity,
        leader=scenario.leader if is_leader else None,
        delta_i=np.array(me.offset, float),
        delta_N=delta_N,
    )


def command(
    model: AgentModel,
    t: float,
    rel_neighbours: np.ndarray,
    rel_proximity: np.ndarray,
    rel_obstacles: np.ndarray,
) -> laws.FollowerTerms:
    """The velocity command at time t and the terms that made it.

    The leader commands v_1 = f(t) (eq. 3) and applies no repulsion (Assumption 2); a
    follower applies eq. (6) or eq. (7).
    """
    if model.is_leader:
        if model.leader.trajectory == "sine":
            L = model.leader
            v = trajectory.sine_velocity(t, L.velocity, L.amplitude, L.omega)
        else:
            v = trajectory.waypoint_velocity(t, model.leg_end, model.leg_velocity)
        zero = np.zeros(model.dim)
        return laws.FollowerTerms(zero, zero, zero, v)
    return laws.follower_velocity(
        model.law, model.alpha, model.beta, model.d,
        model.A_i, rel_neighbours, model.u_i, rel_proximity, rel_obstacles,
    )


def command_sensed(
    model: AgentModel,
    t: float,
    sensed: tuple[int, ...],
    rel_sensed: np.ndarray,
    rel_proximity: np.ndarray,
    rel_obstacles: np.ndarray,
) -> laws.FollowerTerms:
    """The command when only `sensed` (a subset of N_i, in the same order) is measured this
    step: A_ij = 0 for the others, in eq. (4) and in u_i of eq. (5). The repulsion still
    acts on every agent and obstacle in range. With every neighbour sensed this is
    `command`, bit for bit."""
    if tuple(sensed) == model.neighbours or model.is_leader:
        return command(model, t, rel_sensed, rel_proximity, rel_obstacles)
    mask = np.array([j in sensed for j in model.neighbours], dtype=bool)
    A_i = np.where(mask, model.A_i, 0.0)
    rel = np.zeros((len(model.neighbours), model.dim))
    rel[mask] = rel_sensed
    u_i = laws.u(A_i, model.delta_i, model.delta_N)
    return laws.follower_velocity(
        model.law, model.alpha, model.beta, model.d, A_i, rel, u_i, rel_proximity, rel_obstacles,
    )
