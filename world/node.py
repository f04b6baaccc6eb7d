"""The world process: owns the ground truth and steps it in lockstep.

Each step k it sends every agent, on that agent's own key, only what the agent senses at
s(k); it waits until every agent's command for step k has arrived, then integrates
eq. (1). It records ground truth and metrics to its recording and writes `world.json`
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
import rerun as rr
import zenoh

from agents.trajectory import leader_speed_bound
from bus import keys, wire
from bus.session import publisher
from launcher import recording
from world import metrics
from world.kinematics import euler_step, sense
from world.reference import neighbour_rows

log = logging.getLogger("world")

PROGRESS_PERIOD = 0.5  # s of wall time between progress messages
PATH_EVERY = 10  # keep every 10th position for the drawn paths


class Lockstep:
    """The commands of the step in progress; filled from the zenoh callback thread."""

    def __init__(self, ids: tuple[int, ...], dim: int):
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

    def missing(self, ids: tuple[int, ...]) -> list[int]:
        with self.lock:
            return [i for i, g in zip(ids, self.got) if not g]


def run(conf: zenoh.Config, scenario, run_id: str, run_dir: Path,
        startup_timeout: float = 60.0, command_timeout: float = 10.0) -> int:
    sc = scenario
    ids, n, m, dt, K = sc.ids, sc.n, sc.run.dim, sc.run.dt, sc.run.steps
    d = sc.control.d
    dt_ns = recording.dt_nanoseconds(dt)
    rows = neighbour_rows(sc)
    delta = sc.delta
    edges = np.array([[sc.index(i), sc.index(j)] for i, j in sc.graph.sensing], dtype=int)
    f_max = leader_speed_bound(sc.leader, sc.agent(sc.leader.id).start)

    stop = threading.Event()
    abort: list[str] = []  # the first entry is why the run ended early
    interrupted: list[int] = []

    def on_signal(signum, _frame):
        interrupted.append(signum)
        abort.append(f"interrupted by signal {signum}")
        stop.set()
        lock.complete.set()  # wake a step that waits for commands

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)

    rec = recording.open_stream(run_dir / "world.rrd", run_id, recording.blueprint(m))
    _log_static(rec, sc)
    truth = recording.StepColumns(rec, dt_ns, {f"world/truth/agent_{i}": m for i in ids}
                                  | {"metrics/min_distance": 1, "metrics/formation_error": 1})
    buf_steps = np.empty(recording.FLUSH_EVERY, dtype=np.int64)
    buf_pos = np.empty((recording.FLUSH_EVERY, n, m))
    buffered = 0
    path: list[np.ndarray] = []

    lock = Lockstep(ids, m)
    alive: set[int] = set()
    died: list[int] = []
    alive_changed = threading.Event()
    bad: dict[str, int] = {}

    def on_command(sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        try:
            agent = keys.agent_of(key)
            if agent not in lock.row:
                raise wire.WireError("sender", f"no agent {agent} in this run")
            msg = wire.decode(sample.payload.to_bytes(), wire.Command, m, keys.sender_name(agent))
        except (wire.WireError, ValueError) as err:
            kind = getattr(err, "kind", "key")
            bad[kind] = bad.get(kind, 0) + 1
            if bad[kind] == 1:
                log.warning("dropped a bad command on %s (%s); further ones are only counted", key, err)
            return
        lock.offer(agent, msg)

    def on_alive(sample: zenoh.Sample) -> None:
        agent = keys.agent_of(str(sample.key_expr))
        if sample.kind == zenoh.SampleKind.PUT:
            alive.add(agent)
        else:
            alive.discard(agent)
            if started.is_set():
                died.append(agent)
                lock.complete.set()  # wake the step loop
        alive_changed.set()

    started = threading.Event()
    stats: dict = {"status": "starting", "steps": K, "dt": dt, "n": n}
    s = sc.start
    done = 0
    min_d = (np.inf, 0.0, (0, 0))
    err_series = np.empty(K + 1)
    max_disp = 0.0
    t_first = t_last = None

    def record(step: int, s: np.ndarray) -> None:
        nonlocal buffered, min_d
        value, a, b = metrics.min_distance(s)
        err = metrics.formation_error(s, delta, edges)
        err_series[step] = err
        if value < min_d[0]:
            min_d = (value, step * dt, (ids[a], ids[b]))
        row = {f"world/truth/agent_{i}": s[r] for r, i in enumerate(ids)}
        row["metrics/min_distance"] = (value,)
        row["metrics/formation_error"] = (err,)
        truth.append(step, row)
        buf_steps[buffered] = step
        buf_pos[buffered] = s
        buffered += 1
        if step % PATH_EVERY == 0:
            path.append(s.copy())
        if buffered == recording.FLUSH_EVERY:
            flush(step)

    def flush(step: int) -> None:
        nonlocal buffered
        if buffered:
            recording.send_points(rec, "world/agents", buf_steps[:buffered].copy(), dt_ns, buf_pos[:buffered].astype(np.float32))
            _log_graph(rec, sc, buf_steps[:buffered], dt_ns, buf_pos[:buffered], edges)
            buffered = 0
        truth.flush()
        recording.set_time(rec, step, dt_ns)
        strips = np.stack(path + [s], axis=1)  # (n, points, m)
        Strips = rr.LineStrips2D if m == 2 else rr.LineStrips3D
        rec.log("world/paths", Strips(strips, labels=[f"{i}" for i in ids], colors=_colours(sc)))
        rec.flush(timeout_sec=10.0)

    with zenoh.open(conf) as session:
        pubs = {i: publisher(session, keys.sensing(run_id, i)) for i in ids}
        progress = session.declare_publisher(keys.progress(run_id))
        declared = [
            session.declare_subscriber(keys.all_commands(run_id), on_command),
            session.liveliness().declare_subscriber(keys.alive_agents(run_id), on_alive, history=True),
        ]
        token = session.liveliness().declare_token(keys.alive_world(run_id))
        try:
            deadline = time.monotonic() + startup_timeout
            while alive != set(ids):
                if stop.is_set():
                    break
                if time.monotonic() > deadline:
                    abort.append(f"agent(s) {sorted(set(ids) - alive)} not ready within {startup_timeout:g} s")
                    break
                alive_changed.wait(0.1)
                alive_changed.clear()
            if not abort:
                started.set()
                stats["status"] = "running"
                log.info("all %d agents ready; stepping %d steps", n, K)
                recording.text(rec, "log/world", 0, dt_ns, f"all {n} agents ready; {K} steps of {dt:g} s")
                record(0, s)
                t_first = time.time()
                t_progress = time.monotonic()
                seq = 0
                for k in range(K):
                    if stop.is_set():
                        break
                    t = k * dt
                    lock.begin(k)
                    for r, i in enumerate(ids):
                        seen = sense(s, r, rows[r], d)
                        seq += 1
                        pubs[i].put(wire.encode(wire.Sensing(
                            "world", seq, t, k, sc.out_neighbours(i), seen.rel_neighbours,
                            tuple(ids[j] for j in seen.proximity), seen.rel_proximity, seen.rel_obstacles)))
                    if not lock.complete.wait(command_timeout):
                        abort.append(f"no command from agent(s) {lock.missing(ids)} for step {k} within {command_timeout:g} s")
                        break
                    if died:
                        abort.append(f"agent(s) {sorted(set(died))} died at step {k}")
                        break
                    step_v = lock.v.copy()
                    s = euler_step(s, step_v, dt)
                    max_disp = max(max_disp, float(np.sqrt((step_v * step_v).sum(axis=1)).max()) * dt)
                    record(k + 1, s)
                    done = k + 1
                    t_last = time.time()
                    if time.monotonic() - t_progress > PROGRESS_PERIOD:
                        t_progress = time.monotonic()
                        rate = (k + 1) / (t_last - t_first) if t_last > t_first else 0.0
                        progress.put(wire.encode(wire.Progress("world", k, (k + 1) * dt, k + 1, K, rate)))
        finally:
            stats["steps_done"] = done
            reason = abort[0] if abort else "completed"
            for i in ids:
                pubs[i].put(wire.encode(wire.Stop("world", 0, done * dt, reason)))
            token.undeclare()
            del declared
            if started.is_set():
                flush(done)
            if abort:
                log.error("%s", reason)
                recording.text(rec, "log/world", done, dt_ns, reason, level="ERROR")
            status = "completed" if not abort else ("interrupted" if interrupted else "failed")
            stats.update(_summarise(sc, status, abort, done, err_series, min_d, max_disp, t_first, t_last, f_max))
            stats.update(bad_messages=bad, stale_commands=lock.stale)
            (run_dir / "world.json").write_text(json.dumps(stats, indent=2))
            recording.close_stream(rec)
    return 0 if not abort else (130 if interrupted else 1)


def _summarise(sc, status, abort, done, err_series, min_d, max_disp, t_first, t_last, f_max) -> dict:
    dt = sc.run.dt
    t = np.arange(done + 1) * dt
    errors = err_series[: done + 1]
    n_edges = len(sc.graph.sensing)
    band = metrics.chattering_band(n_edges, sc.run.dim, sc.control.beta, f_max, dt)
    out = {
        "status": status,
        "reason": abort[0] if abort else None,
        "steps_done": done,
        "sim_time": done * dt,
        "wall_first_step": t_first,
        "wall_last_step": t_last,
        "steps_per_second": done / (t_last - t_first) if t_first and t_last and t_last > t_first else None,
        "max_step_displacement": max_disp,
        "formation_error_band": band,
        "remark2_bound": metrics.remark2_bound(sc.start, sc.delta, sc.index(sc.leader.id), sc.control.beta, f_max),
    }
    if t_first is not None:
        out["min_distance"] = {"value": min_d[0], "t": min_d[1], "pair": list(min_d[2])}
        out["final_formation_error"] = float(errors[-1])
        out["convergence_time"] = metrics.convergence_time(t, errors, band)
    return out


def _colours(sc) -> list[list[int]]:
    return [[230, 60, 60] if i == sc.leader.id else [60, 120, 230] for i in sc.ids]


def _log_static(rec: rr.RecordingStream, sc) -> None:
    Points = rr.Points2D if sc.run.dim == 2 else rr.Points3D
    rec.log("world/agents", Points.from_fields(labels=[f"{i}" for i in sc.ids], colors=_colours(sc), radii=0.05), static=True)
    rec.log("world/graph", (rr.Arrows2D if sc.run.dim == 2 else rr.Arrows3D).from_fields(colors=[[150, 150, 150]]), static=True)
    for name in ("min_distance", "formation_error"):
        rec.log(f"metrics/{name}", rr.SeriesLines(names=[name]), static=True)
    for i in sc.ids:
        rec.log(f"world/truth/agent_{i}", rr.SeriesLines(names=["x", "y", "z"][: sc.run.dim]), static=True)


def _log_graph(rec, sc, steps, dt_ns, positions, edges) -> None:
    """The sensing graph as arrows i -> j (i senses j), one set per step."""
    rows, _, m = positions.shape
    origins = positions[:, edges[:, 0], :].reshape(-1, m).astype(np.float32)
    vectors = (positions[:, edges[:, 1], :] - positions[:, edges[:, 0], :]).reshape(-1, m).astype(np.float32)
    Arrows = rr.Arrows2D if m == 2 else rr.Arrows3D
    rec.send_columns(
        "world/graph",
        indexes=[rr.TimeColumn("step", sequence=steps.copy()),
                 rr.TimeColumn("sim_time", duration=(steps * dt_ns).astype("timedelta64[ns]"))],
        columns=Arrows.columns(origins=origins, vectors=vectors).partition(np.full(rows, len(edges))),
    )
