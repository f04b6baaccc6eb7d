"""Bounded, windowed containers for what an agent's neighbours send ahead of time: the
round values of Algorithm 1 (`RoundInbox`, used by `core.consensus.MaxConsensus`) and the
notices of Algorithm 2 (`NoticeBox`). A neighbour may put any number of well-formed
messages on its own keys (docs/security.md); these keep, of them, only what lies within a
window of this agent's step and at most a few instances or steps per sender, with
O(log n) work per message and per step, so a flood costs a receiver a bounded amount of
memory and CPU. Pure: no clock, no middleware.
"""

from __future__ import annotations

import heapq
from bisect import bisect_left, insort
from dataclasses import dataclass
from typing import Generic, TypeVar

WINDOW = "window"  # the kinds under which a dropped message is counted (per sender)
FULL = "full"

PER_SENDER = 8  # instances (rounds) or steps (notices) kept per sender: a neighbour that
# follows the protocol has values in one instance, two while it gives way to an older one,
# and one notice pending at a time (it waits for the acks of each)


@dataclass(frozen=True)
class Window:
    """Steps (or instances, named by their step) this agent keeps messages of: from
    `behind` before its own step to `ahead` after it (docs/security.md says why each)."""

    behind: int
    ahead: int

    def __post_init__(self) -> None:
        if self.behind < 0 or self.ahead < 0:
            raise ValueError(f"window: behind and ahead must be >= 0, got {self.behind}, {self.ahead}")

    def holds(self, step: int, answered: int, newest: int | None = None) -> bool:
        """Whether `step` lies in the window: from `behind` before the last step this agent
        answered to `ahead` after the newest step it knows the world reached (`newest`,
        default `answered`). Before its first step (`answered` < 0) every step does."""
        newest = answered if newest is None else max(answered, newest)
        return answered < 0 or answered - self.behind <= step <= newest + self.ahead


V = TypeVar("V")  # a round value, whatever the user keeps (MaxConsensus: a (σ, θ) pair)


class RoundInbox(Generic[V]):
    """Round values not used yet: (instance, round) -> sender -> value, with the instances
    in order and each sender's instances in order, so that a lookup, an insertion, the
    oldest instance heard and the pruning of what falls behind cost O(log n) each."""

    def __init__(self, per_sender: int = PER_SENDER):
        self.per_sender = per_sender
        self.values: dict[tuple[int, int], dict[int, V]] = {}
        self.rounds: dict[int, set[int]] = {}  # instance -> rounds with values
        self.order: list[int] = []  # the instances held, sorted
        self.of: dict[int, list[int]] = {}  # sender -> the instances it has values in, sorted

    def __len__(self) -> int:
        return len(self.values)

    def __contains__(self, key: tuple[int, int]) -> bool:
        return key in self.values

    def instances(self) -> list[int]:
        return list(self.order)

    def has(self, instance: int) -> bool:
        return instance in self.rounds

    def get(self, key: tuple[int, int], default: dict[int, V] | None = None) -> dict[int, V]:
        return self.values.get(key, {} if default is None else default)

    def oldest(self, after: int, up_to: int, skip: int | None = None) -> int | None:
        """The oldest instance held in (`after`, `up_to`] other than `skip`."""
        at = bisect_left(self.order, after + 1)
        while at < len(self.order) and self.order[at] <= up_to:
            if self.order[at] != skip:
                return self.order[at]
            at += 1
        return None

    def full(self, sender: int, instance: int) -> bool:
        """Whether `sender` already has values in as many other instances as it may."""
        mine = self.of.get(sender, [])
        if len(mine) < self.per_sender:
            return False
        at = bisect_left(mine, instance)
        return at == len(mine) or mine[at] != instance

    def put(self, instance: int, round_: int, sender: int, value: V) -> None:
        got = self.values.setdefault((instance, round_), {})
        got[sender] = value
        rounds = self.rounds.get(instance)
        if rounds is None:
            rounds = self.rounds[instance] = set()
            insort(self.order, instance)
        rounds.add(round_)
        mine = self.of.setdefault(sender, [])
        at = bisect_left(mine, instance)
        if at == len(mine) or mine[at] != instance:
            mine.insert(at, instance)

    def void_newer(self, sender: int, instance: int, keep: int | None) -> None:
        """Drop what `sender` sent of instances newer than `instance` (but `keep`): it went
        on to an older one, so it left those (`MaxConsensus.receive`)."""
        mine = self.of.get(sender)
        if not mine:
            return
        at = bisect_left(mine, instance + 1)
        for inst in [i for i in mine[at:] if i != keep]:
            for r in list(self.rounds.get(inst, ())):
                got = self.values.get((inst, r))
                if got is not None and got.pop(sender, None) is not None and not got:
                    self._drop_key(inst, r)
            mine.remove(inst)

    def pop(self, key: tuple[int, int]) -> dict[int, V]:
        got = self.values.get(key)
        if got is None:
            return {}
        self._drop_key(*key)
        for sender in got:
            self._forget(sender, key[0])
        return got

    def drop_instance(self, instance: int) -> None:
        for r in list(self.rounds.get(instance, ())):
            self.pop((instance, r))

    def drop_before(self, step: int, keep: int | None = None) -> None:
        """Drop every instance older than `step` but `keep`: O(log n) for each dropped."""
        for inst in self.order[:bisect_left(self.order, step)]:
            if inst != keep:
                self.drop_instance(inst)

    def _drop_key(self, instance: int, round_: int) -> None:
        del self.values[(instance, round_)]
        rounds = self.rounds[instance]
        rounds.discard(round_)
        if not rounds:
            del self.rounds[instance]
            del self.order[bisect_left(self.order, instance)]

    def _forget(self, sender: int, instance: int) -> None:
        """`sender` has no values left in `instance`: take it off its list."""
        if any(sender in self.values.get((instance, r), {}) for r in self.rounds.get(instance, ())):
            return
        mine = self.of.get(sender)
        if mine:
            at = bisect_left(mine, instance)
            if at < len(mine) and mine[at] == instance:
                del mine[at]
            if not mine:
                del self.of[sender]


class NoticeBox:
    """Notices (Algorithm 2) of steps this agent has not answered yet, per sender at most
    `per_sender` steps (a later notice of the same step replaces the earlier), taken in the
    order of their steps once due: a heap, O(log n) per notice."""

    def __init__(self, per_sender: int = PER_SENDER):
        self.per_sender = per_sender
        self.held: dict[int, dict[int, object]] = {}  # sender -> step -> notice
        self.heap: list[tuple[int, int]] = []  # (step, sender), one entry per held notice
        self.count = 0

    def __len__(self) -> int:
        return self.count

    def full(self, sender: int, step: int) -> bool:
        mine = self.held.get(sender, {})
        return len(mine) >= self.per_sender and step not in mine

    def put(self, sender: int, step: int, notice: object) -> None:
        mine = self.held.setdefault(sender, {})
        if step not in mine:
            heapq.heappush(self.heap, (step, sender))
            self.count += 1
        mine[step] = notice

    def due(self, step: int) -> dict[int, object]:
        """Take the notices of steps up to `step`: sender -> its latest such notice (the
        earlier ones it sent are superseded: each says whether it evades from then on)."""
        out: dict[int, object] = {}
        while self.heap and self.heap[0][0] <= step:
            k, sender = heapq.heappop(self.heap)
            mine = self.held[sender]
            out[sender] = mine.pop(k)
            self.count -= 1
            if not mine:
                del self.held[sender]
        return out
