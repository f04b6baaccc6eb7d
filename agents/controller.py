"""One agent's control law, bound to its parameters: the pure core both the agent process
and the in-process reference call, so that the two compute bit-identical commands."""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from agents import avoidance, laws, trajectory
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
    delta_i: np.ndarray = None  # (m,) its own offset, unscaled
    delta_N: np.ndarray = None  # (k, m) its neighbours' offsets, rows as `neighbours`
    sigma: float = 1.0  # the agreed scaling (eq. 9)
    theta: float = 0.0  # the agreed rotation (eq. 10)
    eps: float = 0.05  # ε, ε_1 and the look-ahead d of eq. (11)
    eps1: float = 0.02
    lookahead: float = 1.0
    muted: frozenset = frozenset()  # neighbours j with A_ij = 0 while they evade (Algorithm 2)

    @property
    def dim(self) -> int:
        return self.u_i.shape[0]

    @property
    def known_offsets(self) -> np.ndarray:
        """(k+1, m): its own offset and its neighbours', unscaled (Algorithm 1's estimate)."""
        return np.vstack([self.delta_i[None, :], self.delta_N])


def build_model(scenario, agent_id: int, neighbour_offsets: dict[int, np.ndarray],
                sigma: float = 1.0, theta: float = 0.0, muted: frozenset = frozenset()) -> AgentModel:
    """Agent `agent_id`'s model from the scenario, the offsets δ_j its neighbours told it,
    the agreed scaling σ and rotation θ (Algorithm 1), and the neighbours it stops
    following while they evade (Algorithm 2: A_ij = 0, with u_i and F_s,i to match)."""
    neighbours = scenario.out_neighbours(agent_id)
    missing = [j for j in neighbours if j not in neighbour_offsets]
    if missing:
        raise ValueError(f"neighbour_offsets: no offset for neighbour(s) {missing}")
    A_i = np.array([0.0 if j in muted else 1.0 for j in neighbours])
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
        delta_i=delta_i,
        delta_N=delta_N,
        sigma=sigma,
        theta=theta,
        eps=c.eps,
        eps1=c.eps1,
        lookahead=c.lookahead,
        muted=frozenset(muted),
    )


class Terms(NamedTuple):
    """The terms of an agent's command at one step, each (m,), and Ω_i of eq. (11)."""

    F_s: np.ndarray
    f_a: np.ndarray
    f_o: np.ndarray
    u_o: np.ndarray
    v: np.ndarray
    omega: bool
    hold: np.ndarray | None = None  # (2, m): u^o_i and the course at τ_i, while Ω_i = 1


def command(
    model: AgentModel,
    t: float,
    rel_neighbours: np.ndarray,
    rel_proximity: np.ndarray,
    rel_obstacles: np.ndarray,
    rel_circles: np.ndarray = None,
    circle_radii: np.ndarray = None,
    circle_velocities: np.ndarray = None,
    v_est: np.ndarray = None,
    hold: np.ndarray = None,
    sensed: tuple[int, ...] = None,
) -> Terms:
    """The velocity command at time t and the terms that made it.

    The leader commands v_1 = f(t) (eq. 3) and applies no repulsion (Assumption 2). A
    follower applies eq. (6) or eq. (7), over the neighbours it senses this step
    (`sensed`, default all of N_i); when it is on a collision course with a nonconvex
    obstacle (Ω_i = 1) it applies eq. (12) instead, with u^o_i from Sec. 3.3 for stationary
    obstacles and from Sec. 3.4 for moving ones (µ_j = 1).

    u^o_i and the course are fixed when Ω_i rises, at τ_i, and held while Ω_i = 1 (`hold`:
    the previous step's `Terms.hold`). The formation target then moves by u^o_i, which
    puts the course r_oj + ε_1 from the centre, inside the ε band of eq. (11); Ω_i stays 1
    while the line of the held course passes within that band of a centre that is not yet
    r_oj + ε behind: so neither the sideways move of the evasion nor coming abeam of the
    centre ends it before the circle is passed. A larger u^o_i replaces
    the held one: Ω_i can rise while the course only grazes the band, where u^o_i ≈ 0.

    Ω_i is evaluated on `v_est`, the agent's smoothed velocity (`velocity_estimate`), not
    on its last command: under β sign(·) each command points along a diagonal that flips
    every step, while the agent's course is their average.
    """
    zero = np.zeros(model.dim)
    if model.is_leader:
        if model.leader.trajectory == "sine":
            L = model.leader
            v = trajectory.sine_velocity(t, L.velocity, L.amplitude, L.omega)
        else:
            v = trajectory.waypoint_velocity(t, model.leg_end, model.leg_velocity)
        return Terms(zero, zero, zero, zero, v, False)
    A_i, u_i, rel = model.A_i, model.u_i, rel_neighbours
    if sensed is not None and tuple(sensed) != model.neighbours:
        # Only `sensed` (a subset of N_i, in its order) measured this step, e.g. a sensing
        # link down: A_ij = 0 for the others, in eq. (4) and in u_i of eq. (5). With every
        # neighbour sensed this is the branch above, bit for bit.
        mask = np.array([j in sensed for j in model.neighbours], dtype=bool)
        A_i = np.where(mask, model.A_i, 0.0)
        rel = np.zeros((len(model.neighbours), model.dim))
        rel[mask] = rel_neighbours
        u_i = laws.u(A_i, rotate(model.delta_i, model.theta), rotate(model.delta_N, model.theta), model.sigma)
    nominal = laws.follower_velocity(
        model.law, model.alpha, model.beta, model.d, A_i, rel, u_i, rel_proximity, rel_obstacles,
    )
    if rel_circles is None or len(rel_circles) == 0:
        return Terms(nominal.F_s, nominal.f_a, nominal.f_o, zero, nominal.v, False)
    v_i = nominal.v if v_est is None else v_est
    moving = np.abs(circle_velocities).sum(axis=1) > 0
    u_o, omega = zero.copy(), False
    still = np.flatnonzero(~moving)
    course = avoidance.collision_course(v_i, rel_circles[still], circle_radii[still], model.eps, model.lookahead)
    if course.omega_flag:
        j = still[course.j]
        u_o = u_o + avoidance.u_o(v_i, rel_circles[j], circle_radii[j], model.eps1)
        omega = True
    elif hold is not None and len(still):
        # Held until the circle is behind by its radius: the line of the held course still
        # passes within r + ε of a centre that is not yet r + ε behind the agent.
        h = hold[1] / np.linalg.norm(hold[1])
        w = rel_circles[still]
        rho = w @ h
        lateral = np.sqrt(np.maximum(0.0, (w * w).sum(axis=1) - rho * rho))
        band = circle_radii[still] + model.eps
        omega = bool(((lateral <= band) & (rho > -band)).any())
    # Sec. 3.4: a threat is predicted on the agent's course. Once evading, Ω_i holds until
    # the obstacle has crossed the held course line entirely (r + ε beyond it): ending
    # case 1 when "no collision is possible", or case 2 when the distance grows, lets the
    # formation pull the agent back into the obstacle's path while it is still there.
    v_ref = v_i if hold is None else hold[1]
    for j in np.flatnonzero(moving):
        c, v_o, r = rel_circles[j], circle_velocities[j], circle_radii[j]
        if hold is not None:
            h = hold[1] / np.linalg.norm(hold[1])
            across = v_o - (v_o @ h) * h
            if np.linalg.norm(across) > 0 and (c @ across) / np.linalg.norm(across) < r + model.eps:
                omega = True
            continue
        if avoidance.threat_passed(c, v_o, v_i):
            continue
        pred = avoidance.crossing_prediction(c, v_o, v_ref, r, model.eps)
        if pred.case:
            u_o = u_o + avoidance.u_o_moving(v_ref, pred.case, pred.miss, r, model.eps) / _sin_crossing(v_ref, v_o)
            omega = True
    new_hold = None
    if omega:
        if hold is not None and (hold[0] @ hold[0]) >= (u_o @ u_o):
            new_hold = hold
        else:
            new_hold = np.vstack([u_o, v_i])
        u_o = new_hold[0]
    if not omega:
        return Terms(nominal.F_s, nominal.f_a, nominal.f_o, zero, nominal.v, False)
    v = avoidance.evasive_velocity(nominal.F_s, A_i.sum(), u_o, model.alpha, model.beta)
    return Terms(nominal.F_s, nominal.f_a, nominal.f_o, u_o, v, True, new_hold)


def _sin_crossing(v_i: np.ndarray, v_o: np.ndarray) -> float:
    """sin φ, φ the angle between the agent's course and its motion relative to the obstacle.

    A shift of the agent by u along its course moves the relative path by |u| sin φ
    sideways, so the paper's magnitude r + ε - miss (Sec. 3.4) leaves the miss at
    (r + ε) sin φ: at a perpendicular crossing at equal speeds, 0.71 (r + ε), inside the
    obstacle. We divide u^o by sin φ (at least 0.2) so that the predicted miss is r + ε.
    """
    rel = v_i - v_o
    n_v, n_rel = np.linalg.norm(v_i), np.linalg.norm(rel)
    if n_v == 0 or n_rel == 0:
        return 1.0
    cos = float(v_i @ rel) / (n_v * n_rel)
    return max(0.2, float(np.sqrt(max(0.0, 1.0 - cos * cos))))


VELOCITY_TAU = 0.1  # s, the time constant of the velocity estimate


def velocity_estimate(v_est: np.ndarray, v: np.ndarray, dt: float, tau: float = VELOCITY_TAU) -> np.ndarray:
    """The agent's course: its commands smoothed by a first-order filter of time constant
    tau (what eq. 11's ray and Sec. 3.4's prediction use)."""
    return v_est + (dt / tau) * (v - v_est)
