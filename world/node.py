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
from pathlib import Path

import numpy as np
import zenoh

from formation_swarm import recording
from formation_swarm.bus import keys, wire
from formation_swarm.bus.access import write_file
from formation_swarm.bus.lifecycle import watch_launcher
from formation_swarm.bus.session import publisher
from formation_swarm.core import noise
from formation_swarm.core.agreement import retry_steps
from formation_swarm.core.consensus import ROUND_TIMEOUT
from formation_swarm.core.disagreement import Disagreement, agreement_bound, realtime_bound
from formation_swarm.core.faultschedule import FaultSchedule, sensed
from formation_swarm.core.kinematics import (
    clip_speed,
    euler_step,
    gather,
    neighbour_index,
    obstacles_at,
    passage_rows,
    sense_around,
)
from formation_swarm.rundir.summary import Status
from formation_swarm.scenario.modes import RunOptions
from formation_swarm.world.checks import Checks, unsafe_reasons
from formation_swarm.world.faultlog import FaultLog
from formation_swarm.world.health import AgentHealth, Presence
from formation_swarm.world.lockstep import RESEND_AFTER, Lockstep, lockstep_loop
from formation_swarm.world.numbers import world_json
from formation_swarm.world.realtime import realtime_loop
from formation_swarm.world.recorder import WorldRecorder

log = logging.getLogger("world")

PROGRESS_PERIOD = 0.5  # s of wall time between progress messages
COMMAND_KEY = (wire.Command, wire.LawFailure)  # what an agent puts on its command key
STATE_PERIOD = 0.02  # s of wall time between state messages, while a bridge listens (50 Hz: a viewer's rate)
STOP_RESEND_FOR = 5.0  # s the world keeps sending the stop to agents still up (see_agents_stop)


class World(FaultLog, Checks):
    def __init__(self, scenario, run_id: str, run_dir: Path, opts: RunOptions):
        self.sc, self.run_id, self.run_dir = scenario, run_id, run_dir
        self.mode, self.realtime = opts.mode, None
        self.startup_timeout, self.command_timeout = opts.startup_timeout, opts.command_timeout
        self.step_deadline = opts.step_deadline
        self.stream = opts.stream
        self.command_max_age, self.on_overload = opts.command_max_age, opts.on_overload
        self.schedule = FaultSchedule(scenario.faults, scenario.run.dt, scenario.ids)
        self.health = AgentHealth(scenario.ids)
        self.presence = Presence(scenario.ids)  # which liveliness token is which agent's process
        self.requests: queue.Queue = queue.Queue()
        self.fault_counts = {"scheduled": len(scenario.faults), "live": 0, "refused": 0, "started": {}, "ended": {}}
        self.fault_intervals: list[dict] = []  # [start, end) of each fault in simulated s (formation report)
        self.step_now = 0
        self.neighbours = [scenario.out_neighbours(i) for i in scenario.ids]  # N_i, ids
        self.sensing_index = neighbour_index(scenario.neighbour_rows)  # ... as rows, for gather
        self.passages = passage_rows(scenario.passages)
        self.noisy = noise.is_on(scenario.sensing_noise)  # [sensing] noise: added to what each agent senses
        self.lockstep = Lockstep(scenario.ids, scenario.run.dim)
        self.stop = threading.Event()
        self.abort: list[str] = []  # the first entry is why the run ended early
        self.ended: tuple[str, str] | None = None  # (status, reason): the run stopped early, on purpose
        self.interrupted = False
        self.alive: set[int] = set()
        self.alive_changed = threading.Event()
        self.started = threading.Event()
        self.bad: dict[str, int] = {}
        self.steps_done = 0
        self.t_first = self.t_last = None
        self.seq = 0
        self.senders: dict[str, tuple[int, str]] = {}  # command key -> (agent, sender name)
        self.sent_sensing: dict[int, bytes] = {}  # the step's sensing payload per agent (resend_sensing)
        self.resent = 0  # sensing messages sent again (world.json)
        self.stop_resent = 0  # stop messages sent again (world.json)
        # Steps at which the agents held different (σ, θ) pairs (summary.json `agreement`).
        self.split = Disagreement(scenario.ids) if scenario.passages else None
        self.last_agreed: tuple | None = None  # (pairs, present) last observed
        self.init_checks(scenario)

    # --- callbacks (zenoh threads) ---------------------------------------------------

    def on_signal(self, signum, _frame) -> None:
        self.interrupted = True
        self.fail(f"interrupted by signal {signum}")

    def on_launcher_gone(self) -> None:
        self.interrupted = True
        self.fail("the launcher is gone (its liveliness token went away)")

    def fail(self, reason: str) -> None:
        self.abort.append(reason)
        self.stop.set()
        self.lockstep.complete.set()  # wake a step that waits for commands

    def end_early(self, status: str, reason: str) -> None:
        """Stop the run on purpose (`--on-overload stop`): no failure of the world, a status."""
        if self.ended is None and not self.abort:
            self.ended = (status, reason)
            log.warning("%s", reason)
        self.stop.set()

    def on_command(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        try:
            agent, name = self.senders.get(key) or self._sender(key)
            msg = wire.decode(sample.payload.to_bytes(), COMMAND_KEY, self.sc.run.dim, name)
        except (wire.WireError, ValueError) as err:
            kind = getattr(err, "kind", "key")
            self.bad[kind] = self.bad.get(kind, 0) + 1
            if self.bad[kind] == 1:
                log.warning("dropped a bad command on %s (%s); further ones are only counted", key, err)
            return
        if type(msg) is wire.LawFailure:
            # Stopped in place as a dead agent is, from this step (its command of it never comes).
            if self.health.law_failed(agent, msg.step, msg.reason):
                self.lockstep.drop(agent)
            return
        self.offer(agent, msg)

    def offer(self, agent: int, msg: wire.Command) -> None:
        """A valid command, to the loop (the ROS 2 world also forwards it to the robot)."""
        self.lockstep.offer(agent, msg)

    def _sender(self, key: str) -> tuple[int, str]:
        """(agent id, sender name) of a command key of this run's agents, kept for the next."""
        agent = keys.agent_of(key)
        if agent not in self.lockstep.row:
            raise wire.WireError("sender", f"no agent {agent} in this run")
        got = self.senders[key] = (agent, keys.sender_name(agent))
        return got

    def on_alive(self, sample: zenoh.Sample) -> None:
        agent, process = keys.agent_of(str(sample.key_expr)), keys.process_of(str(sample.key_expr))
        if agent not in self.lockstep.row:
            return
        if sample.kind == zenoh.SampleKind.PUT:
            back = self.presence.put(agent, process)
            self.alive.add(agent)
            if back:
                self.health.token_back(agent)
        elif self.presence.delete(agent, process):  # the agent's own process token: it is gone
            self.alive.discard(agent)
            if self.started.is_set() and not self.stop.is_set():
                # Not a failure: the agent stops where it is, the others go on (docs/faults.md).
                self.health.token_gone(agent, self.step_now)
                self.lockstep.drop(agent)
        self.alive_changed.set()

    def on_fault_request(self, sample: zenoh.Sample) -> None:
        try:
            msg = wire.decode(sample.payload.to_bytes(), wire.FaultRequest, self.sc.run.dim)
        except wire.WireError as err:
            self.bad[err.kind] = self.bad.get(err.kind, 0) + 1
            if self.bad[err.kind] == 1:
                log.warning("dropped a bad fault request (%s); further ones are only counted", err)
            return
        self.requests.put(msg.fault)

    # --- the process -----------------------------------------------------------------

    def run(self, conf: zenoh.Config) -> int:
        sc = self.sc
        signal.signal(signal.SIGTERM, self.on_signal)
        signal.signal(signal.SIGINT, self.on_signal)
        rec = recording.open_stream(self.run_dir / "world.rrd", self.run_id, recording.blueprint(sc.run.dim),
                                    live=self.stream)
        self.recorder = WorldRecorder(rec, sc)
        with zenoh.open(conf) as session:
            self.pubs = {i: publisher(session, keys.sensing(self.run_id, i), drop_when_congested=True) for i in sc.ids}
            self.progress = session.declare_publisher(keys.progress(self.run_id))
            # For a bridge; DROP: a slow bridge never holds the run up.
            self.state_pub = publisher(session, keys.state(self.run_id), drop_when_congested=True)
            declared = [
                session.declare_subscriber(keys.all_commands(self.run_id), self.on_command),
                session.liveliness().declare_subscriber(keys.alive_agents(self.run_id), self.on_alive, history=True),
                session.declare_subscriber(keys.control_fault(self.run_id), self.on_fault_request),
                watch_launcher(session, self.run_id, self.on_launcher_gone),
            ]
            self.fault_pub = publisher(session, keys.faults(self.run_id))
            token = session.liveliness().declare_token(keys.alive_world(self.run_id))
            try:
                if self.wait_for_agents():
                    if self.mode == "realtime":
                        self.realtime = realtime_loop(self)
                    else:
                        lockstep_loop(self)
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
        self.presence.start()
        self.started.set()
        return True

    # --- the step body both loops share ------------------------------------------------

    def begin_run(self, event: str) -> np.ndarray:
        """Record s(0) and the start; returns s(0)."""
        log.info("%s", event)
        self.recorder.event(0, event)
        s = self.positions_at_start()
        self.recorder.record(0, s)
        self.t_first = time.time()
        self.t_progress = self.t_flush = self.t_state = time.monotonic()
        return s

    def positions_at_start(self) -> np.ndarray:
        """s(0): the scenario's starts (the ROS 2 world measures its robots' instead)."""
        return self.sc.start

    def begin_step(self, k: int) -> None:
        """Before step k: faults due (live and scheduled) and what changed in health."""
        self.step_now = k
        self.apply_faults(k)
        self.health.admit(k)
        self.log_health(k)

    def log_health(self, k: int) -> None:
        for level, text in self.health.take_events():
            self.note(k, text, level)

    def note(self, k: int, text: str, level: str = "INFO") -> None:
        """An event line for the log and the recording (`log/world`)."""
        (log.warning if level == "WARN" else log.info)("%s", text)
        self.recorder.event(k, text, level=level)

    def end_step(self, k: int, s: np.ndarray, v: np.ndarray, evading: np.ndarray,
                 agreed: np.ndarray | None = None) -> np.ndarray:
        """Check Assumptions 1 and 3 on step k-1's Ω_i (`evading`), integrate eq. (1) to s(k)
        with the velocities v(k-1), each clipped to `[control] max_speed` as the robot's
        actuators would; record, report progress."""
        self.check_assumptions(k - 1, evading)
        v, over = clip_speed(v, self.sc.control.max_speed)
        if over.any():
            self.note_clips(k, over)
        s, v = self.actuate(k, s, v)
        self.recorder.record(k, s, v, agreed)
        if self.split is not None and agreed is not None:  # the pairs applied at step k-1, by the agents not dead
            present = set(self.health.present())
            mask = np.array([i in present for i in self.sc.ids])
            self.split.observe(k - 1, agreed, mask)
            self.last_agreed = (agreed, mask)
        self.steps_done = k
        self.t_last = time.time()
        now = time.monotonic()
        if now - self.t_progress > PROGRESS_PERIOD:
            self.t_progress = now
            self.publish_progress()
        if now - self.t_state > STATE_PERIOD:
            self.t_state = now
            self.publish_state(k, s, v, agreed)
        if now - self.t_flush > recording.FLUSH_PERIOD:
            self.t_flush = now
            self.recorder.flush(wait=False)  # on the recorder's thread: the loop goes on
        return s

    def agreement_numbers(self) -> dict | None:
        """world.json `agreement`: the bound (steps) and the intervals of disagreement."""
        if self.split is None:
            return None
        sc = self.sc
        out = {"bound_steps": agreement_bound(retry_steps(sc.run.dt), sc.agreement_rounds),
               "intervals": self.split.finish(max(self.steps_done - 1, 0), *(self.last_agreed or ()))}
        if self.mode == "realtime":
            gone = set(sc.ids) - self.alive if self.alive else set()
            out["bound_seconds"] = realtime_bound(retry_steps(sc.run.dt), sc.run.dt, sc.diameter_without(gone),
                                                  self.command_max_age, sc.agreement_rounds, ROUND_TIMEOUT)
        return out

    def actuate(self, k: int, s: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """s(k) from s(k-1) and the velocities v(k-1): eq. (1); and the velocities that led
        there. The ROS 2 world (world/ros2.py) sends them to robots and measures s(k) instead."""
        return euler_step(s, v, self.sc.run.dt), v

    def publish_sensing(self, k: int, s: np.ndarray) -> None:
        sc = self.sc
        t = k * sc.run.dt
        cut = self.schedule.sensing_cut(k)
        ids, index = self.neighbours, self.sensing_index
        if cut:  # A_ij = 0 for a cut link: i does not sense j (its proximity sensor still works)
            ids = [sensed(i, nb, cut) for i, nb in zip(sc.ids, ids)]
            index = neighbour_index([np.array([sc.index(j) for j in nb], dtype=int) for nb in ids])
        g = gather(s, index, sc.control.d)
        around = sense_around(s, obstacles_at(sc.all_obstacles, t), sc.sensing_range, self.passages)
        if self.noisy:  # each agent's errors as the reference draws them (core/noise.py)
            g, around = noise.perturb_gathered(sc.sensing_noise, sc.run.seed, sc.ids, k, g, around)
        payloads = wire.encode_sensings("world", self.seq + 1, t, k, ids, g.rel_neighbours, g.ends,
                                        [sc.ids[j] for j in g.near], g.rel_near, g.near_ends, around)
        self.seq += len(payloads)
        self.sent_sensing = dict(zip(sc.ids, payloads))
        # Put back to back, after encoding all: zenoh batches them on the way out, which
        # costs the world's and the router's threads less CPU than one frame per message.
        for i, payload in zip(sc.ids, payloads):
            self.pubs[i].put(payload)

    def resend_sensing(self, agents: list[int]) -> None:
        """This step's sensing again, to `agents` (one may have been dropped on the way)."""
        for i in agents:
            if i in self.sent_sensing:
                self.resent += 1
                self.pubs[i].put(self.sent_sensing[i])

    def publish_progress(self) -> None:
        k, K = self.steps_done, self.sc.run.steps
        elapsed = self.t_last - self.t_first
        rate = k / elapsed if elapsed > 0 else 0.0
        self.progress.put(wire.encode(wire.Progress("world", k, k * self.sc.run.dt, k - 1, K, rate)))

    def publish_state(self, k: int, s: np.ndarray, v: np.ndarray, agreed: np.ndarray | None) -> None:
        """The state of step k for a bridge, if one listens (the router tells the publisher):
        nothing is encoded or sent otherwise, and nothing the run computes depends on it."""
        if not self.state_pub.matching_status.matching:
            return
        if agreed is None:
            agreed = np.tile([1.0, 0.0], (self.sc.n, 1))
        self.state_pub.put(wire.encode(wire.State("world", 0, k * self.sc.run.dt, k, s, v, agreed)))

    def finish(self) -> None:
        """Tell the agents to stop, flush the recording, write world.json."""
        sc, done = self.sc, self.steps_done
        self.stop.set()  # from here, a token that goes is an agent that was told to stop
        if self.abort:
            status, reason = (Status.INTERRUPTED if self.interrupted else Status.FAILED).value, self.abort[0]
        elif self.ended is not None:
            status, reason = self.ended
        else:
            status, reason = Status.COMPLETED.value, None
        stop = wire.encode(wire.Stop("world", 0, done * sc.run.dt, reason or Status.COMPLETED.value))
        for i in sc.ids:
            self.pubs[i].put(stop)
        if self.started.is_set():
            self.recorder.flush()  # the metrics of the last batch are computed here
        numbers = self.recorder.numbers(done) if self.started.is_set() else {}
        unsafe = unsafe_reasons(numbers)
        if unsafe and status == Status.COMPLETED:  # it ran to the end, but not safely
            status, reason = Status.UNSAFE.value, "; ".join(unsafe)
        if self.abort:
            log.error("%s", reason)
            self.recorder.event(done, reason, level="ERROR")
        elif self.started.is_set():
            self.recorder.event(done, f"{status}: {done} steps, t = {done * sc.run.dt:g} s" + (f"; {reason}" if reason else ""),
                                level="INFO" if status == Status.COMPLETED else "WARN")
            if unsafe:
                log.warning("unsafe run: %s", "; ".join(unsafe))
        if self.started.is_set():
            for n, (f, (k0, k1)) in enumerate(zip(self.schedule.faults, self.schedule.windows)):
                if k0 < done < k1:
                    self.recorder.event(done, f"fault #{n} {f.kind} still active at the end: "
                                              f"{json.dumps(f.as_table())}")
        if self.started.is_set() and (self.schedule.faults or any(self.health.counts.values())):
            self.recorder.event(done, f"faults: {json.dumps(self.fault_counts | self.health.counts)}")
        self.see_agents_stop(stop)
        stats = world_json(self, status, reason, unsafe, numbers)
        write_file(self.run_dir / "world.json", json.dumps(stats, indent=2))

    def see_agents_stop(self, stop: bytes) -> None:
        """`stop` again, every RESEND_AFTER, to each agent whose liveliness token is still up,
        until none is or STOP_RESEND_FOR has passed. It goes out drop-when-congested, as
        sensing does, and a loaded router can drop it (zenoh waits 1 ms for a free batch);
        an agent that never got it would run on until the launcher's timeout."""
        deadline = time.monotonic() + STOP_RESEND_FOR
        while self.alive and time.monotonic() < deadline:
            self.alive_changed.clear()
            if not self.alive_changed.wait(RESEND_AFTER):  # no token went meanwhile
                for i in set(self.alive):
                    self.stop_resent += 1
                    self.pubs[i].put(stop)
        if self.alive:
            log.warning("agent(s) %s still up %g s after the stop", sorted(self.alive), STOP_RESEND_FOR)


def run(conf: zenoh.Config, scenario, run_id: str, run_dir: Path, opts: RunOptions) -> int:
    return World(scenario, run_id, run_dir, opts).run(conf)
