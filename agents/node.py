"""An agent process: the leader or one follower.

A thin loop around `agents.controller`: it subscribes to its own sensing key and to the
status keys of the agents it senses, answers queries for its own status, and for every
sensing message publishes one velocity command. It logs what it sensed and the terms of
its law to its own recording.
"""

from __future__ import annotations

import json
import logging
import signal
import threading
import time
from pathlib import Path

import numpy as np
import rerun as rr
import zenoh

from agents.agreement import agreement_rounds, passage_proposal, passed_any, retry_steps, should_start
from agents.consensus import MaxConsensus
from agents.controller import build_model, command, velocity_estimate
from agents.latest import LatestSample
from bus import keys, wire
from bus.faults import LinkFilter
from bus.session import publisher
from launcher import recording
from launcher.scenario import ScenarioError, parse_fault

log = logging.getLogger("agent")

ROUND_TIMEOUT = 0.2  # s of wall time an Algorithm 1 round waits for a neighbour's value

RESTART_FETCH = 3.0  # s a restarted agent waits for its neighbours' offsets


class BadMessages:
    """Counts dropped messages by kind; logs the first of each kind only."""

    def __init__(self, who: str):
        self.who, self.counts = who, {}

    def drop(self, key: str, err: wire.WireError) -> None:
        n = self.counts.get(err.kind, 0) + 1
        self.counts[err.kind] = n
        if n == 1:
            log.warning("%s: dropped a bad message on %s (%s); further ones of this kind are only counted",
                        self.who, key, err)


def fetch_offsets(session: zenoh.Session, run: str, neighbours: tuple[int, ...], dim: int,
                  timeout: float, stop: threading.Event | None = None, partial: bool = False) -> dict[int, np.ndarray]:
    """Ask each sensed neighbour for its offset δ_j, retrying until `timeout` seconds (or
    `stop`). With `partial`, return what was found by then instead of raising."""
    found: dict[int, np.ndarray] = {}
    deadline = time.monotonic() + timeout
    while len(found) < len(neighbours) and not (stop is not None and stop.is_set()):
        for j in neighbours:
            if j in found:
                continue
            for reply in session.get(keys.status(run, j), timeout=1.0):
                if reply.ok is None:
                    continue
                try:
                    msg = wire.decode(reply.ok.payload.to_bytes(), wire.Status, dim, keys.sender_name(j))
                except wire.WireError as err:
                    log.warning("bad status reply from agent %d: %s", j, err)
                    continue
                found[j] = msg.offset
        if len(found) < len(neighbours):
            if time.monotonic() > deadline:
                if partial:
                    break
                missing = sorted(set(neighbours) - set(found))
                raise TimeoutError(f"no status from neighbour(s) {missing} within {timeout:g} s")
            time.sleep(0.05)
    return found


class Agent:
    def __init__(self, scenario, agent_id: int, run_id: str, run_dir: Path, startup_timeout: float,
                 restart: int = 0, mode: str = "lockstep"):
        sc = self.sc = scenario
        # Real time: the callback only keeps the newest payload; the main thread acts on it.
        self.latest = LatestSample() if mode == "realtime" else None
        self.id, self.run_id, self.run_dir = agent_id, run_id, run_dir
        self.startup_timeout = startup_timeout
        self.name = keys.sender_name(agent_id)
        self.dim = sc.run.dim
        self.offset = np.array(sc.agent(agent_id).offset, float)
        self.neighbours = sc.out_neighbours(agent_id)
        self.offsets: dict[int, np.ndarray] = {}
        self.model = None
        self.stop = threading.Event()
        self.failure: list[str] = []
        self.bad = BadMessages(self.name)
        self.seq = 0
        self.last_step = -1
        # Algorithm 1 (Sec. 3.2): all state below is guarded by self.lock.
        self.lock = threading.RLock()
        self.comm = sc.comm_neighbours(agent_id)
        self.consensus = MaxConsensus(agent_id, self.comm, agreement_rounds(sc), self._send_round)
        self.round_began = 0.0  # wall time the current round started (for ROUND_TIMEOUT)
        self.agreed = (1.0, 0.0)  # (σ, θ)
        self.last_instance = -(10**9)
        self.proposals: dict[int, tuple[float, float]] = {}  # step -> this agent's (σ_i, θ_i)
        self.passage_memory: dict = {}
        self.deferred: list[wire.Sensing] = []  # sensing that waits for an agreement to end
        self.withheld: bytes | None = None  # a command held back so the world waits ...
        self.holds: set[str] = set()  # ... for an agreement ("agreement") or for acks ("evasion")
        self.a1_row = 0
        self.disagreements = 0  # instances that ended without every neighbour's values
        self.round_clock: dict[int, list[float]] = {}  # instance -> wall time each round began
        self.a1_timing: list[dict] = []  # per instance: seconds per round and in all (the benchmark's)
        # Algorithm 2: Ω_i, the neighbours this agent stops following, notices not yet due.
        self.senses_me = sc.in_neighbours(agent_id)
        self.evading = False
        self.v_est = np.zeros(self.dim)  # the agent's smoothed velocity, for eq. (11)
        self.held_u_o = None  # u^o_i, fixed when Ω_i rose
        self.muted: frozenset = frozenset()
        self.notices: list[wire.Evasion] = []
        self.acks_pending: set[int] = set()
        self.ack_step = -1
        # Comm faults act here, on receipt, for every message from another agent.
        self.links = LinkFilter(agent_id, sc.faults, sc.run.dt, sc.run.seed)
        # A restarted process writes its own files: agent_<i>.r<n>.rrd / .json.
        self.stem = f"agent_{agent_id}" + (f".r{restart}" if restart else "")
        self.t_flush = time.monotonic()
        self.restart = restart
        self.unknown: set[int] = set()  # neighbours whose offset a restart could not fetch

    # --- callbacks (zenoh threads) ---------------------------------------------------

    def on_signal(self, signum, _frame) -> None:
        log.info("%s: signal %d, stopping", self.name, signum)
        self.stop.set()
        if self.latest is not None:
            self.latest.wake()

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
        if self.stop.is_set() or self.model is None:
            return
        self._guarded(lambda: self.deferred.append(msg) if self.consensus.busy else self.act(msg))

    def on_round(self, sample: zenoh.Sample) -> None:
        got = self._from_neighbour(sample, wire.Round)
        if got is None:
            return
        j, msg = got
        if self.model is not None:
            # Comm faults act on Algorithm 1's rounds too: a lost round value is waited for
            # ROUND_TIMEOUT, then the round goes on without it.
            self._guarded(lambda: [self._on_round(*item) for item in self.links.offer(j, self.last_step, (j, msg))])

    def _from_neighbour(self, sample: zenoh.Sample, cls: type[wire.Message]):
        """(sender id, message) from a neighbour's key, or None for a bad message (counted)."""
        j = keys.agent_of(str(sample.key_expr))
        try:
            return j, wire.decode(sample.payload.to_bytes(), cls, self.dim, keys.sender_name(j))
        except wire.WireError as err:
            self.bad.drop(str(sample.key_expr), err)
            return None

    def _guarded(self, work) -> None:
        with self.lock:
            try:
                work()
            except Exception as exc:  # a bug here must end the process, not hang the world
                log.exception("%s: failed", self.name)
                self.failure.append(f"{type(exc).__name__}: {exc}")
                self.stop.set()

    def on_status(self, sample: zenoh.Sample) -> None:
        got = self._from_neighbour(sample, wire.Status)
        if got is None:
            return
        j, msg = got
        with self.lock:
            for j, msg in self.links.offer(j, self.last_step, (j, msg)):
                self.apply_status(j, msg)

    def apply_status(self, j: int, msg: wire.Status) -> None:
        if self.model is not None and (j in self.unknown or not np.array_equal(self.offsets[j], msg.offset)):
            self.unknown.discard(j)
            self.offsets[j] = msg.offset
            self.model = build_model(self.sc, self.id, self.offsets, *self.agreed, self.muted)
            log.info("%s: neighbour %d changed its offset to %s", self.name, j, msg.offset.tolist())

    def on_fault(self, sample: zenoh.Sample) -> None:
        """A live fault the world added: comm faults from then on act in `self.links`."""
        try:
            msg = wire.decode(sample.payload.to_bytes(), wire.FaultNotice, self.dim, "world")
            fault = parse_fault(json.loads(msg.fault), "fault") if msg.phase == "added" else None
        except wire.WireError as err:
            self.bad.drop(str(sample.key_expr), err)
            return
        except (ValueError, ScenarioError) as err:
            self.bad.drop(str(sample.key_expr), wire.WireError("type", f"fault: {err}"))
            return
        if fault is not None:
            self.links.add(fault)

    def on_query(self, query: zenoh.Query) -> None:
        query.reply(keys.status(self.run_id, self.id), wire.encode(wire.Status(self.name, 0, 0.0, self.offset)))

    # --- one step --------------------------------------------------------------------

    def act(self, msg: wire.Sensing) -> None:
        key = keys.sensing(self.run_id, self.id)
        # With a sensing link down the world sends a subset of N_i (A_ij = 0 for the rest).
        if (msg.neighbours != self.model.neighbours
                and (len(set(msg.neighbours)) != len(msg.neighbours)
                     or tuple(j for j in self.model.neighbours if j in msg.neighbours) != msg.neighbours)):
            self.bad.drop(key, wire.WireError("shape", f"neighbours {msg.neighbours}, expected {self.model.neighbours}"))
            return
        if len(msg.rel_neighbours) != len(msg.neighbours) or len(msg.rel_proximity) != len(msg.proximity):
            self.bad.drop(key, wire.WireError("shape", "rows do not match the ids"))
            return
        if msg.step <= self.last_step:
            self.bad.drop(keys.sensing(self.run_id, self.id), wire.WireError("stale", f"step {msg.step} after {self.last_step}"))
            return
        for j, late in self.links.release(msg.step):
            if isinstance(late, wire.Round):
                self._on_round(j, late)
            else:
                self.apply_status(j, late)
        ids, rel = msg.neighbours, msg.rel_neighbours
        if self.unknown:  # a neighbour whose offset is unknown counts as not sensed (A_ij = 0)
            keep = [r for r, j in enumerate(ids) if j not in self.unknown]
            ids, rel = tuple(ids[r] for r in keep), rel[keep]
        terms = command(self.model, msg.t, rel, msg.rel_proximity, msg.rel_obstacles, msg.rel_circles,
                        msg.circle_radii, msg.circle_velocities, self.v_est, self.held_u_o, ids)
        self.v_est = velocity_estimate(self.v_est, terms.v, self.sc.run.dt)
        self.held_u_o = terms.hold
        self.seq += 1
        cmd = wire.encode(wire.Command(self.name, self.seq, msg.t, msg.step, terms.v, *self.agreed))
        self.last_step = msg.step
        p = self.prefix
        row = {f"{p}/law/F_s": terms.F_s, f"{p}/law/f_a": terms.f_a, f"{p}/law/f_o": terms.f_o,
               f"{p}/law/u_o": terms.u_o, f"{p}/law/omega": (float(terms.omega),),
               f"{p}/law/v": terms.v, f"{p}/sensed/proximity_count": (len(msg.proximity),)}
        sensed = dict(zip(msg.neighbours, msg.rel_neighbours))
        for j in self.neighbours:  # a neighbour not sensed this step is recorded as NaN
            row[f"{p}/sensed/{j}"] = sensed.get(j, np.full(self.dim, np.nan))
        self.columns.append(msg.step, row)
        if time.monotonic() - self.t_flush > recording.FLUSH_PERIOD:
            # A SIGKILLed agent keeps everything up to here (docs/faults.md).
            self.t_flush = time.monotonic()
            self.columns.flush()
            self.rec.flush(timeout_sec=5.0)
        # Algorithm 1: an agent that needs another (σ, θ) starts an agreement and holds its
        # command back, so the world does not advance until every agent has taken part.
        proposal, self.passage_memory = passage_proposal(msg.passages, self.model.known_offsets, self.sc.control.d,
                                                         self.passage_memory)
        self.proposals = {msg.step: proposal}
        trigger = should_start(proposal, self.agreed, msg.step - self.last_instance, self.retry_steps,
                               passed_any(self.passage_memory))
        if trigger:
            self.holds.add("agreement")
        # Algorithm 2: when Ω_i changes, the agents that sense i stop (or resume) following
        # it from the next step; i holds its command until each has said it has.
        if terms.omega != self.evading:
            self.evading = terms.omega
            if self.senses_me:
                self.acks_pending, self.ack_step = set(self.senses_me), msg.step
                self.holds.add("evasion")
            self.seq += 1
            self.evasion_pub.put(wire.encode(wire.Evasion(self.name, self.seq, msg.t, msg.step, int(terms.omega))))
            recording.text(self.rec, f"log/agent_{self.id}", msg.step, self.dt_ns,
                           f"{self.name} {'starts' if terms.omega else 'stops'} evading (Omega_i = {int(terms.omega)})")
        if self.holds:
            self.withheld = cmd
        else:
            self.cmd_pub.put(cmd)
        self._apply_notices()
        if trigger or msg.step in self.consensus.heard_of():
            self._join(msg.step)

    def _release(self, reason: str) -> None:
        self.holds.discard(reason)
        if not self.holds and self.withheld is not None:
            self.cmd_pub.put(self.withheld)
            self.withheld = None

    def _apply_notices(self) -> None:
        """Apply the evasion notices of steps this agent has answered; ack each."""
        due = [n for n in self.notices if n.step <= self.last_step]
        if not due:
            return
        self.notices = [n for n in self.notices if n.step > self.last_step]
        muted = set(self.muted)
        for n in due:
            j = int(n.sender.split("-")[1])
            (muted.add if n.evading else muted.discard)(j)
            self.seq += 1
            self.ack_pub.put(wire.encode(wire.Ack(self.name, self.seq, n.t, n.step, j)))
        if frozenset(muted) != self.muted:
            self.muted = frozenset(muted)
            self.model = build_model(self.sc, self.id, self.offsets, *self.agreed, self.muted)
            log.info("%s: not following %s (step %d)", self.name, sorted(self.muted), self.last_step)

    def on_evasion(self, sample: zenoh.Sample) -> None:
        got = self._from_neighbour(sample, wire.Evasion)
        if got is None:
            return
        j, msg = got

        def note():
            self.notices.append(msg)
            self._apply_notices()
        self._guarded(note)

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

    def _join(self, instance: int) -> None:
        self.last_instance = instance
        done = self.consensus.start(instance, self.proposals[instance])
        if done is not None:
            self._agreed(instance, done)

    def _on_round(self, sender: int, msg: wire.Round) -> None:
        done = self.consensus.receive(msg.instance, msg.round, sender, (msg.sigma, msg.theta))
        if done is not None:
            self._agreed(msg.instance, done)
        elif not self.consensus.busy and msg.instance == self.last_step and msg.instance in self.consensus.heard_of():
            self._join(msg.instance)  # we answered that step already: join with what we proposed then

    def _send_round(self, instance: int, round_: int, value: tuple[float, float]) -> None:
        self.round_began = time.monotonic()
        self.round_clock.setdefault(instance, []).append(self.round_began)
        self.seq += 1
        self.round_pub.put(wire.encode(wire.Round(self.name, self.seq, instance * self.sc.run.dt, instance, round_, *value)))

    def _expire_round(self) -> None:
        """Bounded wait (lockstep): a round that waited ROUND_TIMEOUT goes on without the
        values that did not come."""
        if self.consensus.busy and time.monotonic() - self.round_began > ROUND_TIMEOUT:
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
        for round_, sent, received, kept, missing in finished.log:
            recording.set_time(self.rec, instance, self.dt_ns)
            self.rec.set_time("a1_row", sequence=self.a1_row)
            self.a1_row += 1
            self.rec.log(f"{self.prefix}/algorithm1", rr.Scalars([instance, round_, *sent, *kept, len(missing)]))
            self.rec.log(f"{self.prefix}/algorithm1/rounds", rr.TextLog(
                f"instance {instance} round {round_}: sent {sent}, received {dict(sorted(received.items()))}, kept {kept}"
                + (f", no value from {list(missing)}" if missing else "")))
        self.rec.reset_time()
        if finished.missing:
            # Without every neighbour's value the max may not have reached everyone: say so
            # rather than use it silently. The larger (more contracted) value is kept.
            warning = (f"{self.name}: Algorithm 1 instance {instance} may not be agreed: no value from "
                       + "; ".join(f"{list(miss)} in round {r}" for r, miss in sorted(finished.missing.items()))
                       + f"; using (sigma, theta) = {value}")
            log.warning("%s", warning)
            recording.text(self.rec, f"log/agent_{self.id}", instance, self.dt_ns, warning, level="WARN")
            self.disagreements += 1
        if value != self.agreed:
            log.info("%s: agreed (sigma, theta) = %s at step %d", self.name, value, instance)
            self.agreed = value
            self.model = build_model(self.sc, self.id, self.offsets, *value, self.muted)
        self._release("agreement")
        while self.deferred and not self.consensus.busy:
            self.act(self.deferred.pop(0))

    # --- the process -----------------------------------------------------------------

    def run(self, conf: zenoh.Config) -> int:
        signal.signal(signal.SIGTERM, self.on_signal)
        signal.signal(signal.SIGINT, self.on_signal)
        m, rid = self.dim, self.run_id
        self.dt_ns = dt_ns = recording.dt_nanoseconds(self.sc.run.dt)
        self.retry_steps = retry_steps(self.sc.run.dt)
        rec = self.rec = recording.open_stream(self.run_dir / f"{self.stem}.rrd", rid)
        self.prefix = p = f"agents/{self.id}"
        series = {f"{p}/law/{term}": m for term in ("F_s", "f_a", "f_o", "u_o", "v")}
        series[f"{p}/law/omega"] = 1
        series |= {f"{p}/sensed/{j}": m for j in self.neighbours}
        series[f"{p}/sensed/proximity_count"] = 1
        self.columns = recording.StepColumns(rec, dt_ns, series)
        with zenoh.open(conf) as session:
            try:
                self.cmd_pub = publisher(session, keys.command(rid, self.id))
                status_pub = publisher(session, keys.status(rid, self.id))
                self.round_pub = publisher(session, keys.round_(rid, self.id))
                self.evasion_pub = publisher(session, keys.evasion(rid, self.id))
                self.ack_pub = publisher(session, keys.ack(rid, self.id))
                # Keep every declaration referenced for the life of the session.
                declared = [session.declare_queryable(keys.status(rid, self.id), self.on_query),
                            session.declare_subscriber(keys.sensing(rid, self.id), self.on_sensing)]
                declared += [session.declare_subscriber(keys.status(rid, j), self.on_status) for j in self.neighbours]
                declared += [session.declare_subscriber(keys.round_(rid, j), self.on_round) for j in self.comm]
                declared += [session.declare_subscriber(keys.evasion(rid, j), self.on_evasion) for j in self.neighbours]
                declared += [session.declare_subscriber(keys.ack(rid, j), self.on_ack) for j in self.senses_me]
                declared.append(session.declare_subscriber(keys.faults(rid), self.on_fault))
                # A restarted agent rejoins a running swarm: a neighbour that does not
                # answer soon (it may be dead) counts as not sensed until its status comes.
                timeout = min(self.startup_timeout, RESTART_FETCH) if self.restart else self.startup_timeout
                try:
                    self.offsets.update(fetch_offsets(session, rid, self.neighbours, m, timeout, self.stop,
                                                      partial=bool(self.restart)))
                except TimeoutError as exc:
                    log.error("%s: %s", self.name, exc)
                    return 1
                if self.stop.is_set():
                    return 0
                self.unknown = set(self.neighbours) - set(self.offsets)
                for j in self.unknown:
                    self.offsets[j] = self.offset  # a placeholder; A_ij = 0 while unknown
                if self.unknown:
                    log.warning("%s: no offset from neighbour(s) %s; not sensing them until they answer",
                                self.name, sorted(self.unknown))
                self.model = build_model(self.sc, self.id, self.offsets)
                status_pub.put(wire.encode(wire.Status(self.name, 0, 0.0, self.offset)))
                recording.text(rec, f"log/agent_{self.id}", 0, dt_ns,
                               f"{self.name} ready: senses {list(self.neighbours)}, u_i = {self.model.u_i.tolist()}")
                token = session.liveliness().declare_token(keys.alive_agent(rid, self.id))
                log.info("%s: ready", self.name)
                while not self.stop.is_set():
                    if self.latest is None:
                        self.stop.wait(0.05 if self.consensus.busy else 0.2)
                        self._guarded(self._expire_round)
                    else:  # real time: act on the newest sensing only
                        payload = self.latest.take(0.2)
                        if payload is not None:
                            self.handle_sensing(payload)
                            continue
                        self._guarded(self._expire_round)
                    if self.unknown:  # keep asking the neighbours a restart could not reach
                        for j, offset in fetch_offsets(session, rid, tuple(sorted(self.unknown)), m, 0.0,
                                                       self.stop, partial=True).items():
                            with self.lock:
                                self.apply_status(j, wire.Status(keys.sender_name(j), 0, 0.0, offset))
                token.undeclare()
                del declared
            finally:
                self.columns.flush()
                if self.bad.counts:
                    recording.text(rec, f"log/agent_{self.id}", max(self.last_step, 0), dt_ns,
                                   f"{self.name} dropped messages: {self.bad.counts}", level="WARN")
                if any(self.links.counts.values()):
                    recording.text(rec, f"log/agent_{self.id}", max(self.last_step, 0), dt_ns,
                                   f"{self.name} link faults: {self.links.counts}", level="WARN")
                recording.close_stream(rec)
                (self.run_dir / f"{self.stem}.json").write_text(json.dumps(
                    {"bad_messages": self.bad.counts, "links": self.links.counts, "last_step": self.last_step,
                     "agreement_warnings": self.disagreements, "algorithm1": self.a1_timing}))
        if self.failure:
            log.error("%s: %s", self.name, self.failure[0])
            return 1
        return 0


def run(conf: zenoh.Config, scenario, agent_id: int, run_id: str, run_dir: Path, startup_timeout: float = 60.0,
        restart: int = 0, mode: str = "lockstep") -> int:
    return Agent(scenario, agent_id, run_id, run_dir, startup_timeout, restart, mode).run(conf)
