"""One agent's control law, bound to its parameters: the pure core both the agent process
and the in-process reference call, so that the two compute bit-identical commands."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from agents import laws, trajectory
from agents.agreement import rotate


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
    known_offsets: np.ndarray = None  # (k+1, m): its own offset and its neighbours', unscaled
    sigma: float = 1.0  # the agreed scaling (eq. 9)
    theta: float = 0.0  # the agreed rotation (eq. 10)

    @property
    def dim(self) -> int:
        return self.u_i.shape[0]


def build_model(scenario, agent_id: int, neighbour_offsets: dict[int, np.ndarray],
                sigma: float = 1.0, theta: float = 0.0) -> AgentModel:
    """Agent `agent_id`'s model from the scenario, the offsets δ_j its neighbours told it,
    and the agreed scaling σ and rotation θ (Algorithm 1)."""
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
    delta_i = np.array(me.offset, float)
    return AgentModel(
        id=agent_id,
        is_leader=is_leader,
        law=c.law,
        alpha=c.alpha,
        beta=c.beta,
        d=c.d,
        neighbours=neighbours,
        A_i=A_i,
        u_i=laws.u(A_i, rotate(delta_i, theta), rotate(delta_N, theta), sigma),
        leg_end=leg_end,
        leg_velocity=leg_velocity,
        leader=scenario.leader if is_leader else None,
        known_offsets=np.vstack([delta_i[None, :], delta_N]),
        sigma=sigma,
        theta=theta,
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
