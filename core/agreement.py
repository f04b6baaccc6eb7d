"""Sec. 3.2: scaling and rotating the formation to pass a narrow passage. Pure functions.

Algorithm 1 is max-consensus over the undirected communication graph: every round each
agent keeps the max of its own value and its neighbours'; after L_G rounds (the graph's
diameter) all agree (Proposition 1). σ and θ are agreed together, each by its own max.
"""

from __future__ import annotations

import numpy as np


def rotate(delta: np.ndarray, theta: float) -> np.ndarray:
    """δ_Rot = R(θ) δ, eq. (10) without the printed leading minus (NOTES.md note 2).

    delta: (..., m). In 3D the rotation is about the z axis.
    """
    delta = np.asarray(delta, float)
    if theta == 0.0:
        return delta.copy()
    c, s = np.cos(theta), np.sin(theta)
    out = delta.copy()
    out[..., 0] = c * delta[..., 0] - s * delta[..., 1]
    out[..., 1] = s * delta[..., 0] + c * delta[..., 1]
    return out


def enclosing_diameter(offsets: np.ndarray) -> float:
    """Diameter of the circle about the leader that holds the given offsets: 2 max ||δ_j||.

    An agent knows only its own and its sensed neighbours' offsets, so its estimate can be
    smaller than the true formation's; max-consensus takes the largest estimate."""
    offsets = np.asarray(offsets, float)
    return 2.0 * float(np.sqrt((offsets * offsets).sum(axis=1)).max()) if len(offsets) else 0.0


def passage_proposal(passages: np.ndarray, offsets: np.ndarray, d: float,
                     memory: dict[int, tuple[float, float, float]]) -> tuple[tuple[float, float], dict]:
    """(σ_i, θ_i) agent i proposes, and its updated memory of the passages it has seen.

    passages: (p, 8) rows [id, centre - s_i (2), unit axis (2), length, width, rotation],
    the passages sensed now. For a passage still to be passed, the formation's diameter D
    must fit in the free width less d on each side (beyond d the walls exert no repulsion,
    eq. 8): σ_i = D / (width - 2d); θ_i is the passage's rotation.

    A passage is passed, for good, once the agent is past its exit by D/2 + d, or out of
    its range after last seeing it behind; until then it is needed while sensed, and while
    out of range after last being seen ahead (a shrinking formation can fall back out of
    range before it enters). `memory` maps passage id to (passed, last along-axis distance
    to its centre, σ needed, θ) and is returned updated: the same inputs give the same
    outputs, so the reference and the processes agree.
    """
    D = enclosing_diameter(offsets)
    memory = dict(memory)
    seen = set()
    for row in passages:
        pid = int(row[0])
        seen.add(pid)
        along = float(row[1:3] @ row[3:5])  # > 0: the passage centre is ahead
        length, width, rotation = row[5], row[6], row[7]
        passed = memory.get(pid, (False,))[0] or along < -(0.5 * length + 0.5 * D + d)
        memory[pid] = (passed, along, D / (width - 2.0 * d), float(rotation))
    sigma, theta = 1.0, 0.0
    for pid, (passed, along, need, rotation) in list(memory.items()):
        if not passed and pid not in seen and along < 0:
            passed = True
            memory[pid] = (passed, along, need, rotation)
        if not passed:
            sigma, theta = max(sigma, need), max(theta, rotation)
    return (sigma, theta), memory


RETRY_SECONDS = 0.25  # simulated time between attempts to regrow the formation after a passage


def retry_steps(dt: float) -> int:
    """`RETRY_SECONDS` in steps of dt (at least one): the `retry_steps` of `should_start`."""
    return max(1, int(round(RETRY_SECONDS / dt)))


def should_start(proposal: tuple[float, float], agreed: tuple[float, float],
                 steps_since_last: int, retry_steps: int, passed_one: bool) -> bool:
    """Start an agreement when the agent needs more than agreed (a passage ahead), or, having
    passed a passage (`passed_one`), less, and the last agreement is at least `retry_steps`
    old: a regrow is refused while any agent still needs the passage, so it is retried,
    not spammed."""
    more = proposal[0] > agreed[0] or proposal[1] > agreed[1]
    less = proposal[0] < agreed[0] or proposal[1] < agreed[1]
    return more or (less and passed_one and steps_since_last >= retry_steps)


def passed_any(memory: dict) -> bool:
    """Whether the agent has passed any passage it remembers (see `passage_proposal`)."""
    return any(entry[0] for entry in memory.values())


def max_round(own: tuple[float, float], received: list[tuple[float, float]]) -> tuple[float, float]:
    """One round of Algorithm 1 at one agent: the max over itself and its neighbours."""
    values = [own, *received]
    return max(v[0] for v in values), max(v[1] for v in values)


def algorithm1(values: dict[int, tuple[float, float]], neighbours: dict[int, tuple[int, ...]],
               rounds: int) -> list[dict[int, tuple[float, float]]]:
    """Algorithm 1 run synchronously over all agents (the in-process reference): the values
    held after each round, rounds 0..`rounds`."""
    history = [dict(values)]
    for _ in range(rounds):
        prev = history[-1]
        history.append({i: max_round(prev[i], [prev[j] for j in neighbours[i]]) for i in prev})
    return history
