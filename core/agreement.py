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

import functools
import math
from bisect import bisect_left
from dataclasses import dataclass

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


AUTO_ROTATION = 10.0  # a passage row's rotation when the operator left θ to the agents (|θ| <= π otherwise)
EXTENTS = ("circle", "across")  # how an agent measures the formation against a passage's width
NOISE_SIGMAS = 4.0  # an agent's margin: a sensed width or axis this many standard deviations off is noise
JUDGE_SIGMAS = 6.0  # the world's: a draw beyond the agents' margin (rare, but many are drawn) is still honest


@dataclass(frozen=True)
class Rule:
    """How agent i turns a sensed passage into its (σ_i, θ_i), and which values it takes.

    extent: "circle", the paper's: the diameter D of the circle about the leader through the
    offsets it knows, whatever θ is; "across": the extent of R(θ)δ across the passage's
    sensed axis, 2 max_j |n·R(θ)δ_j| (a rotation that lines the formation up with the
    passage then needs less contraction). noise: the standard deviation of its passage
    sensor (m for the width, rad for the axis), for the margins of `Rule.margin`.
    sigma_max: the largest σ any agent may hold (`sigma_limit`). tolerate: F, the number of
    lying communication neighbours tolerated (`trimmed_round`); 0 is the paper's max."""

    extent: str = "circle"
    noise: float = 0.0
    sigma_max: float = float("inf")
    tolerate: int = 0

    def margin(self, sigma: float, D: float, clearance: float, sigmas: float = NOISE_SIGMAS) -> tuple[float, float]:
        """(Δσ, Δθ): how far a proposal of σ for a passage of free width `clearance` (w - 2d)
        may lie from another agent's proposal for the same passage, by noise alone. The
        width is off by at most `NOISE_SIGMAS` ε: dσ = σ · 4ε / (w - 2d); across the axis,
        an axis off by 4ε rad moves the extent by up to 4ε D more. Zero without noise."""
        if self.noise == 0.0:
            return (0.0, 0.0)
        e = sigmas * self.noise
        room = max(clearance - e, 1e-9)
        extra = e * D / room if self.extent == "across" else 0.0
        return (sigma * e / room + extra, e)


DEFAULT_RULE = Rule()


def sigma_limit(offsets: np.ndarray, collision_distance: float) -> float:
    """σ_max: the σ at which the shrunk offsets δ/σ of two agents would lie closer than the
    collision distance (min over pairs of ||δ_i - δ_j|| / collision distance), at least 1.
    A bound on what Algorithm 1 may agree that needs no map: no passage makes an honest
    agent ask for more, so a larger σ heard is a lie (or a passage too narrow to pass)."""
    offsets = np.asarray(offsets, float)
    diff = offsets[:, None, :] - offsets[None, :, :]
    dist = np.sqrt((diff * diff).sum(axis=-1))
    dist = dist[~np.eye(len(offsets), dtype=bool)]
    return max(1.0, float(dist.min()) / collision_distance) if len(dist) else float("inf")


def admissible(value: tuple[float, float], sigma_max: float) -> str | None:
    """Why (σ, θ) is no value Algorithm 1 may hold, or None: finite, 1 <= σ <= σ_max,
    |θ| <= π. Applied to an agent's own proposal and to every value it hears; no map."""
    sigma, theta = value
    if not (math.isfinite(sigma) and math.isfinite(theta)):
        return f"(sigma, theta) = {value}: not finite"
    if not 1.0 <= sigma <= sigma_max * (1.0 + PAIR_TOLERANCE):
        return f"sigma = {sigma}: outside 1..{sigma_max:.6g} (sigma_max: the shrunk offsets would collide)"
    if not abs(theta) <= math.pi:
        return f"theta = {theta}: outside -pi..pi"
    return None


def extent_across(offsets: np.ndarray, axis: np.ndarray, theta: float) -> float:
    """2 max_j |n·R(θ)δ_j|: the width the rotated offsets take across a passage whose
    unit axis is `axis` (n its normal), about the leader on the axis."""
    normal = np.array([-axis[1], axis[0]])
    return 2.0 * float(np.abs(rotate(offsets[:, :2], theta) @ normal).max()) if len(offsets) else 0.0


AUTO_GRID = np.linspace(-np.pi / 2, np.pi / 2, 361)  # every 0.5°, ends included


def auto_rotation(offsets: np.ndarray, axis: np.ndarray) -> float:
    """θ in [-π/2, π/2] that minimises `extent_across` (rotation = "auto"): over a 0.5° grid
    and the angles that line each offset up with the axis; of equal extents (to 1e-12 m),
    the smallest |θ|, then the smallest θ. Deterministic: agents that sense the same axis
    and know the same offsets choose the same θ. Cached: without noise an agent asks the
    same every step."""
    offsets = np.ascontiguousarray(offsets, float)
    return _auto_rotation(offsets.tobytes(), offsets.shape, float(axis[0]), float(axis[1]))


@functools.lru_cache(maxsize=4096)
def _auto_rotation(raw: bytes, shape: tuple[int, ...], ax: float, ay: float) -> float:
    offsets = np.frombuffer(raw).reshape(shape)[:, :2]
    along = math.atan2(ay, ax)
    lined = [(along - math.atan2(o[1], o[0]) + math.pi / 2) % math.pi - math.pi / 2
             for o in offsets if o[0] or o[1]]
    th = np.array(sorted({*AUTO_GRID.tolist(), *lined, 0.0}))
    c, s = np.cos(th)[:, None], np.sin(th)[:, None]
    x, y = offsets[:, 0][None, :], offsets[:, 1][None, :]
    # n · R(θ)δ for every candidate θ (rows) and offset (columns), n = (-a_y, a_x)
    across = -ay * (c * x - s * y) + ax * (s * x + c * y)
    extent = np.round(2.0 * np.abs(across).max(axis=1), 12) if len(offsets) else np.zeros(len(th))
    best = np.lexsort((th, np.abs(th), extent))[0]
    return float(th[best])


def passage_proposal(passages: np.ndarray, D: float, d: float,
                     memory: dict[int, tuple], rule: Rule = DEFAULT_RULE,
                     offsets: np.ndarray | None = None) -> tuple[tuple[float, float], dict]:
    """(σ_i, θ_i) agent i proposes, and its updated memory of the passages it has seen.

    passages: (p, 8) rows [id, centre - s_i (2), unit axis (2), length, width, rotation],
    the passages sensed now (rotation `AUTO_ROTATION`: θ is the agents' to choose,
    `auto_rotation`). For a passage still to be passed, the formation must fit in the free
    width less d on each side (beyond d the walls exert no repulsion, eq. 8): σ = max(1,
    extent / (width - 2d)), with the extent the diameter D (`enclosing_diameter` of the
    offsets it knows) or, `rule.extent == "across"`, `extent_across` of those `offsets`;
    σ is capped at `rule.sigma_max`. θ is the passage's rotation. Of the passages still to
    be passed, the one whose (σ, θ) ranks highest (`rank`) is proposed, so the proposal is
    always one passage's pair (or `NO_PASSAGE`).

    A passage is passed, for good, once the agent is past its exit by D/2 + d, or out of
    its range after last seeing it behind; until then it is needed while sensed, and while
    out of range after last being seen ahead (a shrinking formation can fall back out of
    range before it enters). `memory` maps passage id to (passed, last along-axis distance
    to its centre, σ needed, θ, margin `Rule.margin`) and is returned updated: the same
    inputs give the same outputs, so the reference and the processes agree.
    """
    memory = dict(memory)
    seen = set()
    for row in passages:
        pid = int(row[0])
        seen.add(pid)
        along = float(row[1:3] @ row[3:5])  # > 0: the passage centre is ahead
        length, width, rotation = row[5], row[6], row[7]
        passed = memory.get(pid, (False,))[0] or along < -(0.5 * length + 0.5 * D + d)
        clearance = width - 2.0 * d
        theta = float(rotation)
        if rule.extent == "circle" and theta != AUTO_ROTATION:
            need = float(D / clearance)
        else:
            if offsets is None:
                raise ValueError("offsets: an extent across the passage needs the offsets the agent knows")
            if theta == AUTO_ROTATION:
                theta = auto_rotation(offsets, row[3:5])
            need = extent_across(offsets, row[3:5], theta) / clearance
        if need > rule.sigma_max:
            need = rule.sigma_max
        memory[pid] = (passed, along, need, theta, rule.margin(max(1.0, need), D, clearance))
    needed = []
    for pid, (passed, along, need, rotation, margin) in sorted(memory.items()):
        if not passed and pid not in seen and along < 0:
            passed = True
            memory[pid] = (passed, along, need, rotation, margin)
        if not passed:
            needed.append((max(1.0, need), rotation))
    return (max(needed, key=rank) if needed else NO_PASSAGE), memory


def margin_of(memory: dict, proposal: tuple[float, float]) -> tuple[float, float]:
    """The noise margin (`Rule.margin`) of the passage whose need `proposal` is; (0, 0) for
    `NO_PASSAGE` or a sensor without noise."""
    for passed, _, need, rotation, margin in memory.values():
        if not passed and (max(1.0, need), rotation) == proposal:
            return margin
    return (0.0, 0.0)


def within(a: tuple[float, float], b: tuple[float, float], margin: tuple[float, float]) -> bool:
    """Whether pairs a and b differ by no more than the noise `margin` (equal for no noise)."""
    return abs(a[0] - b[0]) <= margin[0] and abs(a[1] - b[1]) <= margin[1]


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
                 steps_since_last: int, retry_steps: int, passed_one: bool,
                 margin: tuple[float, float] = (0.0, 0.0)) -> bool:
    """Start an agreement when the agent's proposal ranks above the agreed pair (`rank`: a
    passage ahead), or, having passed a passage (`passed_one`), below it, and the last
    agreement is at least `retry_steps` old: a regrow is refused while any agent still
    needs the passage, so it is retried, not spammed. A proposal `within` the noise
    `margin` of the agreed pair asks for nothing new: noise alone never restarts
    Algorithm 1."""
    if within(proposal, agreed, margin):
        return False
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


def trimmed_round(own: tuple[float, float], received: dict[int, tuple[float, float]], tolerate: int,
                  need: tuple[float, float] = (1.0, 0.0),
                  margin: tuple[float, float] = (0.0, 0.0)) -> tuple[tuple[float, float], tuple[int, ...]]:
    """One round of Algorithm 1 that tolerates `tolerate` = F lying neighbours: the value
    kept and the neighbours whose values above it were discarded.

    F = 0: `max_round`. F >= 1, in the spirit of W-MSR (LeBlanc et al. 2013): a value above
    the agent's own is taken only when at least F + 1 distinct neighbours report that very
    pair, or when the agent senses the passage itself and the value is `within` its noise
    `margin` of its own `need` (its proposal). With at most F liars among its neighbours,
    a value taken was then held by an honest neighbour or is the agent's own sensing: no
    honest agent holds a σ above the largest honest proposal, or a θ no honest agent
    proposed."""
    if tolerate <= 0:
        return max_round(own, list(received.values())), ()
    count: dict[tuple[float, float], int] = {}
    for v in received.values():
        count[v] = count.get(v, 0) + 1
    kept = own
    for v, c in count.items():
        if rank(v) > rank(kept) and (c >= tolerate + 1 or (need != NO_PASSAGE and within(v, need, margin))):
            kept = v
    discarded = tuple(sorted(j for j, v in received.items() if rank(v) > rank(kept)))
    return kept, discarded


def algorithm1(values: dict[int, tuple[float, float]], neighbours: dict[int, tuple[int, ...]],
               rounds: int, tolerate: int = 0,
               margins: dict[int, tuple[float, float]] | None = None) -> list[dict[int, tuple[float, float]]]:
    """Algorithm 1 run synchronously over all agents (the in-process reference): the values
    held after each round, rounds 0..`rounds`. With `tolerate` = F >= 1, each round is
    `trimmed_round`, each agent's need its value of round 0 and its margin from `margins`."""
    history = [dict(values)]
    for _ in range(rounds):
        prev = history[-1]
        if tolerate <= 0:
            history.append({i: max_round(prev[i], [prev[j] for j in neighbours[i]]) for i in prev})
        else:
            history.append({i: trimmed_round(prev[i], {j: prev[j] for j in neighbours[i]}, tolerate, values[i],
                                             (margins or {}).get(i, (0.0, 0.0)))[0] for i in prev})
    return history


PAIR_TOLERANCE = 1e-9  # relative, on σ: see `Pairs`


Band = tuple[int, float | None, float, float, float]  # (passage, θ or None for any, σ low, σ high, θ slack)


def passage_pairs(passages: list[tuple[float, float, tuple[float, ...]]], offsets: np.ndarray, d: float,
                  rule: Rule = DEFAULT_RULE) -> tuple[dict[tuple[float, float], int | None], list[Band]]:
    """Every (σ, θ) an honest agent can hold in a run, each with the passage it comes from:
    the judge's map (the world's; no agent holds it).

    passages: (width, rotation, axis) of each passage, in the scenario's order (rotation
    `AUTO_ROTATION` for "auto"); offsets: every agent's δ. The extent an agent computes
    from the offsets it knows is one agent j's own (2 ||δ_j||, or 2 |n·R(θ)δ_j| across),
    so those of each agent cover every subset; every round's value is the max of
    proposals, so one of them. Returns the exact pairs, each mapped to the first passage
    that implies it (None for `NO_PASSAGE`), and the bands that noise or "auto" widen
    them to (`Rule.margin`): a pair in a band is as legitimate as an exact one."""
    offsets = np.asarray(offsets, float)
    out: dict[tuple[float, float], int | None] = {NO_PASSAGE: None}
    bands: list[Band] = []
    circle = [2.0 * float(np.sqrt(o @ o)) for o in offsets]
    for p, (width, rotation, axis) in enumerate(passages):
        clearance = width - 2.0 * d
        unit = np.asarray(axis, float) / np.linalg.norm(axis)
        if rotation == AUTO_ROTATION:  # θ depends on which offsets an agent knows: any |θ| <= π/2
            top = max(1.0, min(rule.sigma_max, max(extent_across(offsets, unit, th) for th in AUTO_GRID) / clearance))
            dsigma, dtheta = rule.margin(top, max(circle), clearance, JUDGE_SIGMAS)
            bands.append((p, None, 1.0, top + dsigma, math.pi / 2 + dtheta))
            continue
        for j, o in enumerate(offsets):
            D = circle[j]
            if rule.extent == "circle":
                need = float(D / clearance)
            else:
                need = extent_across(o[None], unit, float(rotation)) / clearance
            sigma = max(1.0, min(rule.sigma_max, need))
            out.setdefault((sigma, float(rotation)), p)
            if rule.noise:
                dsigma, dtheta = rule.margin(sigma, D, clearance, JUDGE_SIGMAS)
                bands.append((p, float(rotation), sigma - dsigma, sigma + dsigma, 0.0))
    return out, bands


class Pairs:
    """The (σ, θ) of `passage_pairs` as a lookup: `passage(value)` is the passage a pair
    comes from (None for `NO_PASSAGE`), or raises KeyError for a pair no passage implies.

    θ must match exactly (it is the scenario's number, copied); σ within `PAIR_TOLERANCE`
    relative: it is the same expression of the same numbers, so it matches to the bit, but
    a sum of squares in another order (another numpy, another machine) may differ in the
    last bits. Far below any shape that matters (1e-9 of a formation's size is nanometres),
    far above rounding (1e-16). A lookup costs a dict hit, else a bisection on σ."""

    def __init__(self, pairs: dict[tuple[float, float], int | None], bands: tuple[Band, ...] | list[Band] = ()):
        self.pairs = dict(pairs)
        self.sorted = sorted(self.pairs)  # by σ, then θ
        self.bands = list(bands)  # `passage_pairs`: what noise and "auto" make legitimate too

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
        for p, th, low, high, slack in self.bands:
            if low * (1.0 - PAIR_TOLERANCE) <= sigma <= high * (1.0 + PAIR_TOLERANCE) and (
                    abs(theta) <= slack if th is None else abs(theta - th) <= slack):
                return p
        raise KeyError(value)

    def allows(self, value: tuple[float, float]) -> bool:
        try:
            self.passage(value)
            return True
        except KeyError:
            return False
