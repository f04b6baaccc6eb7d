"""The leader's velocity f(t), eq. (3). Known only to the leader process.

Pure functions of numbers and arrays; `leader` is any object with the fields of
`scenario.Leader`.
"""

from __future__ import annotations

import numpy as np


def sine_velocity(t: float, velocity: np.ndarray, amplitude: np.ndarray, omega: float) -> np.ndarray:
    """f(t) for s_1(t) = s_1(0) + velocity t + amplitude sin(omega t), eq. (3)."""
    return np.asarray(velocity, float) + np.asarray(amplitude, float) * (omega * np.cos(omega * t))


def waypoint_legs(start: np.ndarray, waypoints: np.ndarray, speed: float) -> tuple[np.ndarray, np.ndarray]:
    """Straight legs start -> w_1 -> ... -> w_w at constant speed.

    Returns (t_end, velocity): leg k is driven with `velocity[k]` until `t_end[k]`.
    Zero-length legs are dropped.
    """
    points = np.vstack([np.asarray(start, float), np.asarray(waypoints, float)])
    steps = np.diff(points, axis=0)
    lengths = np.linalg.norm(steps, axis=1)
    keep = lengths > 0
    steps, lengths = steps[keep], lengths[keep]
    velocity = speed * steps / lengths[:, None] if len(lengths) else np.zeros((0, points.shape[1]))
    return np.cumsum(lengths / speed), velocity


def waypoint_velocity(t: float, t_end: np.ndarray, velocity: np.ndarray) -> np.ndarray:
    """f(t) on straight legs (Sec. 3.3); zero after the last waypoint."""
    k = int(np.searchsorted(t_end, t, side="right"))
    if k >= len(t_end):
        return np.zeros(velocity.shape[1])
    return velocity[k].copy()


def leader_speed_bound(leader, start) -> float:
    """f_max = max over t and coordinates of |f(t)| (Theorem 1, Remark 2)."""
    if leader.trajectory == "sine":
        v = np.abs(np.asarray(leader.velocity, float))
        a = np.abs(np.asarray(leader.amplitude, float) * leader.omega)
        return float(np.max(v + a))
    _, velocity = waypoint_legs(np.asarray(start, float), np.array(leader.waypoints, float), leader.speed)
    return float(np.max(np.abs(velocity))) if len(velocity) else 0.0


def leader_speed_norm_bound(leader, start) -> float:
    """max over t of ||f(t)||, the leader's largest speed (2-norm). For the sinusoid,
    ||v + a ω cos(ωt)||² is convex in cos(ωt), so the largest value is at cos = ±1."""
    if leader.trajectory == "sine":
        v = np.asarray(leader.velocity, float)
        a = np.asarray(leader.amplitude, float) * leader.omega
        return float(max(np.linalg.norm(v + a), np.linalg.norm(v - a)))
    _, velocity = waypoint_legs(np.asarray(start, float), np.array(leader.waypoints, float), leader.speed)
    return float(np.linalg.norm(velocity, axis=1).max()) if len(velocity) else 0.0
