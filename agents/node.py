"""An agent process: the leader or one follower.

A thin loop around `agents.controller`: it subscribes to its own sensing key and to the
status keys of the agents it senses, answers queries for its own status, and for every
sensing message publishes one velocity command. It logs what it sensed and the terms of
its law to its own recording.
"""

from __future__ import annotations

import logging
import signal
import threading
import time
from pathlib import Path

import numpy as np
import zenoh

from agents.controller import build_model, command
from agents.latest import LatestSample
from bus import keys, wire
from bus.session import publisher
from launcher import recording

log = logging.getLogger("agent")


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
                  timeout: float) -> dict[int, np.ndarray]:
    """Ask each sensed neighbour for its offset δ_j, retrying until `timeout` seconds."""
    found: dict[int, np.ndarray] = {}
    deadline = time.monotonic() + timeout
    while len(found) < len(neighbours):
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
                missing = sorted(set(neighbours) - set(found))
                raise TimeoutError(f"no status from neighbour(s) {missing} within {timeout:g} s")
            time.sleep(0.05)
    return found


class Agent:
    def __init__(self, scenario, agent_id: int, run_id: str, run_dir: Path, startup_timeout: float,
                 mode: str = "lockstep"):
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
        try:
            self.act(msg)
        except Exception as exc:  # a bug here must end the process, not hang the world
            log.exception("%s: failed on step %d", self.name, msg.step)
            self.failure.append(f"{type(exc).__name__}: {exc}")
            self.stop.set()

    def on_status(self, sample: zenoh.Sample) -> None:
        j = keys.agent_of(str(sample.key_expr))
        try:
            msg = wire.decode(sample.payload.to_bytes(), wire.Status, self.dim, keys.sender_name(j))
        except wire.WireError as err:
            self.bad.drop(str(sample.key_expr), err)
            return
        if self.model is not None and not np.array_equal(self.offsets[j], msg.offset):
            self.offsets[j] = msg.offset
            self.model = build_model(self.sc, self.id, self.offsets)
            log.info("%s: neighbour %d changed its offset to %s", self.name, j, msg.offset.tolist())

    def on_query(self, query: zenoh.Query) -> None:
        query.reply(keys.status(self.run_id, self.id), wire.encode(wire.Status(self.name, 0, 0.0, self.offset)))

    # --- one step --------------------------------------------------------------------

    def act(self, msg: wire.Sensing) -> None:
        if msg.neighbours != self.model.neighbours:
            self.bad.drop(keys.sensing(self.run_id, self.id), wire.WireError("shape", f"neighbours {msg.neighbours}, expected {self.model.neighbours}"))
            return
        if msg.step <= self.last_step:
            self.bad.drop(keys.sensing(self.run_id, self.id), wire.WireError("stale", f"step {msg.step} after {self.last_step}"))
            return
        terms = command(self.model, msg.t, msg.rel_neighbours, msg.rel_proximity, msg.rel_obstacles)
        self.seq += 1
        self.cmd_pub.put(wire.encode(wire.Command(self.name, self.seq, msg.t, msg.step, terms.v)))
        self.last_step = msg.step
        p = self.prefix
        row = {f"{p}/law/F_s": terms.F_s, f"{p}/law/f_a": terms.f_a, f"{p}/law/f_o": terms.f_o,
               f"{p}/law/v": terms.v, f"{p}/sensed/proximity_count": (len(msg.proximity),)}
        for j, rel in zip(self.neighbours, msg.rel_neighbours):
            row[f"{p}/sensed/{j}"] = rel
        self.columns.append(msg.step, row)

    # --- the process -----------------------------------------------------------------

    def run(self, conf: zenoh.Config) -> int:
        signal.signal(signal.SIGTERM, self.on_signal)
        signal.signal(signal.SIGINT, self.on_signal)
        m, rid = self.dim, self.run_id
        dt_ns = recording.dt_nanoseconds(self.sc.run.dt)
        rec = recording.open_stream(self.run_dir / f"agent_{self.id}.rrd", rid)
        self.prefix = p = f"agents/{self.id}"
        series = {f"{p}/law/{term}": m for term in ("F_s", "f_a", "f_o", "v")}
        series |= {f"{p}/sensed/{j}": m for j in self.neighbours}
        series[f"{p}/sensed/proximity_count"] = 1
        self.columns = recording.StepColumns(rec, dt_ns, series)
        with zenoh.open(conf) as session:
            try:
                self.cmd_pub = publisher(session, keys.command(rid, self.id))
                status_pub = publisher(session, keys.status(rid, self.id))
                # Keep every declaration referenced for the life of the session.
                declared = [session.declare_queryable(keys.status(rid, self.id), self.on_query),
                            session.declare_subscriber(keys.sensing(rid, self.id), self.on_sensing)]
                declared += [session.declare_subscriber(keys.status(rid, j), self.on_status) for j in self.neighbours]
                try:
                    self.offsets.update(fetch_offsets(session, rid, self.neighbours, m, self.startup_timeout))
                except TimeoutError as exc:
                    log.error("%s: %s", self.name, exc)
                    return 1
                self.model = build_model(self.sc, self.id, self.offsets)
                status_pub.put(wire.encode(wire.Status(self.name, 0, 0.0, self.offset)))
                recording.text(rec, f"log/agent_{self.id}", 0, dt_ns,
                               f"{self.name} ready: senses {list(self.neighbours)}, u_i = {self.model.u_i.tolist()}")
                token = session.liveliness().declare_token(keys.alive_agent(rid, self.id))
                log.info("%s: ready", self.name)
                if self.latest is None:
                    while not self.stop.wait(0.2):
                        pass
                else:
                    while not self.stop.is_set():
                        payload = self.latest.take(0.2)
                        if payload is not None:
                            self.handle_sensing(payload)
                token.undeclare()
                del declared
            finally:
                self.columns.flush()
                if self.bad.counts:
                    recording.text(rec, f"log/agent_{self.id}", max(self.last_step, 0), dt_ns,
                                   f"{self.name} dropped messages: {self.bad.counts}", level="WARN")
                recording.close_stream(rec)
        if self.failure:
            log.error("%s: %s", self.name, self.failure[0])
            return 1
        return 0


def run(conf: zenoh.Config, scenario, agent_id: int, run_id: str, run_dir: Path, startup_timeout: float = 60.0,
        mode: str = "lockstep") -> int:
    return Agent(scenario, agent_id, run_id, run_dir, startup_timeout, mode).run(conf)
