"""How an agent holds its command in lockstep while the other agents take part in what it
started: the message halves of Algorithm 1 (rounds between communication neighbours) and
of Algorithm 2 (notices to the agents that sense it, and their acks).

`AgreementRounds` is mixed into `agents.node.Agent`; every state change still goes through
`core.step` (`joined`, `agree`, `follow`).
"""

from __future__ import annotations

import logging
import math
import time

import numpy as np
import zenoh

from formation_swarm.bus import keys, wire
from formation_swarm.core import step as agent_step
from formation_swarm.core.agreement import admissible
from formation_swarm.core.consensus import ROUND_TIMEOUT
from formation_swarm.core.inbox import FULL, PER_SENDER, WINDOW, Window

log = logging.getLogger("agent")

LOCKSTEP_WINDOW = 2  # steps: see `window`


def window(mode: str, dt: float, rounds: int, max_age: float) -> Window:
    """How far from its own step an agent keeps a neighbour's notices and rounds (the rest
    is dropped and counted, docs/security.md). Lockstep: the world waits for every command
    of a step, so a neighbour is at most a step ahead (it answered k+1, or started an
    instance there) or behind (still in its last rounds), one more for the world's and the
    neighbour's messages crossing. Real time: a neighbour acts on sensing at most
    `max_age` old, and an instance ends within `rounds` x ROUND_TIMEOUT of its start,
    while the agents hold their steps; that many steps of dt either way, and the lockstep
    slack. Ahead counts from the newest sensing heard, behind from the last step answered."""
    if mode != "realtime":
        return Window(LOCKSTEP_WINDOW, LOCKSTEP_WINDOW)
    w = math.ceil((max_age + rounds * ROUND_TIMEOUT) / dt) + LOCKSTEP_WINDOW
    return Window(w, w)


def taken_from(log_: list) -> dict:
    """Where the value an instance ended on came from: `from`, the neighbour whose round
    value was kept, and `from_round`, the first round it was (None, 0 when it is the
    agent's own), for the summary's account of a pair no passage implies."""
    for round_, sent, received, kept, _missing in log_:
        if kept != sent:
            return {"from": min(j for j, v in received.items() if v == kept), "from_round": round_}
    return {"from": None, "from_round": 0}


class AgreementRounds:
    """The holds: a command is withheld while `holds` is not empty ("agreement": an
    Algorithm 1 instance is running; "evasion": acks of an Algorithm 2 notice are due)."""

    # --- the command to the world -------------------------------------------------------

    def _send_command(self, cmd: bytes, step: int) -> None:
        """Put a command to the world, after the wall-clock delay of a `delay` fault with
        `commands = true` (a slow link to the world), if one is active at `step`."""
        self.cmd_line.send(cmd, self.links.command_delay(step))
        if self.unrecorded and self.unrecorded[0][0] < step:
            self._record_rounds()

    def _record_rounds(self) -> None:
        """Record the rounds of the finished Algorithm 1 instances. Not when an instance
        ends: the agents end theirs within a hop or two of each other, and recording the
        round logs cost over half as much CPU as the rounds (10 agents, 2 cores); right
        after the next step's command, the neighbours are done with it too."""
        for instance, rounds in self.unrecorded:
            self.rec.rounds(instance, rounds)
        self.unrecorded = []

    def act_stale(self, payload: bytes) -> None:
        """Real time: sensing that waited in the mailbox more than `max_age` is not acted
        on: its command would come too late to be applied. The agent sends a stop instead
        (v = 0 for that step), so the world holds it still at once rather than applying
        its previous command until the watchdog's age; its state does not change."""
        try:
            msg = wire.decode(payload, (wire.Sensing, wire.Stop), self.dim, "world")
        except wire.WireError as err:
            self.bad.drop(keys.sensing(self.run_id, self.id), err)
            return
        if isinstance(msg, wire.Stop) or self.state is None or self.stop.is_set():
            self.handle_sensing(payload)
            return
        self._sensed(msg.step)
        if msg.step <= self.last_step or self.consensus.busy or self.holds:
            return  # an agreement or evasion under way decides when it answers
        self.stale_sensing += 1
        if self.stale_sensing == 1:
            text = (f"{self.name}: sensing of step {msg.step} waited {self.latest.waited:.3g} s (more than "
                    f"{self.max_age:g} s) before it could act; it sends a stop instead (further ones are only counted)")
            log.warning("%s", text)
            self.rec.text(msg.step, text, level="WARN")
        self.seq += 1
        self._send_command(wire.encode(wire.Command(self.name, self.seq, msg.t, msg.step, np.zeros(self.dim),
                                                    *self.state.agreed)), msg.step)

    # --- Algorithm 2: notices and acks ---------------------------------------------------

    def _sensed(self, step: int) -> None:
        """The world has reached `step` (sensing heard, acted on or not): the windows move."""
        if step > self.horizon:
            self.horizon = step
            self.consensus.at_step(self.last_step, step)

    def on_evasion(self, sample: zenoh.Sample) -> None:
        got = self._from_neighbour(sample, wire.Evasion)
        if got is not None:
            self._guarded(self._hold_notice, *got)

    def _hold_notice(self, j: int, msg: wire.Evasion) -> None:
        """Keep a notice until its step is answered: only within the window, a few per sender."""
        if not self.window.holds(msg.step, self.last_step, self.horizon):
            why = (f"notice of step {msg.step} at step {self.last_step}: outside the window "
                   f"-{self.window.behind}..+{self.window.ahead}")
            self.bad.drop(keys.evasion(self.run_id, j), wire.WireError(WINDOW, why), keys.sender_name(j))
            return
        if self.notices.full(j, msg.step):
            why = f"notice of step {msg.step}: {self.notices.per_sender} of its notices wait already"
            self.bad.drop(keys.evasion(self.run_id, j), wire.WireError(FULL, why), keys.sender_name(j))
            return
        self.notices.put(j, msg.step, msg)
        self._apply_notices()

    def _hold_announcement(self, j: int, msg: wire.Agreed) -> None:
        """Keep a neighbour's latest result until the step after it was sent: only within the
        window, a few per sender, a pair within the bounds that need no map (as a round
        value: an announcement must not be a way around that check), and an instance no
        later than the step it was sent at nor than the window ahead of this agent's newest
        step (a result of a far-future instance would settle every instance before it)."""
        key = keys.agreed(self.run_id, j)
        if not self.window.holds(msg.step, self.last_step, self.horizon):
            why = (f"announcement of step {msg.step} at step {self.last_step}: outside the window "
                   f"-{self.window.behind}..+{self.window.ahead}")
            self.bad.drop(key, wire.WireError(WINDOW, why), keys.sender_name(j))
            return
        why = admissible((msg.sigma, msg.theta), self.params.rule.sigma_max)
        if why is not None:
            self.bad.drop(key, wire.WireError("agreement", f"{why}, announced for instance {msg.instance}"),
                          keys.sender_name(j))
            return
        if msg.instance > msg.step or msg.instance > max(self.last_step, self.horizon) + self.window.ahead:
            why = (f"announced instance {msg.instance} at step {msg.step}: later than the step it was sent at "
                   f"or than {self.window.ahead} steps past this agent's")
            self.bad.drop(key, wire.WireError(WINDOW, why), keys.sender_name(j))
            return
        if sum(1 for i, _ in self.heard if i == j) >= PER_SENDER:  # at most PER_SENDER x neighbours held
            why = f"announcement of step {msg.step}: {PER_SENDER} of its announcements wait already"
            self.bad.drop(key, wire.WireError(FULL, why), keys.sender_name(j))
            return
        # Judged by the faults of the step it was sent at: in lockstep the receiver may not
        # have begun that step yet, and where it stands must not decide.
        self.heard.extend(self.links.offer(j, msg.step, (j, msg)))

    def on_ack(self, sample: zenoh.Sample) -> None:
        got = self._from_neighbour(sample, wire.Ack)
        if got is None:
            return
        j, msg = got

        def count():
            if msg.of == self.id and msg.step == self.ack_step:
                self.acks_pending.discard(j)
                if not self.acks_pending:
                    self._release("evasion")
        self._guarded(count)

    def _release(self, reason: str) -> None:
        self.holds.discard(reason)
        if not self.holds and self.withheld is not None:
            self._send_command(*self.withheld)
            self.withheld = None

    def _apply_notices(self) -> None:
        """Apply the evasion notices of steps this agent has answered; ack each sender's
        latest (its earlier ones are superseded, and it waits for the acks of its latest)."""
        due = self.notices.due(self.last_step)
        if not due:
            return
        before = self.state.muted
        for j, n in due.items():
            self.state = agent_step.follow(self.params, self.state, j, bool(n.evading))
            self.seq += 1
            self.ack_pub.put(wire.encode(wire.Ack(self.name, self.seq, n.t, n.step, j)))
        if self.state.muted != before:
            log.info("%s: not following %s (step %d)", self.name, sorted(self.state.muted), self.last_step)

    # --- Algorithm 1 as message rounds --------------------------------------------------

    def _join(self, instance: int, value: tuple[float, float] | None = None) -> None:
        """Take part in `instance` with the proposal of its step, or (real time, where an
        agent can be past that step when it hears of it) of the newest step it answered.
        While an older instance runs here, a newer one waits until that ends (`_agreed`)."""
        self.state = agent_step.joined(self.state, instance)
        step, proposal, margin = self.proposal
        if value is None:
            value = proposal if step >= instance else self.state.agreed
        c = self.consensus
        done = c.start(instance, value, margin if value == proposal else (0.0, 0.0))
        if (c.current is not None and c.current.id == instance) or done is not None:
            self.instances.setdefault(instance, {"instance": instance})["joined"] = self.last_step
        if done is not None:
            self._agreed(instance, done)
        elif not c.busy:  # settled already (a newer result is held): nothing to wait for
            self._release("agreement")

    # --- no agent left behind: announcing and adopting the latest result --------------

    def _announce(self, msg) -> None:
        """Every retry period, and at the step after it changed, tell the communication
        neighbours the latest result held (a neighbour that missed it adopts it)."""
        latest, period = self.consensus.latest, self.params.retry_steps
        if latest is None or self.agreed_pub is None or not (self.announce_now or msg.step >= self.next_due):
            return
        # Due at every multiple of the period, or at the first step after it that this agent
        # answers (in real time it can skip the very step; it must not skip the period).
        self.announce_now, self.next_due = False, (msg.step // period + 1) * period
        self.seq += 1
        self.agreed_pub.put(wire.encode(wire.Agreed(self.name, self.seq, msg.t, msg.step, latest[0], *latest[1])))

    def _take_announcements(self, step: int) -> None:
        """Before step `step`: the neighbours' announcements of earlier steps (so that in
        lockstep the step they apply from does not depend on when they arrived)."""
        if not self.heard:
            return
        due = [(j, m) for j, m in self.heard if m.step < step]
        self.heard = [(j, m) for j, m in self.heard if m.step >= step]
        _, own, margin = self.proposal
        for j, m in due:
            value = self.consensus.learn(m.instance, (m.sigma, m.theta), own, j, margin)
            if value is not None:
                self._adopt(self.consensus.latest[0], value, step, j)

    def _adopt(self, instance: int, value: tuple[float, float], step: int, sender: int | None) -> None:
        """A neighbour holds a newer result (a later instance, or this one's larger max):
        apply it from `step`, as if agreed in the rounds, and pass it on."""
        before = self.state.agreed
        self.state = agent_step.agree(self.params, agent_step.joined(self.state, instance), value)
        self.agreed_at = self.last_step
        self.announce_now = True
        self.instances.setdefault(instance, {"instance": instance})["adopted"] = {
            "step": step, "value": list(value), "from": sender}
        text = (f"{self.name}: adopted (sigma, theta) = {value} of Algorithm 1 instance {instance} from step {step}"
                + (f" (announced by agent {sender})" if sender is not None else "") + f"; it held {before}")
        log.info("%s", text)
        self.rec.text(max(step, 0), text)

    def _release_timed(self) -> None:
        """Round values a delay held in wall time that are due now."""
        for j, late in self.links.release_timed(time.monotonic()):
            self._on_round(j, late)

    def oldest_heard(self, up_to: int) -> int | None:
        """Real time: the oldest instance a neighbour started at a step up to `up_to` that
        this agent has not joined and that began after its last agreement ended, or None.
        Of instances begun at once the oldest supersedes the others (`_on_round`), so that
        is the one to join, also in place of one this agent would start itself."""
        return self.consensus.oldest_heard(self.agreed_at, up_to)

    def _on_round(self, sender: int, msg: wire.Round) -> None:
        cur, c = self.consensus.current, self.consensus
        if (self.latest is not None and cur is not None and self.agreed_at < msg.instance < cur.id
                and msg.instance not in c.finished and msg.instance not in c.dropped):
            # Real time: two agents started an instance at once, at different steps. The older
            # one supersedes the other at every agent that hears of both, so all end in it
            # rather than each waiting out the rounds of its own.
            log.info("%s: Algorithm 1 instance %d gives way to instance %d", self.name, cur.id, msg.instance)
            c.abandon()
            self.round_clock.pop(cur.id, None)
            self._join(msg.instance)
        done = c.receive(msg.instance, msg.round, sender, (msg.sigma, msg.theta))
        if done is not None:
            self._agreed(msg.instance, done)
        elif not c.busy and c.heard(msg.instance) and (
                msg.instance == self.last_step
                or (self.latest is not None and self.agreed_at < msg.instance < self.last_step)):
            # We answered that step already: join with what we proposed then. In real time the
            # agents are not in step, and one that is past it joins too (else its neighbours'
            # rounds would wait ROUND_TIMEOUT each for a value that never comes), unless it
            # began before this agent's last agreement ended: that one superseded it.
            self._join(msg.instance)

    def _send_round(self, instance: int, round_: int, value: tuple[float, float]) -> None:
        self.round_began = time.monotonic()
        self.round_clock.setdefault(instance, []).append(self.round_began)
        self.seq += 1
        self.round_pub.put(wire.encode(wire.Round(self.name, self.seq, instance * self.params.dt, instance, round_,
                                                  *value)))

    def _expire_round(self) -> None:
        """Bounded wait: a round that waited ROUND_TIMEOUT goes on without the values that
        did not come."""
        if self.consensus.busy and time.monotonic() - self.round_began > ROUND_TIMEOUT + self.links.delay_seconds(
                self.last_step):  # a delay is not a loss: a delayed value is waited for
            instance = self.consensus.current.id
            done = self.consensus.expire()
            if done is not None:
                self._agreed(instance, done)

    def _agreed(self, instance: int, value: tuple[float, float]) -> None:
        """Apply the agreed (σ, θ) from the next step on, log the rounds, release what waited."""
        finished = self.consensus.finished[instance]
        began = self.round_clock.pop(instance, [])
        if began:
            ticks = began + [time.monotonic()]
            self.a1_timing.append({"instance": instance, "seconds": ticks[-1] - ticks[0],
                                   "round_seconds": [b - a for a, b in zip(ticks, ticks[1:])]})
        self.unrecorded.append((instance, finished.log))
        if finished.missing:
            # Without every neighbour's value the max may not have reached everyone: say so
            # rather than use it silently. The larger (more contracted) value is kept.
            warning = (f"{self.name}: Algorithm 1 instance {instance} may not be agreed: no value from "
                       + "; ".join(f"{list(miss)} in round {r}" for r, miss in sorted(finished.missing.items()))
                       + f"; using (sigma, theta) = {value}")
            log.warning("%s", warning)
            self.rec.text(instance, warning, level="WARN")
            self.disagreements += 1
        if value != self.state.agreed:
            log.info("%s: agreed (sigma, theta) = %s at step %d", self.name, value, instance)
        self.state = agent_step.agree(self.params, self.state, value)
        self.agreed_at = self.last_step
        self.instances.setdefault(instance, {"instance": instance}).update(
            ended=self.last_step, value=list(value), missing=bool(finished.missing), **taken_from(finished.log))
        self.announce_now = True
        pending = self.consensus.take_pending()  # a newer result announced meanwhile
        if pending is not None:
            self._adopt(*pending, self.last_step + 1, None)
        queued = self.consensus.take_queued()  # an instance this agent started while this one ran
        if queued is not None:
            self._join(*queued)
            if self.consensus.busy:
                return  # its command still waits, for that one
        self._release("agreement")
        while self.deferred and not self.consensus.busy:
            self.act(self.deferred.pop(0))

