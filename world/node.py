"""The world process: owns the ground truth and steps it in lockstep.

Each step k it sends every agent, on that agent's own key, only what the agent senses at
s(k); it waits until every agent's command for step k has arrived, then integrates
eq. (1). It records to its own rerun file (`world.recorder`) and writes `world.json`
(the run's numbers) at the end, whatever the end was.
"""

from __future__ import annotations

import json
import logging
import signal
import threading
import time
from pathlib import Path

import numpy as np
import zenoh

from bus import keys, wire
from bus.session import publisher
from launcher import recording
from world.kinematics import euler_step, sense_all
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
        self.got = np.zeros(len(ids), dtype=bool)
        self.step = -1
        self.lock = threading.Lock()
        self.complete = threading.Event()
        self.stale = 0

    def begin(self, step: int) -> None:
        with self.lock:
            self.step = step
            self.got[:] = False
            self.complete.clear()

    def offer(self, agent: int, msg: wire.Command) -> None:
        with self.lock:
            r = self.row[agent]
            if msg.step != self.step or self.got[r]:
                self.stale += 1
                return
            self.v[r] = msg.v
            self.got[r] = True
            if self.got.all():
                self.complete.set()

    def missing(self) -> list[int]:
        with self.lock:
            return [i for i, g in zip(self.ids, self.got) if not g]


class World:
    def __init__(self, scenario, run_id: str, run_dir: Path, startup_timeout: float, command_timeout: float,
                 mode: str = "lockstep"):
        self.sc, self.run_id, self.run_dir = scenario, run_id, run_dir
        self.mode, self.realtime = mode, None
        self.startup_timeout, self.command_timeout = startup_timeout, command_timeout
        self.rows = neighbour_rows(scenario)
        self.lockstep = Lockstep(scenario.ids, scenario.run.dim)
        self.stop = threading.Event()
        self.abort: list[str] = []  # the first entry is why the run ended early
        self.interrupted = False
        self.alive: set[int] = set()
        self.alive_changed = threading.Event()
        self.started = threading.Event()
        self.died: list[int] = []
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
        if sample.kind == zenoh.SampleKind.PUT:
            self.alive.add(agent)
        else:
            self.alive.discard(agent)
            if self.started.is_set() and not self.stop.is_set():
                self.died.append(agent)
                self.lockstep.complete.set()
        self.alive_changed.set()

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
            ]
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
        t_progress = time.monotonic()
        for k in range(K):
            if self.stop.is_set():
                return
            self.lockstep.begin(k)
            self.publish_sensing(k, s)
            if not self.lockstep.complete.wait(self.command_timeout):
                self.fail(f"no command from agent(s) {self.lockstep.missing()} for step {k} within {self.command_timeout:g} s")
            if self.died and not self.abort:
                self.fail(f"agent(s) {sorted(set(self.died))} died at step {k}")
            if self.stop.is_set():
                return
            v = self.lockstep.v.copy()
            s = euler_step(s, v, dt)
            self.recorder.record(k + 1, s, v)
            self.steps_done = k + 1
            self.t_last = time.time()
            if time.monotonic() - t_progress > PROGRESS_PERIOD:
                t_progress = time.monotonic()
                self.publish_progress()

    def publish_sensing(self, k: int, s: np.ndarray) -> None:
        sc = self.sc
        t = k * sc.run.dt
        for r, (i, seen) in enumerate(zip(sc.ids, sense_all(s, self.rows, sc.control.d))):
            self.seq += 1
            self.pubs[i].put(wire.encode(wire.Sensing(
                "world", self.seq, t, k, sc.out_neighbours(i), seen.rel_neighbours,
                tuple(sc.ids[j] for j in seen.proximity), seen.rel_proximity, seen.rel_obstacles)))

    def publish_progress(self) -> None:
        k, K = self.steps_done, self.sc.run.steps
        elapsed = self.t_last - self.t_first
        rate = k / elapsed if elapsed > 0 else 0.0
        self.progress.put(wire.encode(wire.Progress("world", k, k * self.sc.run.dt, k - 1, K, rate)))

    def finish(self) -> None:
        """Tell the agents to stop, flush the recording, write world.json."""
        sc, done = self.sc, self.steps_done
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
            "mode": self.mode,
        }
        if self.realtime is not None:
            stats["realtime"] = self.realtime
        if self.started.is_set():
            stats.update(self.recorder.numbers(done))
        (self.run_dir / "world.json").write_text(json.dumps(stats, indent=2))


def run(conf: zenoh.Config, scenario, run_id: str, run_dir: Path,
        startup_timeout: float = 60.0, command_timeout: float = 10.0, mode: str = "lockstep") -> int:
    return World(scenario, run_id, run_dir, startup_timeout, command_timeout, mode).run(conf)
