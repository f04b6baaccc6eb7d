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
from bus import keys, wire
from bus.session import publisher
from launcher import recording

log = logging.getLogger("agent")


class BadMessages:
    """Counts dropped messages by kind; logs the first of each kind only."""

    def __init__(self, who: str, rec=None):
        self.who, self.rec, self.counts = who, rec, {}

    def drop(self, key: str, err: wire.WireError) -> None:
        n = self.counts.get(err.kind, 0) + 1
        self.counts[err.kind] = n
        if n == 1:
            log.warning("%s: dropped a bad message on %s (%s); further ones of this kind are only counted", self.who, key, err)


def fetch_offsets(session: zenoh.Session, run: str, neighbours: tuple[int, ...], dim: int, timeout: float) -> dict[int, np.ndarray]:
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


def run(conf: zenoh.Config, scenario, agent_id: int, run_id: str, run_dir: Path, startup_timeout: float = 60.0) -> int:
    sc = scenario
    m = sc.run.dim
    me = sc.agent(agent_id)
    name = keys.sender_name(agent_id)
    offset = np.array(me.offset, float)
    neighbours = sc.out_neighbours(agent_id)
    dt_ns = recording.dt_nanoseconds(sc.run.dt)
    stop = threading.Event()
    failure: list[str] = []

    def on_signal(signum, _frame):
        log.info("%s: signal %d, stopping", name, signum)
        stop.set()

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)

    rec = recording.open_stream(run_dir / f"agent_{agent_id}.rrd", run_id)
    prefix = f"agents/{agent_id}"
    series = {f"{prefix}/law/{term}": m for term in ("F_s", "f_a", "f_o", "v")}
    series.update({f"{prefix}/sensed/{j}": m for j in neighbours})
    series[f"{prefix}/sensed/proximity_count"] = 1
    columns = recording.StepColumns(rec, dt_ns, series)
    bad = BadMessages(name)
    state = {"seq": 0, "last_step": -1, "model": None, "pub": None}
    offsets: dict[int, np.ndarray] = {}

    def on_sensing(sample: zenoh.Sample) -> None:
        try:
            msg = wire.decode(sample.payload.to_bytes(), (wire.Sensing, wire.Stop), m, "world")
        except wire.WireError as err:
            bad.drop(str(sample.key_expr), err)
            return
        if isinstance(msg, wire.Stop):
            log.info("%s: world says stop (%s)", name, msg.reason)
            stop.set()
            return
        if stop.is_set() or state["model"] is None:
            return
        try:
            handle(msg)
        except Exception as exc:  # a bug here must end the process, not hang the world
            log.exception("%s: failed on step %s", name, getattr(msg, "step", "?"))
            failure.append(f"{type(exc).__name__}: {exc}")
            stop.set()

    def handle(msg: wire.Sensing) -> None:
        model = state["model"]
        if msg.neighbours != model.neighbours:
            bad.drop(keys.sensing(run_id, agent_id), wire.WireError("shape", f"neighbours {msg.neighbours}, expected {model.neighbours}"))
            return
        if msg.step <= state["last_step"]:
            bad.drop(keys.sensing(run_id, agent_id), wire.WireError("stale", f"step {msg.step} after {state['last_step']}"))
            return
        terms = command(model, msg.t, msg.rel_neighbours, msg.rel_proximity, msg.rel_obstacles)
        state["seq"] += 1
        state["pub"].put(wire.encode(wire.Command(name, state["seq"], msg.t, msg.step, terms.v)))
        state["last_step"] = msg.step
        row = {f"{prefix}/law/F_s": terms.F_s, f"{prefix}/law/f_a": terms.f_a,
               f"{prefix}/law/f_o": terms.f_o, f"{prefix}/law/v": terms.v,
               f"{prefix}/sensed/proximity_count": (len(msg.proximity),)}
        for j, rel in zip(neighbours, msg.rel_neighbours):
            row[f"{prefix}/sensed/{j}"] = rel
        columns.append(msg.step, row)

    def on_status(sample: zenoh.Sample) -> None:
        j = keys.agent_of(str(sample.key_expr))
        try:
            msg = wire.decode(sample.payload.to_bytes(), wire.Status, m, keys.sender_name(j))
        except wire.WireError as err:
            bad.drop(str(sample.key_expr), err)
            return
        if state["model"] is not None and not np.array_equal(offsets[j], msg.offset):
            offsets[j] = msg.offset
            state["model"] = build_model(sc, agent_id, offsets)
            log.info("%s: neighbour %d changed its offset to %s", name, j, msg.offset.tolist())

    def on_query(query: zenoh.Query) -> None:
        query.reply(keys.status(run_id, agent_id), wire.encode(wire.Status(name, 0, 0.0, offset)))

    with zenoh.open(conf) as session:
        try:
            state["pub"] = publisher(session, keys.command(run_id, agent_id))
            status_pub = publisher(session, keys.status(run_id, agent_id))
            # Keep every declaration referenced for the life of the session.
            declared = [session.declare_queryable(keys.status(run_id, agent_id), on_query),
                        session.declare_subscriber(keys.sensing(run_id, agent_id), on_sensing)]
            declared += [session.declare_subscriber(keys.status(run_id, j), on_status) for j in neighbours]
            try:
                offsets.update(fetch_offsets(session, run_id, neighbours, m, startup_timeout))
            except TimeoutError as exc:
                log.error("%s: %s", name, exc)
                return 1
            state["model"] = build_model(sc, agent_id, offsets)
            status_pub.put(wire.encode(wire.Status(name, 0, 0.0, offset)))
            recording.text(rec, f"log/agent_{agent_id}", 0, dt_ns,
                           f"{name} ready: senses {list(neighbours)}, u_i = {state['model'].u_i.tolist()}")
            token = session.liveliness().declare_token(keys.alive_agent(run_id, agent_id))
            log.info("%s: ready", name)
            while not stop.wait(0.2):
                pass
            token.undeclare()
            del declared
        finally:
            columns.flush()
            if bad.counts:
                recording.text(rec, f"log/agent_{agent_id}", max(state["last_step"], 0), dt_ns,
                               f"{name} dropped messages: {bad.counts}", level="WARN")
            recording.close_stream(rec)
    if failure:
        log.error("%s: %s", name, failure[0])
        return 1
    return 0

