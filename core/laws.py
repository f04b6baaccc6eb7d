"""The paper's follower control laws, eq. (4)-(8), as pure functions of numpy arrays.

Conventions: m is the dimension (2 or 3); an agent sees its neighbours as relative
positions `rel[j] = s_j - s_i`, shape (k, m); sign() acts per coordinate.

Sign reading (../shared/paper/NOTES.md, note 1): eq. (5) is printed with a minus, which
drives x_i to the mirror image x_1 - δ_i. We take u_i = +Σ_j A_ij (δ_i - δ_j), so that
F_s,i = 0 exactly when x_i = x_1 + δ_i.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np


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


class FollowerTerms(NamedTuple):
    """The terms of a follower's law at one step, each shape (m,)."""

    F_s: np.ndarray
    f_a: np.ndarray
    f_o: np.ndarray
    v: np.ndarray


def follower_velocity(
    law: str,
    alpha: float,
    beta: float,
    d: float,
    A_i: np.ndarray,
    rel_neighbours: np.ndarray,
    u_i: np.ndarray,
    rel_proximity: np.ndarray,
    rel_obstacles: np.ndarray,
) -> FollowerTerms:
    """A follower's command: eq. (6) for law "eq6", eq. (7) for law "eq7"."""
    fs = F_s(A_i, rel_neighbours, u_i)
    m = fs.shape[0]
    if law == "eq6":
        zero = np.zeros(m)
        return FollowerTerms(fs, zero, zero, finite_time(fs, alpha, beta))
    if law == "eq7":
        fa = f_a(rel_proximity, d)
        fo = f_o(rel_obstacles, d) if len(rel_obstacles) else np.zeros(m)
        return FollowerTerms(fs, fa, fo, finite_time(fs + fa + fo, alpha, beta))
    raise ValueError(f"law: expected 'eq6' or 'eq7', got {law!r}")
