"""One agent's control law, bound to its parameters: the pure core both the agent process
and the in-process reference call, so that the two compute bit-identical commands."""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from core import avoidance, laws, trajectory
from core.agreement import enclosing_diameter, rotate


@dataclass(frozen=True)
class LeaderPath:
    """The leader's f(t), eq. (3): a sine (`velocity`, `amplitude`, `omega`) or straight
    legs (`leg_end`, `leg_velocity`, from `trajectory.waypoint_legs`)."""

    kind: str  # "sine" or "waypoints"
    velocity: np.ndarray = None  # (m,)
    amplitude: np.ndarray = None  # (m,)
    omega: float = 0.0
    leg_end: np.ndarray = None  # (legs,) s
    leg_velocity: np.ndarray = None  # (legs, m)


@dataclass(frozen=True)
class AgentParams:
    """What agent `id` is told before it starts, fixed for the run: its law and gains, its
    offset δ_i, its neighbours in the three graphs, and (the leader only) its path."""

    id: int
    law: str  # "eq6" or "eq7"
    alpha: float
    beta: float
    d: float  # the repulsion distance of eq. (7)-(8), m
    eps: float  # ε of eq. (11), m
    eps1: float  # ε_1 of u^o (Sec. 3.3), m
    lookahead: float  # how far ahead eq. (11) looks, m
    dt: float  # s
    offset: np.ndarray  # (m,) δ_i
    neighbours: tuple[int, ...]  # N_i, the agents it senses, sorted by id
    senses_me: tuple[int, ...]  # the agents that sense it (Algorithm 2 tells them)
    comm: tuple[int, ...]  # its communication neighbours (Algorithm 1)
    rounds: int  # rounds per Algorithm 1 instance
    retry_steps: int  # steps between attempts to regrow after a passage
    path: LeaderPath | None = None  # the leader's only

    @property
    def is_leader(self) -> bool:
        return self.path is not None

    @property
    def dim(self) -> int:
        return self.offset.shape[0]


@dataclass(frozen=True)
class AgentModel:
    """Agent `params.id`'s law at this moment: its parameters bound to its neighbours'
    offsets, the agreed (σ, θ) and the neighbours it does not follow."""

    params: AgentParams
    A_i: np.ndarray  # (k,)
    u_i: np.ndarray  # (m,), eq. (5)
    delta_N: np.ndarray  # (k, m) its neighbours' offsets, rows as `neighbours`
    sigma: float = 1.0  # the agreed scaling (eq. 9)
    theta: float = 0.0  # the agreed rotation (eq. 10)
    muted: frozenset = frozenset()  # neighbours j with A_ij = 0 while they evade (Algorithm 2)
    diameter: float = 0.0  # D of Sec. 3.2 from its own offset and its neighbours', unscaled (Algorithm 1's estimate)

    @property
    def neighbours(self) -> tuple[int, ...]:
        return self.params.neighbours

    @property
    def dim(self) -> int:
        return self.u_i.shape[0]


def build_model(params: AgentParams, neighbour_offsets: dict[int, np.ndarray],
                sigma: float = 1.0, theta: float = 0.0, muted: frozenset = frozenset()) -> AgentModel:
    """The model from the offsets δ_j its neighbours told it, the agreed scaling σ and
    rotation θ (Algorithm 1), and the neighbours it stops following while they evade
    (Algorithm 2: A_ij = 0, with u_i and F_s,i to match)."""
    neighbours = params.neighbours
    missing = [j for j in neighbours if j not in neighbour_offsets]
    if missing:
        raise ValueError(f"neighbour_offsets: no offset for neighbour(s) {missing}")
    A_i = np.array([0.0 if j in muted else 1.0 for j in neighbours])
    m = params.dim
    delta_N = np.array([neighbour_offsets[j] for j in neighbours], float).reshape(len(neighbours), m)
    return AgentModel(
        params=params,
        A_i=A_i,
        u_i=laws.u(A_i, rotate(params.offset, theta), rotate(delta_N, theta), sigma),
        delta_N=delta_N,
        sigma=sigma,
        theta=theta,
        muted=frozenset(muted),
        diameter=enclosing_diameter(np.vstack([params.offset[None, :], delta_N])),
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
    p = model.params
    if p.is_leader:
        path = p.path
        if path.kind == "sine":
            v = trajectory.sine_velocity(t, path.velocity, path.amplitude, path.omega)
        else:
            v = trajectory.waypoint_velocity(t, path.leg_end, path.leg_velocity)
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
        u_i = laws.u(A_i, rotate(p.offset, model.theta), rotate(model.delta_N, model.theta), model.sigma)
    nominal = laws.follower_velocity(
        p.law, p.alpha, p.beta, p.d, A_i, rel, u_i, rel_proximity, rel_obstacles,
    )
    if rel_circles is None or len(rel_circles) == 0:
        return Terms(nominal.F_s, nominal.f_a, nominal.f_o, zero, nominal.v, False)
    v_i = nominal.v if v_est is None else v_est
    moving = np.abs(circle_velocities).sum(axis=1) > 0
    u_o, omega = zero.copy(), False
    still = np.flatnonzero(~moving)
    course = avoidance.collision_course(v_i, rel_circles[still], circle_radii[still], p.eps, p.lookahead)
    if course.omega_flag:
        j = still[course.j]
        u_o = u_o + avoidance.u_o(v_i, rel_circles[j], circle_radii[j], p.eps1)
        omega = True
    elif hold is not None and len(still):
        # Held until the circle is behind by its radius: the line of the held course still
        # passes within r + ε of a centre that is not yet r + ε behind the agent.
        h = hold[1] / np.linalg.norm(hold[1])
        w = rel_circles[still]
        rho = w @ h
        lateral = np.sqrt(np.maximum(0.0, (w * w).sum(axis=1) - rho * rho))
        band = circle_radii[still] + p.eps
        omega = bool(((lateral <= band) & (rho > -band)).any())
    # Sec. 3.4: a threat is predicted on the agent's course. Once evading, Ω_i holds while
    # the obstacle can still cross the held course line ahead of the agent, or between it
    # and the formation position it falls back to (`avoidance.crossing_ahead`): ending case 1 when "no collision is possible", or case 2
    # when the distance grows, lets the formation pull the agent back into the obstacle's
    # path while it is still there; a circle crossing the line behind the agent ends it.
    v_ref = v_i if hold is None else hold[1]
    for j in np.flatnonzero(moving):
        c, v_o, r = rel_circles[j], circle_velocities[j], circle_radii[j]
        if hold is not None:
            back = float(hold[0] @ hold[1]) / float(np.linalg.norm(hold[1]))  # u^o_i·ĥ
            omega |= avoidance.crossing_ahead(c, v_o, hold[1], r + p.eps, max(0.0, back))
            continue
        if avoidance.threat_passed(c, v_o, v_i):
            continue
        pred = avoidance.crossing_prediction(c, v_o, v_ref, r, p.eps)
        if pred.case:
            u_o = u_o + avoidance.u_o_moving(v_ref, pred.case, pred.miss, r, p.eps) / _sin_crossing(v_ref, v_o)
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
    v = avoidance.evasive_velocity(nominal.F_s, A_i.sum(), u_o, p.alpha, p.beta)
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
