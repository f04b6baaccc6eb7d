"""Algorithm 1 as message rounds at one agent: a state machine fed with the round
messages of its communication neighbours. It sends through a callable, so it runs the
same under zenoh and in a test; it imports no middleware.

Instances are named by the step at which they started; every agent takes part in every
instance (max-consensus needs all), joining when it first hears of one.
"""

from __future__ import annotations

from collections.abc import Callable

from core.agreement import max_round
from core.inbox import FULL, WINDOW, RoundInbox, Window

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
    Values that arrive for rounds or instances not reached yet are kept until they are, in
    a bounded inbox (`core.inbox.RoundInbox`): only instances within `window` of this
    agent's step (`at_step`), rounds 1 to `rounds`, values `allowed` accepts (the pairs a
    passage of the scenario implies) and a few instances per sender. What is refused goes
    to `on_drop(sender, kind, why)`.
    """

    def __init__(self, me: int, neighbours: tuple[int, ...], rounds: int, send: Callable[[int, int, Value], None], *,
                 window: Window | None = None, allowed: Callable[[Value], bool] | None = None,
                 on_drop: Callable[[int, str, str], None] | None = None):
        if rounds < 1:
            raise ValueError(f"rounds: Algorithm 1 needs at least one round, got {rounds}")
        self.me, self.neighbours, self.rounds, self.send = me, tuple(neighbours), rounds, send
        self.window, self.allowed, self.on_drop = window, allowed, on_drop
        self.step = self.newest = -1  # the last step this agent answered, the newest it heard of (`at_step`)
        self.current: Instance | None = None
        self.inbox = RoundInbox()  # (instance, round) -> sender -> value
        self.finished: dict[int, Instance] = {}
        self.dropped: set[int] = set()  # instances left unfinished (`abandon`)

    @property
    def busy(self) -> bool:
        return self.current is not None

    def heard_of(self) -> list[int]:
        """Instances neighbours have started that this agent has not joined yet."""
        cur = None if self.current is None else self.current.id
        return [inst for inst in self.inbox.instances() if inst != cur]

    def heard(self, instance: int) -> bool:
        """`instance in heard_of()`, in O(1)."""
        return self.inbox.has(instance) and (self.current is None or instance != self.current.id)

    def oldest_heard(self, after: int, up_to: int) -> int | None:
        """The oldest of `heard_of()` in (`after`, `up_to`], or None; O(log n)."""
        return self.inbox.oldest(after, up_to, skip=None if self.current is None else self.current.id)

    def at_step(self, step: int, newest: int | None = None) -> None:
        """This agent has answered `step`, and knows the world reached `newest` (default
        `step`): the window moves with them (`Window.holds`), and instances that fall
        behind it, never joined, are dropped."""
        self.step, self.newest = step, step if newest is None else max(step, newest)
        if self.window is not None:
            self.inbox.drop_before(step - self.window.behind, keep=None if self.current is None else self.current.id)

    def _refuse(self, sender: int, kind: str, why: str) -> None:
        if self.on_drop is not None:
            self.on_drop(sender, kind, why)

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
        cur = None if self.current is None else self.current.id
        if not 1 <= round_ <= self.rounds:
            self._refuse(sender, WINDOW, f"round {round_} of instance {instance}: an instance has rounds 1 to {self.rounds}")
            return None
        if self.allowed is not None and not self.allowed(value):
            self._refuse(sender, "agreement", f"(sigma, theta) = {value} in instance {instance}: no passage implies it")
            return None
        if instance != cur and self.window is not None and not self.window.holds(instance, self.step, self.newest):
            self._refuse(sender, WINDOW, f"instance {instance} at step {self.step}: outside the window "
                                         f"{-self.window.behind}..+{self.window.ahead}")
            return None
        # A neighbour goes on to an older instance only by abandoning the newer one it was in
        # (real time): what it sent of that one will never be followed up, so it is void.
        self.inbox.void_newer(sender, instance, keep=cur)
        if self.inbox.full(sender, instance):
            self._refuse(sender, FULL, f"instance {instance}: it has values in {self.inbox.per_sender} others already")
            return None
        self.inbox.put(instance, round_, sender, value)
        return self._advance()

    def abandon(self) -> None:
        """Leave the current instance unfinished, for good: its values are dropped and no
        longer heard (real time: an older instance every agent joins supersedes it)."""
        cur, self.current = self.current, None
        if cur is not None:
            self.dropped.add(cur.id)
            self.inbox.drop_instance(cur.id)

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
            self.inbox.pop((cur.id, cur.round))
            if cur.round == self.rounds:
                self.inbox.drop_instance(cur.id)  # values that came after their round ended
                self.finished[cur.id] = cur
                self.current = None
                return cur.value
            cur.round += 1
            self.send(cur.id, cur.round, cur.value)
        return None
