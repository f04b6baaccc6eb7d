"""Algorithm 1 as message rounds at one agent: a state machine fed with the round
messages of its communication neighbours. It sends through a callable, so it runs the
same under zenoh and in a test; it imports no middleware.

Instances are named by the step at which they started; every agent takes part in every
instance (max-consensus needs all), joining when it first hears of one.
"""

from __future__ import annotations

from collections.abc import Callable

from core.agreement import max_round

Value = tuple[float, float]  # (σ, θ)


class Instance:
    def __init__(self, instance: int, value: Value):
        self.id = instance
        self.value = value
        self.round = 1  # the round whose neighbour values we wait for
        # (round, sent, received, kept, neighbours whose value never came)
        self.log: list[tuple[int, Value, dict[int, Value], Value, tuple[int, ...]]] = []

    @property
    def missing(self) -> dict[int, tuple[int, ...]]:
        """Round -> the neighbours whose value did not arrive in time (empty: complete)."""
        return {r: miss for r, _, _, _, miss in self.log if miss}


class MaxConsensus:
    """One agent's side of Algorithm 1.

    `send(instance, round, value)` publishes this agent's round value to its neighbours.
    Values that arrive for rounds or instances not reached yet are kept until they are.
    """

    def __init__(self, me: int, neighbours: tuple[int, ...], rounds: int, send: Callable[[int, int, Value], None]):
        if rounds < 1:
            raise ValueError(f"rounds: Algorithm 1 needs at least one round, got {rounds}")
        self.me, self.neighbours, self.rounds, self.send = me, tuple(neighbours), rounds, send
        self.current: Instance | None = None
        self.inbox: dict[tuple[int, int], dict[int, Value]] = {}  # (instance, round) -> sender -> value
        self.finished: dict[int, Instance] = {}
        self.dropped: set[int] = set()  # instances left unfinished (`abandon`)

    @property
    def busy(self) -> bool:
        return self.current is not None

    def heard_of(self) -> list[int]:
        """Instances neighbours have started that this agent has not joined yet."""
        return sorted({inst for inst, _ in self.inbox if inst not in self.finished and inst not in self.dropped
                       and (self.current is None or inst != self.current.id)})

    def start(self, instance: int, value: Value) -> Value | None:
        """Join (or start) `instance` with this agent's own value; returns the agreed value
        if that already completes it (neighbours' values may have arrived first)."""
        if instance in self.finished or (self.current is not None and self.current.id == instance):
            return None
        if self.current is not None:
            raise RuntimeError(f"instance {instance} started while {self.current.id} is still running")
        self.current = Instance(instance, value)
        self.send(instance, 1, value)
        return self._advance()

    def receive(self, instance: int, round_: int, sender: int, value: Value) -> Value | None:
        """A neighbour's round value; returns the agreed value when this completes the instance."""
        if sender not in self.neighbours or instance in self.finished or instance in self.dropped:
            return None
        # A neighbour goes on to an older instance only by abandoning the newer one it was in
        # (real time): what it sent of that one will never be followed up, so it is void.
        cur = None if self.current is None else self.current.id
        for key in [k for k, got in self.inbox.items() if k[0] > instance and k[0] != cur and sender in got]:
            del self.inbox[key][sender]
            if not self.inbox[key]:
                del self.inbox[key]
        self.inbox.setdefault((instance, round_), {})[sender] = value
        return self._advance()

    def abandon(self) -> None:
        """Leave the current instance unfinished, for good: its values are dropped and no
        longer heard (real time: an older instance every agent joins supersedes it)."""
        cur, self.current = self.current, None
        if cur is not None:
            self.dropped.add(cur.id)
            self.inbox = {key: got for key, got in self.inbox.items() if key[0] != cur.id}

    def expire(self) -> Value | None:
        """Give up waiting in the current round: keep the max of what did arrive, note who
        was missing, and go on (a neighbour may be dead or cut off). Returns the value if
        that completes the instance."""
        return self._advance(force=True)

    def _advance(self, force: bool = False) -> Value | None:
        cur = self.current
        while cur is not None:
            got = self.inbox.get((cur.id, cur.round), {})
            if len(got) < len(self.neighbours) and not force:
                return None
            force = False
            sent = cur.value
            cur.value = max_round(cur.value, [got[j] for j in self.neighbours if j in got])
            cur.log.append((cur.round, sent, dict(got), cur.value, tuple(j for j in self.neighbours if j not in got)))
            self.inbox.pop((cur.id, cur.round), None)
            if cur.round == self.rounds:
                self.finished[cur.id] = cur
                self.current = None
                return cur.value
            cur.round += 1
            self.send(cur.id, cur.round, cur.value)
        return None
