"""Single-integrator kinematics (eq. 1) and what each agent can sense. Pure functions."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np


def euler_step(s: np.ndarray, v: np.ndarray, dt: float) -> np.ndarray:
    """s(k+1) = s(k) + dt v(k), explicit Euler on eq. (1). s, v: (n, m)."""
    return s + dt * v


class Sensed(NamedTuple):
    """What one agent senses at one step, every position relative to the agent."""

    rel_neighbours: np.ndarray  # (k, m): s_j - s_i for j in N_i, sorted by id
    proximity: tuple[int, ...]  # indices (rows of s) of the agents within range d
    rel_proximity: np.ndarray  # (p, m)
    rel_obstacles: np.ndarray  # (q, m): closest point of each convex obstacle within d


def sense(s: np.ndarray, i: int, neighbours: np.ndarray, d: float) -> Sensed:
    """Agent i's sensing: relative positions of its out-neighbours, and of every other agent
    within distance d (the proximity sensor that eq. (7)-(8) needs). Indices are rows of s."""
    rel = s - s[i]
    dist = np.sqrt((rel * rel).sum(axis=1))
    near = np.flatnonzero(dist <= d)
    near = near[near != i]
    m = s.shape[1]
    return Sensed(rel[neighbours], tuple(int(j) for j in near), rel[near], np.zeros((0, m)))


def sense_all(s: np.ndarray, neighbours: list[np.ndarray], d: float) -> list[Sensed]:
    """`sense(s, i, neighbours[i], d)` for every row i at once: one (n, n, m) difference
    instead of n. Each value is computed by the same operations as in `sense`, so the
    results are identical to the last bit."""
    rel = s[None, :, :] - s[:, None, :]  # rel[i, j] = s_j - s_i
    dist = np.sqrt((rel * rel).sum(axis=2))
    near = dist <= d
    np.fill_diagonal(near, False)
    m = s.shape[1]
    no_obstacles = np.zeros((0, m))
    out = []
    for i, nb in enumerate(neighbours):
        idx = np.flatnonzero(near[i])
        out.append(Sensed(rel[i][nb], tuple(idx.tolist()), rel[i][idx], no_obstacles))
    return out
