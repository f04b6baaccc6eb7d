"""The paper's follower control laws, eq. (4)-(8), as pure functions of numpy arrays, and
the two built-in laws `eq6` and `eq7` with the contract of every law (docs/laws.md):
`law(x, c) -> v`, x the agent's `Percept`, c its `controller.Context`. The project's
pyproject.toml registers them in the entry-point group `formation_swarm.laws`, as a
user's package registers its own; they are reached by the same code.

Conventions: m is the dimension (2 or 3); an agent sees its neighbours as relative
positions `rel[j] = s_j - s_i`, shape (k, m); sign() acts per coordinate.

Sign reading (../shared/paper/NOTES.md, note 1): eq. (5) is printed with a minus, which
drives x_i to the mirror image x_1 - δ_i. We take u_i = +Σ_j A_ij (δ_i - δ_j), so that
F_s,i = 0 exactly when x_i = x_1 + δ_i.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from formation_swarm.core import avoidance


def u(A_i: np.ndarray, delta_i: np.ndarray, delta_N: np.ndarray, sigma: float = 1.0) -> np.ndarray:
    """u_i = Σ_j A_ij (δ_i - δ_j) / σ, eq. (5), scaled as eq. (9) (NOTES.md notes 1, 4).

    A_i: (k,) weights of the sensed neighbours; delta_i: (m,); delta_N: (k, m).
    """
    A_i = np.asarray(A_i, float)
    diff = np.asarray(delta_i, float)[None, :] - np.asarray(delta_N, float)
    return (A_i[:, None] * diff).sum(axis=0) / sigma


def F_s(A_i: np.ndarray, rel: np.ndarray, u_i: np.ndarray) -> np.ndarray:
    """F_s,i = -Σ_j A_ij (x_i - x_j) + u_i, eq. (4), with rel[j] = s_j - s_i."""
    A_i = np.asarray(A_i, float)
    return (A_i[:, None] * np.asarray(rel, float)).sum(axis=0) + u_i


def _eq8(rel: np.ndarray, d: float) -> np.ndarray:
    """Σ_j (x_i - x_j)/r^4 (1/r^2 - 1/d^2) over r = ||s_i - s_j|| <= d, eq. (8).

    rel: (p, m) positions relative to the agent. A point at r = 0 has no direction and
    contributes nothing (it is the singularity the law is built to keep agents from).
    """
    rel = np.asarray(rel, float)
    if rel.shape[0] == 0:
        return np.zeros(rel.shape[1])
    r = np.sqrt((rel * rel).sum(axis=1))
    active = (r <= d) & (r > 0)
    if not active.any():
        return np.zeros(rel.shape[1])
    ra, xa = r[active], rel[active]
    gain = (1.0 / ra**2 - 1.0 / d**2) / ra**4
    return (-xa * gain[:, None]).sum(axis=0)


def f_a(rel_agents: np.ndarray, d: float) -> np.ndarray:
    """Σ_j f_a,ij, the inter-agent repulsion of eq. (8), summed over every agent within d."""
    return _eq8(rel_agents, d)


def f_o(rel_obstacles: np.ndarray, d: float) -> np.ndarray:
    """Σ_k f_o,ik, the repulsion of eq. (8) from the closest point o_ik of each convex obstacle."""
    return _eq8(rel_obstacles, d)


def finite_time(F: np.ndarray, alpha: float, beta: float) -> np.ndarray:
    """v = α F + β sign(F), per coordinate: eq. (6), and eq. (7) with F including repulsion."""
    return alpha * F + beta * np.sign(F)


class Terms(NamedTuple):
    """The terms of an agent's command at one step, each (m,), and Ω_i of eq. (11). A law
    may return one instead of a bare v: the built-ins do, to record their terms and to
    carry Algorithm 2's held u^o_i and course to the next step (`hold`)."""

    F_s: np.ndarray
    f_a: np.ndarray
    f_o: np.ndarray
    u_o: np.ndarray
    v: np.ndarray
    omega: bool
    hold: np.ndarray | None = None  # (2, m): u^o_i and the course at τ_i, while Ω_i = 1


# The [control] fields a built-in's c.params holds (scenario/registry.py reads `control_fields`).
CONTROL_FIELDS = ("alpha", "beta", "eps", "eps1", "lookahead")


def _F_s(x, c) -> np.ndarray:
    """F_s,i of eq. (4) over the neighbours it follows now (x.neighbours), u_i as c.u."""
    return np.asarray(x.rel_neighbours, float).sum(axis=0) + c.u


def eq6(x, c) -> Terms:
    """The paper's eq. (6): v = alpha F_s + beta sign(F_s), and eq. (12) around nonconvex obstacles."""
    fs = _F_s(x, c)
    zero = np.zeros(c.dim)
    return _avoiding(x, c, fs, zero, zero, finite_time(fs, c.params["alpha"], c.params["beta"]))


def eq7(x, c) -> Terms:
    """The paper's eq. (7): eq. (6) with the repulsion of eq. (8) from agents and obstacles within d."""
    fs = _F_s(x, c)
    fa = f_a(x.rel_proximity, c.d)
    fo = f_o(x.rel_obstacles, c.d) if len(x.rel_obstacles) else np.zeros(c.dim)
    return _avoiding(x, c, fs, fa, fo, finite_time(fs + fa + fo, c.params["alpha"], c.params["beta"]))


def validate_builtin(params, dim: int) -> None:
    """A built-in takes its parameters from [control], not from [control.params]."""
    for k in params:
        if k not in CONTROL_FIELDS:
            raise ValueError(f"{k}: the built-in laws take no [control.params]; their parameters are the "
                             f"[control] fields {', '.join(CONTROL_FIELDS)}")


# A law is a function with optional attributes (docs/laws.md), which a function type cannot say.
for _law in (eq6, eq7):
    _law.validate = validate_builtin  # type: ignore[attr-defined]
    _law.control_fields = CONTROL_FIELDS  # type: ignore[attr-defined]


def _avoiding(x, c, fs: np.ndarray, fa: np.ndarray, fo: np.ndarray, v_nominal: np.ndarray) -> Terms:
    """The command with Sec. 3.3-3.4 around nonconvex obstacles: eq. (12) while Ω_i = 1.

    u^o_i and the course are fixed when Ω_i rises, at τ_i, and held while Ω_i = 1 (`c.hold`:
    the previous step's `Terms.hold`). The formation target then moves by u^o_i, which
    puts the course r_oj + ε_1 from the centre, inside the ε band of eq. (11); Ω_i stays 1
    while the line of the held course passes within that band of a centre that is not yet
    r_oj + ε behind: so neither the sideways move of the evasion nor coming abeam of the
    centre ends it before the circle is passed. A larger u^o_i replaces
    the held one: Ω_i can rise while the course only grazes the band, where u^o_i ≈ 0.

    Ω_i is evaluated on `c.v_est`, the agent's smoothed velocity (`velocity_estimate`), not
    on its last command: under β sign(·) each command points along a diagonal that flips
    every step, while the agent's course is their average.
    """
    zero = np.zeros(c.dim)
    rel_circles, hold = x.rel_circles, c.hold
    if rel_circles is None or len(rel_circles) == 0:
        return Terms(fs, fa, fo, zero, v_nominal, False)
    P = c.params
    eps = P["eps"]
    circle_radii, circle_velocities = x.circle_radii, x.circle_velocities
    v_i = v_nominal if c.v_est is None else c.v_est
    moving = np.abs(circle_velocities).sum(axis=1) > 0
    u_o, omega = zero.copy(), False
    still = np.flatnonzero(~moving)
    course = avoidance.collision_course(v_i, rel_circles[still], circle_radii[still], eps, P["lookahead"])
    if course.omega_flag:
        j = still[course.j]
        u_o = u_o + avoidance.u_o(v_i, rel_circles[j], circle_radii[j], P["eps1"])
        omega = True
    elif hold is not None and len(still):
        # Held until the circle is behind by its radius: the line of the held course still
        # passes within r + ε of a centre that is not yet r + ε behind the agent.
        h = hold[1] / np.linalg.norm(hold[1])
        w = rel_circles[still]
        rho = w @ h
        lateral = np.sqrt(np.maximum(0.0, (w * w).sum(axis=1) - rho * rho))
        band = circle_radii[still] + eps
        omega = bool(((lateral <= band) & (rho > -band)).any())
    # Sec. 3.4: a threat is predicted on the agent's course. Once evading, Ω_i holds while
    # the obstacle can still cross the held course line ahead of the agent, or between it
    # and the formation position it falls back to (`avoidance.crossing_ahead`): ending case 1 when "no collision is possible", or case 2
    # when the distance grows, lets the formation pull the agent back into the obstacle's
    # path while it is still there; a circle crossing the line behind the agent ends it.
    v_ref = v_i if hold is None else hold[1]
    for j in np.flatnonzero(moving):
        cj, v_o, r = rel_circles[j], circle_velocities[j], circle_radii[j]
        if hold is not None:
            back = float(hold[0] @ hold[1]) / float(np.linalg.norm(hold[1]))  # u^o_i·ĥ
            omega |= avoidance.crossing_ahead(cj, v_o, hold[1], r + eps, max(0.0, back))
            continue
        if avoidance.threat_passed(cj, v_o, v_i):
            continue
        pred = avoidance.crossing_prediction(cj, v_o, v_ref, r, eps)
        if pred.case:
            u_o = u_o + avoidance.u_o_moving(v_ref, pred.case, pred.miss, r, eps) / _sin_crossing(v_ref, v_o)
            omega = True
    if not omega:
        return Terms(fs, fa, fo, zero, v_nominal, False)
    if hold is not None and (hold[0] @ hold[0]) >= (u_o @ u_o):
        new_hold = hold
    else:
        new_hold = np.vstack([u_o, v_i])
    u_o = new_hold[0]
    # Δ_ii = Σ_j A_ij: the neighbours it follows now.
    v = avoidance.evasive_velocity(fs, float(len(x.neighbours)), u_o, P["alpha"], P["beta"])
    return Terms(fs, fa, fo, u_o, v, True, new_hold)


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
