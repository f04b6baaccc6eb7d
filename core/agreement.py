"""Sec. 3.2: scaling and rotating the formation to pass a narrow passage. Pure functions.

Algorithm 1 is max-consensus over the undirected communication graph: every round each
agent keeps the max of its own value and its neighbours'; after L_G rounds (the graph's
diameter) all agree (Proposition 1).

σ and θ are agreed together, as one pair, by the max of one total order (`rank`): the pair
with the largest σ wins; on equal σ, the larger turn |θ|, then the larger θ. The agreed
pair is therefore always one agent's proposal, i.e. one passage's (σ, θ) or (1, 0) for
none: a rotation is never mixed from two passages, and a negative θ is applied as well as
a positive one (a max over θ alone would never leave 0 for a negative θ). The paper agrees
only on σ and says θ is agreed "the same way"; this is our reading.
"""

from __future__ import annotations

from bisect import bisect_left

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


def passage_proposal(passages: np.ndarray, D: float, d: float,
                     memory: dict[int, tuple[bool, float, float, float]]) -> tuple[tuple[float, float], dict]:
    """(σ_i, θ_i) agent i proposes, and its updated memory of the passages it has seen.

    passages: (p, 8) rows [id, centre - s_i (2), unit axis (2), length, width, rotation],
    the passages sensed now. For a passage still to be passed, the formation's diameter D
    (`enclosing_diameter` of the offsets the agent knows) must fit in the free width less
    d on each side (beyond d the walls exert no repulsion, eq. 8): σ = max(1, D / (width -
    2d)); θ is the passage's rotation. Of the passages
    still to be passed, the one whose (σ, θ) ranks highest (`rank`) is proposed, so the
    proposal is always one passage's pair (or `NO_PASSAGE`).

    A passage is passed, for good, once the agent is past its exit by D/2 + d, or out of
    its range after last seeing it behind; until then it is needed while sensed, and while
    out of range after last being seen ahead (a shrinking formation can fall back out of
    range before it enters). `memory` maps passage id to (passed, last along-axis distance
    to its centre, σ needed, θ) and is returned updated: the same inputs give the same
    outputs, so the reference and the processes agree.
    """
    memory = dict(memory)
    seen = set()
    for row in passages:
        pid = int(row[0])
        seen.add(pid)
        along = float(row[1:3] @ row[3:5])  # > 0: the passage centre is ahead
        length, width, rotation = row[5], row[6], row[7]
        passed = memory.get(pid, (False,))[0] or along < -(0.5 * length + 0.5 * D + d)
        memory[pid] = (passed, along, float(D / (width - 2.0 * d)), float(rotation))
    needed = []
    for pid, (passed, along, need, rotation) in sorted(memory.items()):
        if not passed and pid not in seen and along < 0:
            passed = True
            memory[pid] = (passed, along, need, rotation)
        if not passed:
            needed.append((max(1.0, need), rotation))
    return (max(needed, key=rank) if needed else NO_PASSAGE), memory


NO_PASSAGE = (1.0, 0.0)  # (σ, θ) with no passage to pass: the offsets as given


def rank(value: tuple[float, float]) -> tuple[float, float, float]:
    """The order of (σ, θ) proposals in Algorithm 1's max (see the module docstring): by σ,
    then |θ|, then θ. It is a total order on pairs, so the max over any set of proposals is
    one of them."""
    sigma, theta = value
    return (sigma, abs(theta), theta)


RETRY_SECONDS = 0.25  # simulated time between attempts to regrow the formation after a passage


def retry_steps(dt: float) -> int:
    """`RETRY_SECONDS` in steps of dt (at least one): the `retry_steps` of `should_start`."""
    return max(1, int(round(RETRY_SECONDS / dt)))


def should_start(proposal: tuple[float, float], agreed: tuple[float, float],
                 steps_since_last: int, retry_steps: int, passed_one: bool) -> bool:
    """Start an agreement when the agent's proposal ranks above the agreed pair (`rank`: a
    passage ahead), or, having passed a passage (`passed_one`), below it, and the last agreement is at least `retry_steps`
    old: a regrow is refused while any agent still needs the passage, so it is retried,
    not spammed."""
    more = rank(proposal) > rank(agreed)
    less = rank(proposal) < rank(agreed)
    return more or (less and passed_one and steps_since_last >= retry_steps)


def passed_any(memory: dict) -> bool:
    """Whether the agent has passed any passage it remembers (see `passage_proposal`)."""
    return any(entry[0] for entry in memory.values())


def max_round(own: tuple[float, float], received: list[tuple[float, float]]) -> tuple[float, float]:
    """One round of Algorithm 1 at one agent: the max over itself and its neighbours, in the
    order of `rank` (the first of equal pairs)."""
    sigma, theta = max([own, *received], key=rank)
    return sigma, theta


def algorithm1(values: dict[int, tuple[float, float]], neighbours: dict[int, tuple[int, ...]],
               rounds: int) -> list[dict[int, tuple[float, float]]]:
    """Algorithm 1 run synchronously over all agents (the in-process reference): the values
    held after each round, rounds 0..`rounds`."""
    history = [dict(values)]
    for _ in range(rounds):
        prev = history[-1]
        history.append({i: max_round(prev[i], [prev[j] for j in neighbours[i]]) for i in prev})
    return history


PAIR_TOLERANCE = 1e-9  # relative, on σ: see `Pairs`


def passage_pairs(passages: list[tuple[float, float]], diameters: list[float], d: float) -> dict[tuple[float, float], int | None]:
    """Every (σ, θ) an agent can hold in a run, each with the passage it comes from.

    passages: (width, rotation) of each passage, in the scenario's order; diameters: every
    D an agent may compute (`enclosing_diameter` of the offsets it knows is 2 ||δ_j|| of
    one of them, so 2 ||δ_j|| of each agent j covers every subset). A proposal is
    `NO_PASSAGE` or, for one passage, max(1, D / (width - 2d)) with its rotation, computed
    as `passage_proposal` does; every round's value is the max of proposals, so one of them.
    Maps each pair to the first passage that implies it (None for `NO_PASSAGE`)."""
    out: dict[tuple[float, float], int | None] = {NO_PASSAGE: None}
    for p, (width, rotation) in enumerate(passages):
        for D in diameters:
            out.setdefault((max(1.0, float(D / (width - 2.0 * d))), float(rotation)), p)
    return out


class Pairs:
    """The (σ, θ) of `passage_pairs` as a lookup: `passage(value)` is the passage a pair
    comes from (None for `NO_PASSAGE`), or raises KeyError for a pair no passage implies.

    θ must match exactly (it is the scenario's number, copied); σ within `PAIR_TOLERANCE`
    relative: it is the same expression of the same numbers, so it matches to the bit, but
    a sum of squares in another order (another numpy, another machine) may differ in the
    last bits. Far below any shape that matters (1e-9 of a formation's size is nanometres),
    far above rounding (1e-16). A lookup costs a dict hit, else a bisection on σ."""

    def __init__(self, pairs: dict[tuple[float, float], int | None]):
        self.pairs = dict(pairs)
        self.sorted = sorted(self.pairs)  # by σ, then θ

    def passage(self, value: tuple[float, float]) -> int | None:
        value = (float(value[0]), float(value[1]))
        if value in self.pairs:
            return self.pairs[value]
        sigma, theta = value
        if not (sigma == sigma and theta == theta):  # NaN
            raise KeyError(value)
        at = bisect_left(self.sorted, (sigma * (1.0 - PAIR_TOLERANCE), -float("inf")))
        while at < len(self.sorted) and self.sorted[at][0] <= sigma * (1.0 + PAIR_TOLERANCE):
            if self.sorted[at][1] == theta:
                return self.pairs[self.sorted[at]]
            at += 1
        raise KeyError(value)

    def allows(self, value: tuple[float, float]) -> bool:
        try:
            self.passage(value)
            return True
        except KeyError:
            return False
