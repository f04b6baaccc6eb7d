"""An agent process: the leader or one follower.

A thin shell around `core.step`: decode a message, call the pure transition, publish what
it asks for, record. What is left here is how messages travel: the lockstep holds (a
command is held back while an Algorithm 1 instance or an Algorithm 2 notice is under
way, so that the world does not step before every agent has taken part), the rounds of
Algorithm 1 (`core.consensus`), the link faults (`bus.faults`) and the offsets fetched
from the neighbours at start.
"""

from __future__ import annotations

import json
import logging
import signal
import threading
import time
from pathlib import Path

import zenoh

from formation_swarm.agents.dropped import BadMessages
from formation_swarm.agents.offsets import fetch_offsets
from formation_swarm.agents.protocol import AgreementRounds, window
from formation_swarm.agents.record import AgentRecorder
from formation_swarm.bus import keys, wire
from formation_swarm.bus.access import write_file
from formation_swarm.bus.latest import LatestSample
from formation_swarm.bus.lifecycle import watch_launcher
from formation_swarm.bus.linkfaults import DelayLine, LinkFilter
from formation_swarm.bus.session import publisher
from formation_swarm.core import step as agent_step
from formation_swarm.core.consensus import MaxConsensus
from formation_swarm.core.inbox import NoticeBox
from formation_swarm.scenario.modes import RunOptions

log = logging.getLogger("agent")

RESTART_FETCH = 3.0  # s a restarted agent waits for its neighbours' offsets
ASK_EVERY = 0.2  # s between asks for the offsets of neighbours it could not reach


class Agent(AgreementRounds):
    def __init__(self, scenario, agent_id: int, run_id: str, run_dir: Path, startup_timeout: float,
                 restart: int = 0, mode: str = "lockstep", stream: str | None = None,
                 max_age: float = RunOptions.command_max_age):
        self.params = p = scenario.agent_params(agent_id)
        self.dim = scenario.run.dim
        self.id, self.run_id, self.run_dir, self.restart = agent_id, run_id, run_dir, restart
        self.startup_timeout = startup_timeout
        self.stream = stream  # a live view's gRPC URL, or None
        self.name = keys.sender_name(agent_id)
        self.state: agent_step.AgentState | None = None  # set once the neighbours' offsets are in
        # Real time: the callback only keeps the newest payload; the main thread acts on it.
        self.latest = LatestSample() if mode == "realtime" else None
        self.max_age = max_age  # real time: sensing that waited longer in the mailbox is not acted on
        self.stale_sensing = 0  # ... counted here; each got a stop (v = 0) instead
        self.stop = threading.Event()
        self.failure: list[str] = []
        self.law_failure = ""  # why its law failed, once it did
        self.bad = BadMessages(self.name)
        self.seq = 0
        self.lock = threading.RLock()  # guards everything below (zenoh callbacks run on their threads)
        # Algorithm 1 as message rounds; what neighbours send is kept within a window of
        # this agent's step (`protocol.window`) and within the bounds that need no map.
        self.window = window(mode, p.dt, p.rounds, max_age)
        self.horizon = -1  # the newest step of the world's sensing heard
        self.consensus = MaxConsensus(agent_id, p.comm, p.rounds, self._send_round, window=self.window,
                                      sigma_max=p.rule.sigma_max, tolerate=p.rule.tolerate,
                                      on_drop=self._refused, on_discard=self._discarded)
        self.round_began = 0.0  # wall time the current round started (for ROUND_TIMEOUT)
        # (step, (σ_i, θ_i), its noise margin): the proposal of the last step it answered
        self.proposal: tuple[int, tuple[float, float], tuple[float, float]] = (-1, (1.0, 0.0), (0.0, 0.0))
        self.discards: dict[int, int] = {}  # F >= 1: values of each neighbour the trimmed max discarded
        self.agreed_at = -1  # the step it had answered when its last instance ended
        self.deferred: list[wire.Sensing] = []  # sensing that waits for an agreement to end
        self.withheld: tuple[bytes, int] | None = None  # a command (and its step) held back so the world waits ...
        self.holds: set[str] = set()  # ... for an agreement ("agreement") or for acks ("evasion")
        self.disagreements = 0  # instances that ended without every neighbour's values
        self.round_clock: dict[int, list[float]] = {}  # instance -> wall time each round began
        self.a1_timing: list[dict] = []  # per instance: seconds per round and in all (the benchmark's)
        self.unrecorded: list[tuple[int, list]] = []  # (instance, round log) not recorded yet
        # No agent left behind: the latest result is announced to the communication
        # neighbours every retry period (and after it changed); theirs are adopted at the next step.
        self.heard: list[tuple[int, wire.Agreed]] = []
        self.announce_now = False
        self.next_due = 0  # the step from which the next periodic announcement is due
        self.agreed_pub = None  # the publisher of the announcements, once the session is open
        self.instances: dict[int, dict] = {}  # what this agent did in each instance (agent_<i>.json)
        # Algorithm 2's notices: those of neighbours not yet due, and the acks this agent waits for.
        self.notices = NoticeBox()  # sender -> step -> wire.Evasion
        self.acks_pending: set[int] = set()
        self.ack_step = -1
        # Comm faults act here, on receipt, for every message from another agent.
        self.links = LinkFilter(agent_id, scenario.faults, scenario.run.dt, scenario.run.seed)
        # A restarted process writes its own files: agent_<i>.r<n>.rrd / .json.
        self.stem = f"agent_{agent_id}" + (f".r{restart}" if restart else "")

    @property
    def last_step(self) -> int:
        return -1 if self.state is None else self.state.last_step

    # --- callbacks (zenoh threads) ---------------------------------------------------

    def on_signal(self, signum, _frame) -> None:
        log.info("%s: signal %d, stopping", self.name, signum)
        self._halt()

    def on_launcher_gone(self) -> None:
        log.warning("%s: the launcher is gone (its liveliness token went away), stopping", self.name)
        self._halt()

    def _halt(self) -> None:
        self.stop.set()
        if self.latest is not None:
            self.latest.wake()  # a real-time loop waiting for sensing sees the stop at once

    def on_sensing(self, sample: zenoh.Sample) -> None:
        if self.latest is not None:
            self.latest.offer(sample.payload.to_bytes())
            return
        self.handle_sensing(sample.payload.to_bytes())

    def handle_sensing(self, payload: bytes) -> None:
        try:
            msg = wire.decode(payload, (wire.Sensing, wire.Stop), self.dim, "world")
        except wire.WireError as err:
            self.bad.drop(keys.sensing(self.run_id, self.id), err)
            return
        if isinstance(msg, wire.Stop):
            log.info("%s: world says stop (%s)", self.name, msg.reason)
            self.stop.set()
            return
        if self.stop.is_set() or self.state is None:
            return
        self._guarded(self._take, msg)

    def _take(self, msg: wire.Sensing) -> None:
        self._sensed(msg.step)
        if self.consensus.busy:
            if self.latest is not None:  # real time: only the newest is worth acting on, as in the mailbox
                self.deferred.clear()
            self.deferred.append(msg)  # acted on when the agreement ends
        else:
            self.act(msg)

    def _from_neighbour(self, sample: zenoh.Sample, cls: type[wire.Message]):
        """(sender id, message) from a neighbour's key, or None for a bad message (counted)."""
        j = keys.agent_of(str(sample.key_expr))
        try:
            return j, wire.decode(sample.payload.to_bytes(), cls, self.dim, keys.sender_name(j))
        except wire.WireError as err:
            self.bad.drop(str(sample.key_expr), err, keys.sender_name(j))
            return None

    def _refused(self, j: int, kind: str, why: str) -> None:
        """A round value Algorithm 1 would not keep (`MaxConsensus.receive`): counted."""
        self.bad.drop(keys.round_(self.run_id, j), wire.WireError(kind, why), keys.sender_name(j))

    def _discarded(self, j: int, why: str) -> None:
        """F >= 1: a value of neighbour j that the trimmed max did not take (a liar's, or an
        honest one too few others hold yet): counted, the first of each sender logged."""
        self.discards[j] = self.discards.get(j, 0) + 1
        if self.discards[j] == 1:
            text = f"{self.name}: discarded a value of agent {j}: {why}; further ones are only counted"
            log.warning("%s", text)
            self.rec.text(max(self.last_step, 0), text, level="WARN")

    def _guarded(self, work, *args) -> None:
        with self.lock:
            if self.law_failure:  # stopped in place: it neither steps nor takes part in Algorithm 1
                return
            try:
                work(*args)
            except Exception as exc:  # a bug here must end the process, not hang the world
                log.exception("%s: failed", self.name)
                self.failure.append(f"{type(exc).__name__}: {exc}")
                self.stop.set()

    def on_round(self, sample: zenoh.Sample) -> None:
        got = self._from_neighbour(sample, wire.Round)
        if got is not None and self.state is not None:
            # Comm faults act on Algorithm 1's rounds too: a lost round value is waited for
            # ROUND_TIMEOUT, then the round goes on without it; a delayed one is held in wall
            # time (lockstep holds the steps while an instance runs) and waited for.
            self._guarded(lambda: [self._on_round(*item)
                                   for item in self.links.offer(got[0], self.last_step, got, time.monotonic())])

    def on_agreed(self, sample: zenoh.Sample) -> None:
        got = self._from_neighbour(sample, wire.Agreed)
        if got is not None and self.state is not None:
            self._guarded(self._hold_announcement, *got)

    def on_status(self, sample: zenoh.Sample) -> None:
        got = self._from_neighbour(sample, wire.Status)
        if got is not None:
            self._guarded(lambda: [self.apply_status(*item) for item in self.links.offer(got[0], self.last_step, got)])

    def apply_status(self, j: int, msg: wire.Status) -> None:
        if self.state is None:
            return
        before = self.state
        self.state = agent_step.learn_offset(self.params, before, j, msg.offset)
        if self.state is not before:
            log.info("%s: neighbour %d changed its offset to %s", self.name, j, msg.offset.tolist())

    def on_fault(self, sample: zenoh.Sample) -> None:
        """A live fault the world added: comm faults from then on act in `self.links`."""
        try:
            msg = wire.decode(sample.payload.to_bytes(), wire.FaultNotice, self.dim, "world")
        except wire.WireError as err:
            self.bad.drop(str(sample.key_expr), err)
            return
        if msg.phase == "added":
            self.links.add(msg.fault)

    def on_query(self, query: zenoh.Query) -> None:
        query.reply(keys.status(self.run_id, self.id), wire.encode(wire.Status(self.name, 0, 0.0, self.params.offset)))

    # --- one step --------------------------------------------------------------------

    def _check(self, msg: wire.Sensing) -> wire.WireError | None:
        """Why a sensing message does not fit this agent, or None."""
        mine = self.params.neighbours
        # With a sensing link down the world sends a subset of N_i (A_ij = 0 for the rest).
        if msg.neighbours != mine and (len(set(msg.neighbours)) != len(msg.neighbours)
                                       or tuple(j for j in mine if j in msg.neighbours) != msg.neighbours):
            return wire.WireError("shape", f"neighbours {msg.neighbours}, expected {mine}")
        if len(msg.rel_neighbours) != len(msg.neighbours) or len(msg.rel_proximity) != len(msg.proximity):
            return wire.WireError("shape", "rows do not match the ids")
        if msg.step <= self.last_step:
            return wire.WireError("stale", f"step {msg.step} after {self.last_step}")
        return None

    def act(self, msg: wire.Sensing) -> None:
        if msg.step == self.last_step:
            return  # the world sent this step again (a copy may have been lost): answered already
        err = self._check(msg)
        if err is not None:
            self.bad.drop(keys.sensing(self.run_id, self.id), err)
            return
        for j, late in self.links.release(msg.step) + self.links.release_timed(time.monotonic()):
            if isinstance(late, wire.Agreed):
                self.heard.append((j, late))
            else:
                (self._on_round if isinstance(late, wire.Round) else self.apply_status)(j, late)
        self._take_announcements(msg.step)
        try:
            self.state, out = agent_step.step(self.params, self.state, msg)
        except agent_step.LawFailure as exc:
            self._law_failed(msg, str(exc))
            return
        self.consensus.at_step(self.last_step, self.horizon)
        self.seq += 1
        cmd = wire.encode_command(self.name, self.seq, msg.t, msg.step, out.terms.v, *self.state.agreed,
                                  int(out.terms.omega))
        self.proposal = (msg.step, out.proposal, out.margin)
        if out.start_agreement:
            self.holds.add("agreement")
            self.instances.setdefault(msg.step, {"instance": msg.step})["started"] = True
        self._announce(msg)  # before the command: in lockstep it is there before the next step
        if out.evasion is not None:
            # Algorithm 2: the agents that sense i stop (or resume) following it from the
            # next step; i holds its command until each has said it has.
            if self.params.senses_me:
                self.acks_pending, self.ack_step = set(self.params.senses_me), msg.step
                self.holds.add("evasion")
            self.seq += 1
            self.evasion_pub.put(wire.encode(wire.Evasion(self.name, self.seq, msg.t, msg.step, int(out.evasion))))
            self.rec.text(msg.step, f"{self.name} {'starts' if out.evasion else 'stops'} evading "
                                    f"(Omega_i = {int(out.evasion)})")
        if self.holds:
            self.withheld = (cmd, msg.step)
        else:
            self._send_command(cmd, msg.step)
        self.rec.step(msg, out.terms)  # after the command: the world waits for that, not for this
        self._apply_notices()
        # Real time: an agent can skip the step of an instance it heard of while behind.
        older = self.oldest_heard(msg.step) if self.latest is not None else None
        if older is not None:
            self._join(older)
        elif out.start_agreement or self.consensus.heard(msg.step):
            self._join(msg.step)

    def _law_failed(self, msg: wire.Sensing, reason: str) -> None:
        """Its law failed: the world learns why (instead of this step's command) and stops it
        in place. The process does nothing more but stays until the run's stop (exit 0, the
        reason in its log): its liveliness token going before the world has read the reason
        would be counted as a death."""
        self.law_failure = reason
        log.error("%s: %s at step %d; it stops", self.name, reason, msg.step)
        self.rec.text(msg.step, f"{self.name}: {reason} at step {msg.step}; it stops", level="ERROR")
        self.seq += 1
        self.cmd_pub.put(wire.encode(wire.LawFailure(self.name, self.seq, msg.t, msg.step, reason)))

    def run(self, conf: zenoh.Config) -> int:
        signal.signal(signal.SIGTERM, self.on_signal)
        signal.signal(signal.SIGINT, self.on_signal)
        p, rid = self.params, self.run_id
        self.rec = AgentRecorder(self.run_dir / f"{self.stem}.rrd", rid, self.id, self.dim, p.neighbours, p.dt,
                                 live=self.stream, stagger=self.latest is not None)
        with zenoh.open(conf) as session:
            try:
                code = self._serve(session)
            finally:
                self._finish()
        if self.failure:
            log.error("%s: %s", self.name, self.failure[0])
            return 1
        return code

    def _serve(self, session: zenoh.Session) -> int:
        p, rid = self.params, self.run_id
        self.cmd_pub = publisher(session, keys.command(rid, self.id))
        self.cmd_line = DelayLine(self.cmd_pub.put)
        status_pub = publisher(session, keys.status(rid, self.id))
        self.round_pub = publisher(session, keys.round_(rid, self.id))
        self.agreed_pub = publisher(session, keys.agreed(rid, self.id))
        self.evasion_pub = publisher(session, keys.evasion(rid, self.id))
        self.ack_pub = publisher(session, keys.ack(rid, self.id))
        # Keep every declaration referenced for the life of the session.
        declared = [session.declare_queryable(keys.status(rid, self.id), self.on_query),
                    session.declare_subscriber(keys.sensing(rid, self.id), self.on_sensing)]
        declared += [session.declare_subscriber(keys.status(rid, j), self.on_status) for j in p.neighbours]
        declared += [session.declare_subscriber(keys.round_(rid, j), self.on_round) for j in p.comm]
        declared += [session.declare_subscriber(keys.agreed(rid, j), self.on_agreed) for j in p.comm]
        declared += [session.declare_subscriber(keys.evasion(rid, j), self.on_evasion) for j in p.neighbours]
        declared += [session.declare_subscriber(keys.ack(rid, j), self.on_ack) for j in p.senses_me]
        declared.append(session.declare_subscriber(keys.faults(rid), self.on_fault))
        declared.append(watch_launcher(session, rid, self.on_launcher_gone))
        # A restarted agent rejoins a running swarm: a neighbour that does not answer soon
        # (it may be dead) counts as not sensed until its status comes.
        timeout = min(self.startup_timeout, RESTART_FETCH) if self.restart else self.startup_timeout
        try:
            offsets = fetch_offsets(session, rid, p.neighbours, self.dim, timeout, self.stop, partial=bool(self.restart))
        except TimeoutError as exc:
            log.error("%s: %s", self.name, exc)
            return 1
        if self.stop.is_set():
            return 0
        unknown = set(p.neighbours) - set(offsets)
        if unknown:
            log.warning("%s: no offset from neighbour(s) %s; not sensing them until they answer", self.name, sorted(unknown))
        with self.lock:
            self.state = agent_step.initial_state(p, offsets, unknown)
        status_pub.put(wire.encode(wire.Status(self.name, 0, 0.0, p.offset)))
        self.rec.text(0, f"{self.name} ready: senses {list(p.neighbours)}, u_i = {self.state.model.u_i.tolist()}")
        # One token per process (its session's zid): the world tells this process's end
        # from the end of any other token under agent i's key (world/health.py: Presence).
        token = session.liveliness().declare_token(keys.alive_agent(rid, self.id, str(session.info.zid())))
        log.info("%s: ready", self.name)
        ask_at = 0.0
        while not self.stop.is_set():
            self._turn()
            if self.state.unknown and time.monotonic() >= ask_at:  # keep asking the neighbours a restart could not reach
                ask_at = time.monotonic() + ASK_EVERY
                for j, offset in fetch_offsets(session, rid, tuple(sorted(self.state.unknown)), self.dim, 0.0,
                                               self.stop, partial=True).items():
                    # j and offset bound now: the lambda must not see a later neighbour's values
                    self._guarded(lambda j=j, offset=offset:
                                  self.apply_status(j, wire.Status(keys.sender_name(j), 0, 0.0, offset)))
        self.cmd_line.close()
        token.undeclare()
        del declared
        return 0

    def _turn(self) -> None:
        """One pass of the main loop: wait (in real time: for the newest sensing, and act on
        it), then end an Algorithm 1 round that has waited ROUND_TIMEOUT. The round's
        timeout is looked at after every sensing too: in real time sensing comes every
        step, and a round whose neighbour never answers must still end."""
        if self.latest is None:
            wait, due = (0.05 if self.consensus.busy else 0.2), self.links.next_timed()
            self.stop.wait(wait if due is None else max(0.0, min(wait, due - time.monotonic())))
        else:
            payload = self.latest.take(0.2)
            if payload is not None:
                if self.latest.waited > self.max_age:
                    self._guarded(lambda: self.act_stale(payload))
                else:
                    self.handle_sensing(payload)
        self._guarded(self._release_timed)
        self._guarded(self._expire_round)

    def _finish(self) -> None:
        step = max(self.last_step, 0)
        self._record_rounds()
        if self.bad.counts:
            self.rec.text(step, f"{self.name} dropped messages: {self.bad.counts}", level="WARN")
        if any(self.links.counts.values()):
            self.rec.text(step, f"{self.name} link faults: {self.links.counts}", level="WARN")
        self.rec.close()
        write_file(self.run_dir / f"{self.stem}.json", json.dumps(
            {"bad_messages": self.bad.counts, "bad_senders": self.bad.senders, "links": self.links.counts,
             "last_step": self.last_step,
             "agreement_warnings": self.disagreements, "algorithm1": self.a1_timing,
             "algorithm1_instances": [self.instances[k] for k in sorted(self.instances)],
             "stale_sensing": self.stale_sensing, "law_failure": self.law_failure,
             "discarded": {str(j): n for j, n in sorted(self.discards.items())}}))


def run(conf: zenoh.Config, scenario, agent_id: int, run_id: str, run_dir: Path, startup_timeout: float,
        restart: int = 0, mode: str = "lockstep", stream: str | None = None,
        max_age: float = RunOptions.command_max_age) -> int:
    return Agent(scenario, agent_id, run_id, run_dir, startup_timeout, restart, mode, stream, max_age).run(conf)
