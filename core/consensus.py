"""Algorithm 1 as message rounds at one agent: a state machine fed with the round
messages of its communication neighbours. It sends through a callable, so it runs the
same under zenoh and in a test; it imports no middleware.

Instances are named by the step at which they started; every agent takes part in every
instance (max-consensus needs all), joining when it first hears of one.

Under faulty links an agent can miss an instance, or end it without every value. So each
agent also holds its `latest` result, (instance, (σ, θ)), which its neighbours announce
to each other (`learn`): a newer instance, or the same one with a higher value, is
adopted. That is the max of Algorithm 1 carried on over (instance, rank) after the
rounds, so once the links heal every agent holds the latest instance's max within one
announcement per hop (docs/obstacles-and-agreement.md, "No agent left behind").
"""

from __future__ import annotations

from collections.abc import Callable

from formation_swarm.core.agreement import NO_PASSAGE, admissible, rank, trimmed_round, within
from formation_swarm.core.inbox import FULL, WINDOW, RoundInbox, Window

ROUND_TIMEOUT = 0.2  # s of wall time an Algorithm 1 round waits for a neighbour's value (agents/protocol.py)
Value = tuple[float, float]  # (σ, θ)
Result = tuple[int, Value]  # (instance, its (σ, θ))


def newer(a: Result | None, b: Result | None) -> bool:
    """Whether result `a` supersedes `b`: a later instance, or the same with a higher value."""
    if a is None:
        return False
    return b is None or (a[0], rank(a[1])) > (b[0], rank(b[1]))


class Instance:
    def __init__(self, instance: int, value: Value, margin: Value = (0.0, 0.0)):
        self.id = instance
        self.value = value
        self.need, self.margin = value, margin  # its own proposal, and that proposal's noise margin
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
    agent's step (`at_step`), rounds 1 to `rounds`, values within the bounds that need no
    map (`agreement.admissible`: 1 <= σ <= `sigma_max`, |θ| <= π) and a few instances per
    sender. What is refused goes to `on_drop(sender, kind, why)`. With `tolerate` = F >= 1
    each round is `agreement.trimmed_round`, and so is what announcements are taken
    (`learn`); a neighbour whose value was discarded goes to `on_discard(sender, why)`.
    """

    def __init__(self, me: int, neighbours: tuple[int, ...], rounds: int, send: Callable[[int, int, Value], None], *,
                 window: Window | None = None, sigma_max: float = float("inf"), tolerate: int = 0,
                 on_drop: Callable[[int, str, str], None] | None = None,
                 on_discard: Callable[[int, str], None] | None = None):
        if rounds < 1:
            raise ValueError(f"rounds: Algorithm 1 needs at least one round, got {rounds}")
        self.me, self.neighbours, self.rounds, self.send = me, tuple(neighbours), rounds, send
        self.window, self.sigma_max, self.tolerate = window, sigma_max, tolerate
        self.on_drop, self.on_discard = on_drop, on_discard
        self.announced: dict[int, Result] = {}  # F >= 1: each neighbour's latest announcement
        self.step = self.newest = -1  # the last step this agent answered, the newest it heard of (`at_step`)
        self.current: Instance | None = None
        self.inbox: RoundInbox[Value] = RoundInbox()  # (instance, round) -> sender -> value
        self.finished: dict[int, Instance] = {}
        self.dropped: set[int] = set()  # instances left unfinished (`abandon`)
        self.latest: Result | None = None  # the newest result held: finished here or adopted (`learn`)
        self.queued: Result | None = None  # an instance to start once the current one ends (`start`)
        self.pending: Result | None = None  # the newest announcement heard while busy (`learn`) ...
        self.pending_own: Value | None = None  # ... and the agent's own proposal then

    @property
    def busy(self) -> bool:
        return self.current is not None

    def _settled(self, instance: int) -> bool:
        """Whether `instance` is over here: finished, left, or no newer than the latest result."""
        return (instance in self.finished or instance in self.dropped
                or (self.latest is not None and instance <= self.latest[0]))

    def heard_of(self) -> list[int]:
        """Instances neighbours have started that this agent has not joined yet."""
        cur = None if self.current is None else self.current.id
        return [inst for inst in self.inbox.instances() if inst != cur and not self._settled(inst)]

    def heard(self, instance: int) -> bool:
        """`instance in heard_of()`, in O(1)."""
        return (self.inbox.has(instance) and (self.current is None or instance != self.current.id)
                and not self._settled(instance))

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

    def start(self, instance: int, value: Value, margin: Value = (0.0, 0.0)) -> Value | None:
        """Join (or start) `instance` with this agent's own value; returns the agreed value
        if that already completes it (neighbours' values may have arrived first).

        While another instance runs, a newer one waits in `queued` until it ends (an agent
        that joined an older instance late, and starts its own in the same step), and an
        older one supersedes the current (`abandon`). It never raises."""
        cur = self.current
        if self._settled(instance) or (cur is not None and cur.id == instance):
            return None
        if cur is not None and instance > cur.id:
            if self.queued is None or instance >= self.queued[0]:
                self.queued = (instance, value)
            return None
        if cur is not None:
            self.abandon()
        self.current = Instance(instance, value, margin)
        self.send(instance, 1, value)
        return self._advance()

    def take_queued(self) -> Result | None:
        """The instance `start` queued, once nothing runs and it is still to be run, or None."""
        if self.current is not None or self.queued is None:
            return None
        queued, self.queued = self.queued, None
        return None if self._settled(queued[0]) else queued

    def learn(self, instance: int, value: Value, own: Value | None = None, sender: int | None = None,
              margin: Value = (0.0, 0.0)) -> Value | None:
        """A neighbour's latest result: returns the value to adopt when it supersedes this
        agent's own (`newer`), else None. While an instance runs it is kept in `pending`
        and weighed when that ends (`take_pending`).

        Max semantics: a result that would lower the pair held is taken only as far as the
        agent's own proposal `own` allows (max of the two): a newer but smaller result, or a
        regrow agreed by one side of a partition, never undoes a contraction this agent
        still senses it needs. With `tolerate` = F >= 1 a result counts only once F + 1
        distinct neighbours announce that very pair (its instance the (F+1)-th newest of
        theirs), or when it is within the noise `margin` of `own`."""
        got: Result = (int(instance), (float(value[0]), float(value[1])))
        if self.tolerate > 0 and sender is not None:
            self.announced[sender] = got
            vouched = self._vouched(got[1], own, margin, sender)
            if vouched is None:
                return None
            got = vouched
        if self.current is not None:
            if newer(got, self.pending):
                self.pending, self.pending_own = got, own
            return None
        if not newer(got, self.latest):
            return None
        if own is not None and self.latest is not None and rank(got[1]) < rank(self.latest[1]):
            got = (got[0], max(got[1], (float(own[0]), float(own[1])), key=rank))
        self._hold(got)
        return got[1]

    def _vouched(self, value: Value, own: Value | None, margin: Value, sender: int) -> Result | None:
        """F >= 1: (instance, value) if F + 1 neighbours' latest announcements hold `value`,
        or it is within `margin` of the agent's own need; else None (the sender's value
        is discarded, and said)."""
        insts = sorted((r[0] for r in self.announced.values() if r[1] == value), reverse=True)
        if len(insts) >= self.tolerate + 1:
            return (insts[self.tolerate], value)
        if own is not None and own != NO_PASSAGE and within(value, own, margin):
            return (insts[0], value)
        held = self.latest[1] if self.latest is not None else NO_PASSAGE
        if value != held and self.on_discard is not None:
            self.on_discard(sender, f"announced (sigma, theta) = {value}: only {len(insts)} of the "
                                    f"{self.tolerate + 1} neighbours needed hold it")
        return None

    def _hold(self, result: Result) -> None:
        """`result` is the latest held: instances no newer are over here, their values void."""
        self.latest = result
        self.inbox.drop_before(result[0] + 1, keep=None if self.current is None else self.current.id)

    def take_pending(self) -> Result | None:
        """The announcement heard while busy, if it supersedes the result now held (adopted
        here: `latest` is set), else None."""
        if self.current is not None or self.pending is None:
            return None
        pending, self.pending = self.pending, None
        value = self.learn(*pending, own=self.pending_own)
        return None if value is None else (pending[0], value)

    def receive(self, instance: int, round_: int, sender: int, value: Value) -> Value | None:
        """A neighbour's round value; returns the agreed value when this completes the instance."""
        if sender not in self.neighbours or (self._settled(instance)
                                             and (self.current is None or instance != self.current.id)):
            return None
        cur = None if self.current is None else self.current.id
        if not 1 <= round_ <= self.rounds:
            self._refuse(sender, WINDOW, f"round {round_} of instance {instance}: an instance has rounds 1 to {self.rounds}")
            return None
        why = admissible(value, self.sigma_max)
        if why is not None:
            self._refuse(sender, "agreement", f"{why}, in instance {instance}")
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
            cur.value, discarded = trimmed_round(cur.value, {j: got[j] for j in self.neighbours if j in got},
                                                 self.tolerate, cur.need, cur.margin)
            for j in discarded:
                if self.on_discard is not None:
                    self.on_discard(j, f"round {cur.round} of instance {cur.id}: (sigma, theta) = {got[j]} "
                                       f"above what {self.tolerate + 1} neighbours or its own sensing hold")
            cur.log.append((cur.round, sent, dict(got), cur.value, tuple(j for j in self.neighbours if j not in got)))
            self.inbox.pop((cur.id, cur.round))
            if cur.round == self.rounds:
                self.inbox.drop_instance(cur.id)  # values that came after their round ended
                self.finished[cur.id] = cur
                self.current = None
                if newer((cur.id, cur.value), self.latest):
                    self._hold((cur.id, cur.value))
                return cur.value
            cur.round += 1
            self.send(cur.id, cur.round, cur.value)
        return None
