"""The world process: owns the ground truth and steps it in lockstep.

Each step k it sends every agent, on that agent's own key, only what the agent senses at
s(k); it waits until every agent's command for step k has arrived, then integrates
eq. (1). It records to its own rerun file (`world.recorder`) and writes `world.json`
(the run's numbers) at the end, whatever the end was.
"""

from __future__ import annotations

import json
import logging
import queue
import signal
import threading
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import zenoh

from bus import keys, wire
from bus.session import publisher
from launcher import recording
from launcher.scenario import ScenarioError, check_fault, parse_fault
from world.faults import FaultSchedule, sensed
from world.health import AgentHealth
from world.kinematics import euler_step, obstacles_at, passage_rows, sense_all
from world.realtime import realtime_loop
from world.recorder import WorldRecorder
from world.reference import neighbour_rows

log = logging.getLogger("world")

PROGRESS_PERIOD = 0.5  # s of wall time between progress messages


class Lockstep:
    """The commands of the step in progress; filled from the zenoh callback thread."""

    def __init__(self, ids: tuple[int, ...], dim: int):
        self.ids = ids
        self.row = {i: r for r, i in enumerate(ids)}
        self.v = np.zeros((len(ids), dim))
        self.agreed = np.tile([1.0, 0.0], (len(ids), 1))  # (σ, θ) each agent applied
        self.got = np.zeros(len(ids), dtype=bool)
        self.expect = np.ones(len(ids), dtype=bool)  # the agents the step waits for
        self.accept = np.ones(len(ids), dtype=bool)  # the agents whose command counts
        self.step = -1
        self.lock = threading.Lock()
        self.complete = threading.Event()
        self.stale = 0

    def begin(self, step: int, expect: list[int] | None = None, accept: list[int] | None = None) -> None:
        """Step `step` waits for the commands of `expect` (default all) and takes those of
        `accept` (default `expect`); every other agent's velocity is zero."""
        with self.lock:
            self.step = step
            self.got[:] = False
            self.v[:] = 0.0
            self.expect[:] = expect is None
            self.accept[:] = expect is None and accept is None
            for i in expect or ():
                self.expect[self.row[i]] = True
            for i in (accept if accept is not None else expect) or ():
                self.accept[self.row[i]] = True
            self.complete.clear()
            if self.got[self.expect].all():
                self.complete.set()

    def offer(self, agent: int, msg: wire.Command) -> None:
        with self.lock:
            r = self.row[agent]
            if msg.step != self.step or self.got[r] or not self.accept[r]:
                self.stale += 1
                return
            self.v[r] = msg.v
            self.agreed[r] = (msg.sigma, msg.theta)
            self.got[r] = True
            if self.got[self.expect].all():
                self.complete.set()

    def drop(self, agent: int) -> None:
        """Stop waiting for `agent` this step (it died): its velocity is zero."""
        with self.lock:
            r = self.row[agent]
            self.expect[r] = self.accept[r] = self.got[r] = False
            self.v[r] = 0.0
            if self.got[self.expect].all():
                self.complete.set()

    def received(self) -> dict[int, bool]:
        with self.lock:
            return {i: bool(g) for i, g in zip(self.ids, self.got)}

    def missing(self) -> list[int]:
        with self.lock:
            return [i for i, g in zip(self.ids, self.got) if not g]


class World:
    def __init__(self, scenario, run_id: str, run_dir: Path, startup_timeout: float, command_timeout: float,
                 step_deadline: float = 2.0, mode: str = "lockstep"):
        self.sc, self.run_id, self.run_dir = scenario, run_id, run_dir
        self.mode, self.realtime = mode, None
        self.startup_timeout, self.command_timeout = startup_timeout, command_timeout
        self.step_deadline = step_deadline
        self.schedule = FaultSchedule(scenario.faults, scenario.run.dt, scenario.ids)
        self.health = AgentHealth(scenario.ids)
        self.requests: queue.Queue = queue.Queue()
        self.fault_counts = {"scheduled": len(scenario.faults), "live": 0, "refused": 0, "started": {}, "ended": {}}
        self.fault_intervals: list[dict] = []
        self.step_now = 0
        self.rows = neighbour_rows(scenario)
        self.neighbours = [scenario.out_neighbours(i) for i in scenario.ids]  # N_i, ids; rows of self.rows
        self.passages = passage_rows(scenario.passages)
        self.lockstep = Lockstep(scenario.ids, scenario.run.dim)
        self.stop = threading.Event()
        self.abort: list[str] = []  # the first entry is why the run ended early
        self.interrupted = False
        self.alive: set[int] = set()
        self.alive_changed = threading.Event()
        self.started = threading.Event()
        self.bad: dict[str, int] = {}
        self.steps_done = 0
        self.t_first = self.t_last = None
        self.seq = 0

    # --- callbacks (zenoh threads) ---------------------------------------------------

    def on_signal(self, signum, _frame) -> None:
        self.interrupted = True
        self.fail(f"interrupted by signal {signum}")

    def fail(self, reason: str) -> None:
        self.abort.append(reason)
        self.stop.set()
        self.lockstep.complete.set()  # wake a step that waits for commands

    def on_command(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        try:
            agent = keys.agent_of(key)
            if agent not in self.lockstep.row:
                raise wire.WireError("sender", f"no agent {agent} in this run")
            msg = wire.decode(sample.payload.to_bytes(), wire.Command, self.sc.run.dim, keys.sender_name(agent))
        except (wire.WireError, ValueError) as err:
            kind = getattr(err, "kind", "key")
            self.bad[kind] = self.bad.get(kind, 0) + 1
            if self.bad[kind] == 1:
                log.warning("dropped a bad command on %s (%s); further ones are only counted", key, err)
            return
        self.lockstep.offer(agent, msg)

    def on_alive(self, sample: zenoh.Sample) -> None:
        agent = keys.agent_of(str(sample.key_expr))
        if agent not in self.lockstep.row:
            return
        if sample.kind == zenoh.SampleKind.PUT:
            self.alive.add(agent)
            if self.started.is_set():
                self.health.token_back(agent, self.step_now)
        else:
            self.alive.discard(agent)
            if self.started.is_set() and not self.stop.is_set():
                # Not a failure: the agent stops where it is, the others go on (docs/faults.md).
                self.health.token_gone(agent, self.step_now)
                self.lockstep.drop(agent)
        self.alive_changed.set()

    def on_fault_request(self, sample: zenoh.Sample) -> None:
        try:
            msg = wire.decode(sample.payload.to_bytes(), wire.FaultRequest, self.sc.run.dim)
            table = json.loads(msg.fault)
        except (wire.WireError, ValueError) as err:
            kind = getattr(err, "kind", "type")
            self.bad[kind] = self.bad.get(kind, 0) + 1
            if self.bad[kind] == 1:
                log.warning("dropped a bad fault request (%s); further ones are only counted", err)
            return
        self.requests.put(table)

    # --- the process -----------------------------------------------------------------

    def run(self, conf: zenoh.Config) -> int:
        sc = self.sc
        signal.signal(signal.SIGTERM, self.on_signal)
        signal.signal(signal.SIGINT, self.on_signal)
        rec = recording.open_stream(self.run_dir / "world.rrd", self.run_id, recording.blueprint(sc.run.dim))
        self.recorder = WorldRecorder(rec, sc)
        with zenoh.open(conf) as session:
            self.pubs = {i: publisher(session, keys.sensing(self.run_id, i)) for i in sc.ids}
            self.progress = session.declare_publisher(keys.progress(self.run_id))
            declared = [
                session.declare_subscriber(keys.all_commands(self.run_id), self.on_command),
                session.liveliness().declare_subscriber(keys.alive_agents(self.run_id), self.on_alive, history=True),
                session.declare_subscriber(keys.control_fault(self.run_id), self.on_fault_request),
            ]
            self.fault_pub = publisher(session, keys.faults(self.run_id))
            token = session.liveliness().declare_token(keys.alive_world(self.run_id))
            try:
                if self.wait_for_agents():
                    if self.mode == "realtime":
                        self.realtime = realtime_loop(self)
                    else:
                        self.step_loop()
            finally:
                self.finish()
                token.undeclare()
                del declared
                recording.close_stream(rec)
        if not self.abort:
            return 0
        return 130 if self.interrupted else 1

    def wait_for_agents(self) -> bool:
        deadline = time.monotonic() + self.startup_timeout
        want = set(self.sc.ids)
        while self.alive != want:
            if self.stop.is_set():
                return False
            if time.monotonic() > deadline:
                self.fail(f"agent(s) {sorted(want - self.alive)} not ready within {self.startup_timeout:g} s")
                return False
            self.alive_changed.wait(0.1)
            self.alive_changed.clear()
        self.started.set()
        return True

    def step_loop(self) -> None:
        sc = self.sc
        dt, K = sc.run.dt, sc.run.steps
        log.info("all %d agents ready; stepping %d steps", sc.n, K)
        self.recorder.event(0, f"all {sc.n} agents ready; {K} steps of {dt:g} s")
        s = sc.start
        self.recorder.record(0, s)
        self.t_first = time.time()
        t_progress = t_flush = time.monotonic()
        all_down_since = None
        for k in range(K):
            if self.stop.is_set():
                return
            self.step_now = k
            self.apply_faults(k)
            up = self.health.up()
            self.lockstep.begin(k, up, up + self.health.late())
            for i in set(up) - set(self.health.up()):  # died since: do not wait for it
                self.lockstep.drop(i)
            self.publish_sensing(k, s)
            if not self.lockstep.complete.wait(self.step_deadline) and not self.stop.is_set():
                self.health.missed_deadline(self.lockstep.missing(), k, self.step_deadline)
            self.health.step_done(k, self.lockstep.received())
            for level, text in self.health.take_events():
                (log.warning if level == "WARN" else log.info)("%s", text)
                self.recorder.event(k, text, level=level)
            if up:
                all_down_since = None
            elif all_down_since is None:
                all_down_since = time.monotonic()
            elif time.monotonic() - all_down_since > self.command_timeout:
                self.fail(f"no agent has answered for {self.command_timeout:g} s (step {k})")
            if self.stop.is_set():
                return
            v = self.lockstep.v.copy()
            s = euler_step(s, v, dt)
            self.recorder.record(k + 1, s, v, self.lockstep.agreed)
            self.steps_done = k + 1
            self.t_last = time.time()
            if time.monotonic() - t_progress > PROGRESS_PERIOD:
                t_progress = time.monotonic()
                self.publish_progress()
            if time.monotonic() - t_flush > recording.FLUSH_PERIOD:
                t_flush = time.monotonic()
                self.recorder.flush()

    def apply_faults(self, k: int) -> None:
        """Take live fault requests, then start and end the faults due at step k."""
        sc = self.sc
        while not self.requests.empty():
            table = self.requests.get()
            try:
                f = parse_fault(table, "live fault")
                check_fault(f, "live fault", set(sc.ids))
            except ScenarioError as exc:
                self.fault_counts["refused"] += 1
                log.warning("refused a live fault: %s", exc)
                self.recorder.event(k, f"refused a live fault: {exc}", level="WARN")
                continue
            f = replace(f, at=k * sc.run.dt + f.at)
            n = self.schedule.add(f)
            self.fault_counts["live"] += 1
            self.recorder.event(k, f"live fault #{n} added: {json.dumps(f.as_table())}")
            self.publish_fault(n, "added", k, f)
        for n, f, phase in self.schedule.transitions(k):
            counts = self.fault_counts["started" if phase == "start" else "ended"]
            counts[f.kind] = counts.get(f.kind, 0) + 1
            if phase == "start":  # for formation report's shading: [start, end) in simulated s
                self.fault_intervals.append({"fault": n, "kind": f.kind, "start": k * sc.run.dt, "end": None})
            else:
                for iv in self.fault_intervals:
                    if iv["fault"] == n and iv["end"] is None:
                        iv["end"] = k * sc.run.dt
            text = f"fault #{n} {f.kind} {'starts' if phase == 'start' else 'ends'}: {json.dumps(f.as_table())}"
            log.info("%s", text)
            self.recorder.event(k, text, level="WARN" if phase == "start" else "INFO")
            self.publish_fault(n, phase, k, f)
            if f.kind == "kill" and phase == "start":
                self.health.killed(f.agent, k)

    def publish_fault(self, n: int, phase: str, k: int, f) -> None:
        self.seq += 1
        self.fault_pub.put(wire.encode(wire.FaultNotice("world", self.seq, k * self.sc.run.dt, n, phase, k,
                                                         json.dumps(f.as_table()))))

    def publish_sensing(self, k: int, s: np.ndarray) -> None:
        sc = self.sc
        t = k * sc.run.dt
        cut = self.schedule.sensing_cut(k)
        ids = list(self.neighbours)
        rows = list(self.rows)
        if cut:  # A_ij = 0 for a cut link: i does not sense j (its proximity sensor still works)
            for r, i in enumerate(sc.ids):
                ids[r] = sensed(i, ids[r], cut)
                rows[r] = np.array([sc.index(j) for j in ids[r]], dtype=int)
        seen_all = sense_all(s, rows, sc.control.d, obstacles_at(sc.all_obstacles, t), sc.sensing_range, self.passages)
        for r, (i, seen) in enumerate(zip(sc.ids, seen_all)):
            neighbours = ids[r]
            self.seq += 1
            self.pubs[i].put(wire.encode(wire.Sensing(
                "world", self.seq, t, k, neighbours, seen.rel_neighbours,
                tuple(sc.ids[j] for j in seen.proximity), seen.rel_proximity, seen.rel_obstacles,
                seen.rel_circles, seen.circle_radii, seen.circle_velocities, seen.passages)))

    def publish_progress(self) -> None:
        k, K = self.steps_done, self.sc.run.steps
        elapsed = self.t_last - self.t_first
        rate = k / elapsed if elapsed > 0 else 0.0
        self.progress.put(wire.encode(wire.Progress("world", k, k * self.sc.run.dt, k - 1, K, rate)))

    def finish(self) -> None:
        """Tell the agents to stop, flush the recording, write world.json."""
        sc, done = self.sc, self.steps_done
        self.stop.set()  # from here, a token that goes is an agent that was told to stop
        reason = self.abort[0] if self.abort else "completed"
        for i in sc.ids:
            self.pubs[i].put(wire.encode(wire.Stop("world", 0, done * sc.run.dt, reason)))
        if self.started.is_set():
            self.recorder.flush()
        if self.abort:
            log.error("%s", reason)
            self.recorder.event(done, reason, level="ERROR")
        elif self.started.is_set():
            self.recorder.event(done, f"completed: {done} steps, t = {done * sc.run.dt:g} s")
        if self.started.is_set():
            for n, (f, (k0, k1)) in enumerate(zip(self.schedule.faults, self.schedule.windows)):
                if k0 < done < k1:
                    self.recorder.event(done, f"fault #{n} {f.kind} still active at the end: {json.dumps(f.as_table())}")
        if self.started.is_set() and (self.schedule.faults or any(self.health.counts.values())):
            self.recorder.event(done, f"faults: {json.dumps(self.fault_counts | self.health.counts)}")
        status = "completed" if not self.abort else ("interrupted" if self.interrupted else "failed")
        elapsed = (self.t_last - self.t_first) if self.t_first and self.t_last else 0.0
        stats = {
            "status": status,
            "reason": self.abort[0] if self.abort else None,
            "n": sc.n,
            "dt": sc.run.dt,
            "steps": sc.run.steps,
            "steps_done": done,
            "sim_time": done * sc.run.dt,
            "wall_first_step": self.t_first,
            "wall_last_step": self.t_last,
            "steps_per_second": done / elapsed if elapsed > 0 else None,
            "bad_messages": self.bad,
            "stale_commands": self.lockstep.stale,
            "step_deadline": self.step_deadline,
            "faults": self.fault_counts | self.health.counts,
            "fault_intervals": self.fault_intervals,
            "mode": self.mode,
        }
        if self.realtime is not None:
            stats["realtime"] = self.realtime
        if self.started.is_set():
            stats.update(self.recorder.numbers(done))
        (self.run_dir / "world.json").write_text(json.dumps(stats, indent=2))


def run(conf: zenoh.Config, scenario, run_id: str, run_dir: Path,
        startup_timeout: float = 60.0, command_timeout: float = 10.0, step_deadline: float = 2.0,
        mode: str = "lockstep") -> int:
    return World(scenario, run_id, run_dir, startup_timeout, command_timeout, step_deadline, mode).run(conf)
