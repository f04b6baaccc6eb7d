"""One agent's control law, bound to its parameters: the pure core both the agent process
and the in-process reference call, so that the two compute bit-identical commands."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from formation_swarm.core import laws, trajectory
from formation_swarm.core.agreement import DEFAULT_RULE, Rule, enclosing_diameter, rotate
from formation_swarm.core.laws import Terms


@dataclass(frozen=True)
class LeaderPath:
    """The leader's f(t), eq. (3): a sine (`velocity`, `amplitude`, `omega`) or straight
    legs (`leg_end`, `leg_velocity`, from `trajectory.waypoint_legs`)."""

    kind: str  # "sine" or "waypoints"
    velocity: np.ndarray | None = None  # (m,), a sine's
    amplitude: np.ndarray | None = None  # (m,), a sine's
    omega: float = 0.0
    leg_end: np.ndarray | None = None  # (legs,) s, the legs'
    leg_velocity: np.ndarray | None = None  # (legs, m), the legs'


@dataclass(frozen=True)
class AgentParams:
    """What agent `id` is told before it starts, fixed for the run: its law and parameters, its
    offset δ_i, its neighbours in the three graphs, and (the leader only) its path."""

    id: int
    law: Callable  # law(x, c) -> v (docs/laws.md), resolved by scenario/registry.py
    law_params: Mapping  # its c.params, read-only
    d: float  # the range of the proximity sensing, the repulsion distance of eq. (7)-(8), m
    dt: float  # s
    offset: np.ndarray  # (m,) δ_i
    neighbours: tuple[int, ...]  # N_i, the agents it senses, sorted by id
    senses_me: tuple[int, ...]  # the agents that sense it (Algorithm 2 tells them)
    comm: tuple[int, ...]  # its communication neighbours (Algorithm 1)
    rounds: int  # rounds per Algorithm 1 instance
    retry_steps: int  # steps between attempts to regrow after a passage
    path: LeaderPath | None = None  # the leader's only
    law_name: str = "?"  # its entry-point name, for the failure's reason
    rule: Rule = DEFAULT_RULE  # how it measures a passage and which values it takes (Algorithm 1)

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
    # Derived from the fields above by `build_model`, so given by name and never left out.
    offset_s: np.ndarray = field(kw_only=True)  # (m,) R(θ) δ_i / σ: the offset the law sees
    delta_s: np.ndarray = field(kw_only=True)  # (k, m) R(θ) δ_j / σ, rows as `neighbours`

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
        offset_s=rotate(params.offset, theta) / sigma,
        delta_s=rotate(delta_N, theta) / sigma,
    )


class Percept(NamedTuple):
    """What agent i senses at step k, relative to itself; `bus.wire.Sensing` has the same
    fields. Rows of `rel_neighbours` follow `neighbours`, the part of N_i sensed now (a law
    gets only those it follows: a neighbour muted by Algorithm 2 is left out)."""

    step: int
    t: float
    neighbours: tuple[int, ...]
    rel_neighbours: np.ndarray  # (k, m)
    rel_proximity: np.ndarray  # (p, m) every agent within d
    rel_obstacles: np.ndarray  # (q, m) closest points of convex obstacles within d
    rel_circles: np.ndarray  # (c, m) enclosing circles of nonconvex obstacles in range
    circle_radii: np.ndarray  # (c,)
    circle_velocities: np.ndarray  # (c, m)
    passages: np.ndarray  # (p, 8), see `agreement.passage_proposal`


class Context(NamedTuple):
    """What a law knows besides its percept (docs/laws.md): the last three fields are the
    project's per-step state, which the built-ins use and a plugin may ignore."""

    id: int
    dim: int
    dt: float  # s
    t: float  # s
    offset: np.ndarray  # (m,) δ_i after the agreed (σ, θ): R(θ) δ_i / σ
    neighbour_offsets: np.ndarray  # (k, m) δ_j the same way, rows following x.neighbours
    params: Mapping  # the law's parameters ([control.params]; a built-in's [control] fields)
    d: float  # m, the range of the proximity sensing
    u: np.ndarray  # (m,) u_i of eq. (5) over x.neighbours, scaled as eq. (9)
    v_est: np.ndarray | None  # (m,) its smoothed velocity (`velocity_estimate`)
    hold: np.ndarray | None  # the previous step's `Terms.hold`


class LawFailure(Exception):
    """The law raised, or returned no finite (dim,) velocity; the message is one line."""


def _one_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {text[0]}" if text else type(exc).__name__


def command(model: AgentModel, x: Percept, v_est: np.ndarray | None = None, hold: np.ndarray | None = None) -> Terms:
    """The velocity command for percept `x` and the terms that made it.

    The leader commands v_1 = f(t) (eq. 3) and applies no repulsion (Assumption 2). A
    follower applies its law (`params.law`) to `x` over the neighbours it follows: those
    sensed this step (`x.neighbours`, a subset of N_i in its order, e.g. with a sensing
    link down) that it does not mute (Algorithm 2); u_i of eq. (5) has A_ij = 0 for the
    others. `v_est` and `hold` are the agent's state the built-ins need (`Context`).
    LawFailure when the law raises or returns no finite (m,) velocity.
    """
    p = model.params
    path = p.path
    if path is not None:  # the leader
        zero = np.zeros(model.dim)
        if path.kind == "sine":
            assert path.velocity is not None and path.amplitude is not None
            v = trajectory.sine_velocity(x.t, path.velocity, path.amplitude, path.omega)
        else:
            assert path.leg_end is not None and path.leg_velocity is not None
            v = trajectory.waypoint_velocity(x.t, path.leg_end, path.leg_velocity)
        return Terms(zero, zero, zero, zero, v, False)
    m, ids = model.dim, tuple(x.neighbours)
    u_i, delta = model.u_i, model.delta_s
    if ids != model.neighbours:
        # A_ij = 0 for the neighbours not sensed now, in u_i of eq. (5) (muted ones have
        # theirs at 0 already). With every neighbour sensed this is model.u_i, bit for bit.
        mask = np.array([j in ids for j in model.neighbours], dtype=bool)
        A_i = np.where(mask, model.A_i, 0.0)
        u_i = laws.u(A_i, rotate(p.offset, model.theta), rotate(model.delta_N, model.theta), model.sigma)
    if ids != model.neighbours or model.muted:
        keep = [r for r, j in enumerate(ids) if j not in model.muted]
        rows = [model.neighbours.index(ids[r]) for r in keep]
        x = x._replace(neighbours=tuple(ids[r] for r in keep), rel_neighbours=x.rel_neighbours[keep])
        delta = delta[rows]
    c = Context(p.id, m, p.dt, x.t, model.offset_s, delta, p.law_params, p.d, u_i, v_est, hold)
    try:
        out = p.law(x, c)
    except Exception as exc:  # whatever a law raises stops this agent, not the process
        raise LawFailure(f"law {p.law_name} raised {_one_line(exc)}") from None
    if isinstance(out, Terms):
        terms, v = out, out.v
    else:
        terms, v = None, out
    try:
        v = np.asarray(v, dtype=float)
    except (TypeError, ValueError) as exc:
        raise LawFailure(f"law {p.law_name} returned {type(out).__name__}, not a velocity ({_one_line(exc)})") from None
    if v.shape != (m,):
        raise LawFailure(f"law {p.law_name} returned shape {v.shape}, expected ({m},)")
    if not np.isfinite(v).all():
        raise LawFailure(f"law {p.law_name} returned a velocity that is not finite: {v.tolist()}")
    if terms is None:
        zero = np.zeros(m)
        return Terms(zero, zero, zero, zero, v, False)
    return terms if terms.v is v else terms._replace(v=v)


VELOCITY_TAU = 0.1  # s, the time constant of the velocity estimate


def velocity_estimate(v_est: np.ndarray, v: np.ndarray, dt: float, tau: float = VELOCITY_TAU) -> np.ndarray:
    """The agent's course: its commands smoothed by a first-order filter of time constant
    tau (what eq. 11's ray and Sec. 3.4's prediction use)."""
    return v_est + (dt / tau) * (v - v_est)
