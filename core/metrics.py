"""Run metrics: minimum inter-agent distance, formation error, convergence time. Pure."""

from __future__ import annotations

import numpy as np

from formation_swarm.core.geometry import coordinate_norms


def pairwise_distances(s: np.ndarray) -> np.ndarray:
    """||s_i - s_j|| for all pairs, (n, n), with +inf on the diagonal."""
    diff = s[:, None, :] - s[None, :, :]
    dist = np.sqrt((diff * diff).sum(axis=2))
    np.fill_diagonal(dist, np.inf)
    return dist


def min_distance(s: np.ndarray) -> tuple[float, int, int]:
    """The smallest inter-agent distance and the pair (row indices, a < b) it belongs to."""
    dist = pairwise_distances(s)
    a, b = np.unravel_index(int(np.argmin(dist)), dist.shape)
    return float(dist[a, b]), int(min(a, b)), int(max(a, b))


def formation_error(s: np.ndarray, delta: np.ndarray, edges: np.ndarray) -> float:
    """Σ over sensing edges (i, j) of ||(s_i - s_j) - (δ_i - δ_j)||, the paper's Fig. 3-4
    "sum of the 2-norm of the relative position error between neighbours". edges: (E, 2).

    delta may be (n, m), or (E, 2, m) with the offsets of each edge's ends as agent i
    sees them (scaled and rotated by the σ, θ agent i applies: eq. 9-10)."""
    i, j = edges[:, 0], edges[:, 1]
    if delta.ndim == 3:
        e = (s[i] - s[j]) - (delta[:, 0] - delta[:, 1])
    else:
        e = (s[i] - s[j]) - (delta[i] - delta[j])
    return float(np.sqrt((e * e).sum(axis=1)).sum())


def chattering_band(n_edges: int, dim: int, beta: float, f_max: float, dt: float) -> float:
    """The band the formation error settles to under β sign(·) with a fixed step.

    In steady state each follower coordinate overshoots by at most (β + f_max) dt per
    step, so one edge's error is at most 2 sqrt(m) (β + f_max) dt; we allow twice that
    for followers that sense other followers (NOTES.md, numerical remarks).
    """
    return 4.0 * np.sqrt(dim) * (beta + f_max) * dt * n_edges


def convergence_time(t: np.ndarray, error: np.ndarray, band: float) -> float | None:
    """First time the error enters the band and stays there; None if it never settles."""
    outside = np.flatnonzero(error > band)
    if len(outside) == 0:
        return float(t[0])
    last = outside[-1]
    if last + 1 >= len(t):
        return None
    return float(t[last + 1])


def remark2_bound(start: np.ndarray, delta: np.ndarray, leader: int, beta: float, f_max: float) -> float:
    """Remark 2: t ≤ max_i |x_i(0) - x_1(0) - δ_i| / (β - f_max), maximised over coordinates.

    The paper prints u_xi where we take δ_i, the desired position relative to the leader
    (docs/glossary.md, "Remark 2"): u_xi of eq. (5) is a degree-weighted sum of offset
    differences, not a position. On Fig. 3 this gives 0.8 s; the literal reading 1.8 s.
    """
    e0 = start - start[leader] - (delta - delta[leader])
    return float(np.max(np.abs(e0)) / (beta - f_max))


def min_distances(S: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """`min_distance` for each state of S (k, n, m) at once: values (k,) and the pairs'
    rows a < b, (k,) each; the same operations, so the same values to the last bit.

    Only the pairs a < b are computed: (s_b - s_a)^2 equals (s_a - s_b)^2 exactly, and the
    first minimum of the full matrix in row order is always an upper-triangle entry.
    """
    return closest_pairs(*pair_distances(S))


def closest_pairs(dist: np.ndarray, ia: np.ndarray, ib: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """From `pair_distances`: each state's smallest distance (k,) and its pair's rows a < b
    (the first minimum in `np.triu_indices` order)."""
    at = np.argmin(dist, axis=1)
    return dist[np.arange(len(dist)), at], ia[at], ib[at]


def pair_distances(S: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """||s_a - s_b|| for every pair a < b of every state of S (k, n, m): (k, P), and the
    pairs' rows a and b, (P,) each, in `np.triu_indices` order. Agent a against the slice
    of those after it, one a at a time: no gathered copies of the positions, 2-3 times
    faster than indexing by the pairs from 50 agents on."""
    k, n, _ = S.shape
    ia, ib = np.triu_indices(n, 1)
    X = np.ascontiguousarray(np.moveaxis(S, 2, 0))  # (m, k, n): coordinates first
    out = np.empty((k, len(ia)))
    at = 0
    for a in range(n - 1):  # pairs (a, a+1 .. n-1), the next n-1-a columns of triu order
        out[:, at:at + n - 1 - a] = coordinate_norms(X[:, :, a:a + 1] - X[:, :, a + 1:])
        at += n - 1 - a
    return out, ia, ib


def diverged(errors: np.ndarray, delta: np.ndarray, edges: np.ndarray, factor: float = 10.0) -> tuple[bool, float]:
    """Whether the formation flew apart: the last formation error is not finite or exceeds
    `factor` times the larger of the first error and the formation's own size (Σ over
    sensing edges of ||δ_i - δ_j||). Returns (diverged, the limit)."""
    i, j = edges[:, 0], edges[:, 1]
    size = float(np.sqrt(((delta[i] - delta[j]) ** 2).sum(axis=1)).sum())
    limit = factor * max(float(errors[0]), size)
    last = float(errors[-1])
    return (not np.isfinite(last)) or last > limit, limit


def formation_errors(S: np.ndarray, delta: np.ndarray, edges: np.ndarray) -> np.ndarray:
    """`formation_error` for each state of S (k, n, m) at once, (k,), with the same delta
    ((n, m) or (E, 2, m)) for all. The sum over edges is taken row by row: numpy sums a 2-D
    array's rows in another order than a 1-D array, and the values must equal
    `formation_error`'s to the last bit."""
    i, j = edges[:, 0], edges[:, 1]
    e = (S[:, i] - S[:, j]) - ((delta[:, 0] - delta[:, 1]) if delta.ndim == 3 else (delta[i] - delta[j]))
    norms = coordinate_norms(np.moveaxis(e, 2, 0))  # (k, E)
    return np.array([row.sum() for row in norms])
