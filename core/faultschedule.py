"""The fault schedule in steps: which faults are active at step k, when each starts and
ends, and which sensing measurements are cut (A_ij = 0 in eq. 4). Pure: the world node and
the in-process reference both ask it.

A fault with `at` and `duration` is active for steps k with k0 <= k < k1, where
k0 = round(at / dt) and k1 = round((at + duration) / dt): in lockstep, step k is the step
from t_k to t_k + dt.
"""

from __future__ import annotations

import math
from typing import NamedTuple

NEVER = 1 << 62  # the end step of a fault that lasts to the end of the run


class Transition(NamedTuple):
    number: int  # the fault's position in the schedule (not `index`: that hides tuple.index)
    fault: object  # scenario.Fault
    phase: str  # "start" or "end"


def window(fault, dt: float) -> tuple[int, int]:
    """(k0, k1): the fault is active for k0 <= k < k1."""
    k0 = int(round(fault.at / dt))
    k1 = int(round(fault.end / dt)) if math.isfinite(fault.end) else NEVER
    return k0, max(k1, k0 + 1)


def _cut_pairs(fault, ids: tuple[int, ...]) -> frozenset[tuple[int, int]]:
    """The (i, j) a drop-link or partition cuts: i loses j."""
    if fault.kind == "drop-link":
        i, j = fault.link
        return frozenset({(i, j)} if fault.directed else {(i, j), (j, i)})
    inside = set(fault.agents)
    return frozenset((a, b) for a in ids for b in ids if (a in inside) != (b in inside))


def sensing_pairs(fault, ids: tuple[int, ...]) -> frozenset[tuple[int, int]]:
    """The (i, j) for which i no longer senses j while `fault` is active."""
    return _cut_pairs(fault, ids) if fault.sensing else frozenset()


def comm_pairs(fault, ids: tuple[int, ...]) -> frozenset[tuple[int, int]]:
    """The (i, j) for which i loses every message from j while `fault` is active (the
    drop-link and partition faults of the comm layer; loss and delay are random or timed)."""
    return _cut_pairs(fault, ids) if fault.comm and fault.kind in ("drop-link", "partition") else frozenset()


class FaultSchedule:
    def __init__(self, faults, dt: float, ids: tuple[int, ...]):
        self.dt, self.ids = dt, tuple(ids)
        self.faults: list = []
        self.windows: list[tuple[int, int]] = []
        self.pairs: list[frozenset] = []
        self.comm: list[frozenset] = []
        for f in faults:
            self.add(f)

    def add(self, fault) -> int:
        """Append a fault (e.g. one injected live); returns its index."""
        self.faults.append(fault)
        self.windows.append(window(fault, self.dt))
        self.pairs.append(sensing_pairs(fault, self.ids))
        self.comm.append(comm_pairs(fault, self.ids))
        return len(self.faults) - 1

    def active(self, k: int) -> list:
        return [f for f, (k0, k1) in zip(self.faults, self.windows) if k0 <= k < k1]

    def transitions(self, k: int) -> list[Transition]:
        """The faults that start or end at step k (ends first)."""
        ends = [Transition(n, f, "end") for n, (f, (_, k1)) in enumerate(zip(self.faults, self.windows)) if k1 == k]
        starts = [Transition(n, f, "start") for n, (f, (k0, _)) in enumerate(zip(self.faults, self.windows)) if k0 == k]
        return ends + starts

    def _cut(self, layer: list[frozenset], k: int) -> frozenset[tuple[int, int]]:
        cut: set[tuple[int, int]] = set()
        for pairs, (k0, k1) in zip(layer, self.windows):
            if pairs and k0 <= k < k1:
                cut |= pairs
        return frozenset(cut)

    def sensing_cut(self, k: int) -> frozenset[tuple[int, int]]:
        """Every (i, j) with i not sensing j at step k."""
        return self._cut(self.pairs, k)

    def comm_cut(self, k: int) -> frozenset[tuple[int, int]]:
        """Every (i, j) with i losing j's messages at step k (drop-link and partition)."""
        return self._cut(self.comm, k)

    def killed(self, k: int) -> set[int]:
        """Agents inside a `kill` window at step k."""
        return {f.agent for f in self.active(k) if f.kind == "kill"}


def sensed(agent: int, neighbours: tuple[int, ...], cut: frozenset) -> tuple[int, ...]:
    """The part of N_i that agent i still senses."""
    return tuple(j for j in neighbours if (agent, j) not in cut)
