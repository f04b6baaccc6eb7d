"""What the world records each step: ground truth, the sensing graph, paths and metrics,
buffered and sent to its rerun stream in batches; and the run's numbers for world.json."""

from __future__ import annotations

import queue
import threading

import numpy as np
import rerun as rr

from formation_swarm import recording
from formation_swarm.core import metrics
from formation_swarm.core.agreement import rotate
from formation_swarm.core.geometry import coordinate_norms
from formation_swarm.core.kinematics import obstacle_distance_rows, obstacles_at
from formation_swarm.core.trajectory import leader_speed_bound

PAIR_BLOCK = 250_000  # pair distances per block of a batch's rows: 1,000 rows of 100 agents
# at once took 230 MB for a moment and 200-330 ms, by blocks 14 MB and 100 ms
PATH_EVERY = 10  # keep every 10th position for the drawn paths ...
PATH_POINTS = 2000  # ... and at most this many: each flush logs the whole path again, so a
# long run's path is thinned (every other point, twice the stride) to keep the file linear in time


class WorldRecorder:
    def __init__(self, rec: rr.RecordingStream, scenario):
        sc = self.sc = scenario
        self.rec = rec
        self.ids, n, m = sc.ids, sc.n, sc.run.dim
        self.dt, self.dt_ns = sc.run.dt, recording.dt_nanoseconds(sc.run.dt)
        self.delta = sc.delta
        self.edges = np.array([[sc.index(i), sc.index(j)] for i, j in sc.graph.sensing], dtype=int)
        self.f_max = leader_speed_bound(sc.leader, sc.agent(sc.leader.id).start)
        self.obstacles = sc.all_obstacles
        self.buf_agreed = np.tile([1.0, 0.0], (recording.FLUSH_EVERY, n, 1))  # (σ, θ) per agent, as measured against ...
        self.buf_reported = self.buf_agreed.copy()  # ... and as each reported it
        self.pairs = sc.agreement_pairs
        self._reported_key: bytes | None = None  # the agents' reported pairs of the last step, as bytes ...
        self.refused: list[int] = []  # ... the rows of those that reported a pair no passage implies
        self.agreed_pairs: dict[tuple[float, float], dict] = {}  # every pair reported: where it came from
        self.holding: list[tuple[tuple[float, float], int]] = [((1.0, 0.0), 0)] * n  # (pair, since step) per agent
        self._note_pair(0, 0, (1.0, 0.0), None, True)
        self.min_obstacle = (np.inf, 0.0, 0, 0)
        self.inside_steps = 0  # steps at which some agent was inside an obstacle (signed distance < 0) ...
        self.first_inside: dict | None = None  # ... and the first of them
        self._edge_cache: dict = {}
        self.buf_steps = np.empty(recording.FLUSH_EVERY, dtype=np.int64)
        self.buf_pos = np.empty((recording.FLUSH_EVERY, n, m))
        self.buf_v = np.zeros((recording.FLUSH_EVERY, n, m))  # the velocities that led to each row
        self.top_speed = (0.0, 0.0, sc.ids[0])  # (m/s, t of the step it applied over, agent)
        self.collision_distance = sc.control.collision_distance
        self.collisions: dict[tuple[int, int], dict] = {}  # (id a, id b) -> first t, closest, t of it
        st = sc.stiffness  # the distance below which one Euler step of eq. (8) overshoots (core.stiffness)
        self.overshoot = st.overshoot if st is not None else None
        self.band = {"steps": 0, "first": None, "deepest": None}  # rows with a pair inside it
        self.buffered = 0
        self.path: list[np.ndarray] = []
        self.path_every = PATH_EVERY
        self.last = sc.start
        self.last_step = 0
        self.errors = np.empty(sc.run.steps + 1)
        self.min_d = (np.inf, 0.0, (0, 0))
        self.max_disp = 0.0
        self._jobs: queue.Queue = queue.Queue()  # batches for the recorder's thread (flush(wait=False))
        self._worker: threading.Thread | None = None
        self._failed: list[Exception] = []
        self._log_static()

    def edge_offsets(self, agreed: np.ndarray) -> np.ndarray:
        """(E, 2, m): each sensing edge's two offsets as its first agent sees them, scaled and
        rotated by that agent's (σ, θ) (eq. 9-10). Cached: (σ, θ) change rarely."""
        key = agreed.tobytes()
        if key not in self._edge_cache:
            self._edge_cache = {key: self._edge_offsets(agreed)}
        return self._edge_cache[key]

    def _edge_offsets(self, agreed: np.ndarray) -> np.ndarray:
        out = np.empty((len(self.edges), 2, self.delta.shape[1]))
        for e, (a, b) in enumerate(self.edges):
            sigma, theta = agreed[a]
            out[e] = rotate(self.delta[[a, b]], theta) / sigma
        return out

    def reference(self, step: int, agreed: np.ndarray) -> np.ndarray:
        """The (σ, θ) each agent's offsets are measured against at `step`: the pair it
        reports, the one it holds (issue 35: the agents hold no map, and what they agreed is
        what the shape follows). The world is the judge and knows the map: each pair
        reported is noted with the passage that implies it (`Scenario.agreement_pairs`,
        widened by the noise), and one no passage implies (`legitimate` false) makes the run
        degraded. Work only on a change of the reported pairs."""
        key = agreed.tobytes()
        if key != self._reported_key:
            self._reported_key, self.refused = key, []
            for r, (sigma, theta) in enumerate(agreed):
                pair = (float(sigma), float(theta))
                try:
                    passage, legit = self.pairs.passage(pair), True
                except KeyError:
                    passage, legit = None, False
                    self.refused.append(r)
                if pair != self.holding[r][0]:
                    self._note_pair(r, step, pair, passage, legit)
        for r in self.refused:
            self.agreed_pairs[self.holding[r][0]]["refused_steps"] += 1
        return agreed

    def _note_pair(self, r: int, step: int, pair: tuple[float, float], passage: int | None, legit: bool) -> None:
        old, since = self.holding[r]
        if old in self.agreed_pairs:
            self.agreed_pairs[old]["agent_steps"] += step - since
        entry = self.agreed_pairs.setdefault(pair, {
            "sigma": pair[0], "theta": pair[1], "passage": passage, "legitimate": legit, "first_step": step,
            "t": step * self.dt, "agents": list(self.ids) if pair == (1.0, 0.0) else [], "agent_steps": 0,
            "refused_steps": 0})
        if self.ids[r] not in entry["agents"]:
            entry["agents"] = sorted(entry["agents"] + [self.ids[r]])
        self.holding[r] = (pair, step)

    def record(self, step: int, s: np.ndarray, v: np.ndarray | None = None, agreed: np.ndarray | None = None) -> None:
        """Positions s(step), the velocities v(step-1) that led there and the (σ, θ) of each agent.

        Only buffered here; the metrics and the rows are computed for the whole batch in
        `flush` (vectorised, the same values as `metrics.min_distance` and
        `metrics.formation_error` per step)."""
        b = self.buffered
        self.buf_steps[b] = step
        self.buf_pos[b] = s
        self.buf_v[b] = 0.0 if v is None else v
        self.buf_reported[b] = (1.0, 0.0) if agreed is None else agreed
        self.buf_agreed[b] = (1.0, 0.0) if agreed is None else self.reference(step, agreed)
        self.buffered = b + 1
        self.last, self.last_step = s, step
        if step % self.path_every == 0:
            self.path.append(s.copy())
            if len(self.path) > PATH_POINTS:
                self.path, self.path_every = self.path[::2], 2 * self.path_every
        if self.buffered == recording.FLUSH_EVERY:
            self.flush(wait=False)

    def _send_batch(self, steps: np.ndarray, pos: np.ndarray, agreed: np.ndarray, v: np.ndarray,
                    reported: np.ndarray | None = None) -> None:
        """`agreed`: the (σ, θ) each agent is measured against; `reported`: as it said (default the same)."""
        reported = agreed if reported is None else reported
        speed = coordinate_norms(np.moveaxis(v, 2, 0))  # (rows, n): ||v_i|| of each row, as per step
        fastest_rows = np.argmax(speed, axis=1)
        speeds = speed[np.arange(len(speed)), fastest_rows]
        value, a, b = self._closest_pairs(steps, pos)
        if (agreed[:, :, 0] == 1.0).all() and not agreed[:, :, 1].any():
            err = metrics.formation_errors(pos, self.delta, self.edges)
        else:  # some agent scales or rotates its offsets (Algorithm 1): as each sees them, rows alike together
            err = np.empty(len(pos))
            values, which = np.unique(agreed.reshape(len(agreed), -1), axis=0, return_inverse=True)
            which = which.reshape(-1)  # (rows,) whatever shape this numpy gives it
            for u, g in enumerate(values):
                rows = which == u
                err[rows] = metrics.formation_errors(pos[rows], self.edge_offsets(g.reshape(agreed.shape[1:])), self.edges)
        self.errors[steps] = err
        self._note_band(steps, value, a, b)
        at = int(np.argmin(value))  # the first of the batch's minima, as a per-step scan finds
        if value[at] < self.min_d[0]:
            self.min_d = (float(value[at]), int(steps[at]) * self.dt, (self.ids[a[at]], self.ids[b[at]]))
        fastest = int(np.argmax(speeds))
        if speeds[fastest] > self.top_speed[0]:
            self.top_speed = (float(speeds[fastest]), (int(steps[fastest]) - 1) * self.dt,
                              self.ids[fastest_rows[fastest]])
        self.max_disp = max(self.max_disp, float(speeds.max()) * self.dt)
        indexes = recording.time_columns(steps, self.dt_ns)
        for r, i in enumerate(self.ids):
            self.rec.send_columns(f"world/truth/agent_{i}", indexes=indexes,
                                  columns=rr.Scalars.columns(scalars=pos[:, r].copy()))
        for name, x in (("min_distance", value), ("formation_error", err)):
            self.rec.send_columns(f"metrics/{name}", indexes=indexes, columns=rr.Scalars.columns(scalars=x[:, None]))
        if self.obstacles:
            gaps = obstacle_distance_rows(pos, self.obstacles, steps * self.dt)
            flat = gaps.reshape(len(steps), -1)
            nearest = flat.min(axis=1)
            at = int(np.argmin(nearest))
            if nearest[at] < self.min_obstacle[0]:
                r, o = np.unravel_index(int(np.argmin(gaps[at])), gaps[at].shape)
                self.min_obstacle = (float(nearest[at]), int(steps[at]) * self.dt, self.ids[r], int(o))
            inside = nearest < 0.0
            if inside.any():
                self.inside_steps += int(inside.sum())
                if self.first_inside is None:
                    k = int(np.argmax(inside))
                    r, o = np.unravel_index(int(np.argmin(gaps[k])), gaps[k].shape)
                    self.first_inside = {"t": int(steps[k]) * self.dt, "agent": self.ids[r], "obstacle": int(o)}
            self.rec.send_columns("metrics/obstacle_distance", indexes=indexes,
                                  columns=rr.Scalars.columns(scalars=nearest[:, None]))
        if self.sc.passages:
            for r, i in enumerate(self.ids):
                for c, name in enumerate(("sigma", "theta")):
                    self.rec.send_columns(f"metrics/{name}/agent_{i}", indexes=indexes,
                                          columns=rr.Scalars.columns(scalars=reported[:, r, c].copy()[:, None]))

    def _closest_pairs(self, steps: np.ndarray, pos: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """`metrics.min_distances` of the batch, and its collisions noted, block by block of
        rows: every row's distances are its own, so the blocks give the batch's numbers."""
        k, n = pos.shape[:2]
        value, a, b = np.empty(k), np.empty(k, dtype=np.intp), np.empty(k, dtype=np.intp)
        rows = max(1, PAIR_BLOCK // max(1, n * (n - 1) // 2))
        for c in range(0, k, rows):
            dist, ia, ib = metrics.pair_distances(pos[c:c + rows])
            value[c:c + rows], a[c:c + rows], b[c:c + rows] = metrics.closest_pairs(dist, ia, ib)
            self._note_collisions(steps[c:c + rows], dist, ia, ib)
        return value, a, b

    def _note_band(self, steps: np.ndarray, value: np.ndarray, a: np.ndarray, b: np.ndarray) -> None:
        """Rows whose closest pair is inside the overshoot band: how many, the first, the deepest."""
        if self.overshoot is None:
            return
        inside = value < self.overshoot
        if not inside.any():
            return
        self.band["steps"] += int(inside.sum())

        def at(k: int) -> dict:
            return {"t": int(steps[k]) * self.dt, "pair": [self.ids[a[k]], self.ids[b[k]]], "distance": float(value[k])}

        if self.band["first"] is None:
            self.band["first"] = at(int(np.argmax(inside)))
        k = int(np.argmin(value))
        if self.band["deepest"] is None or value[k] < self.band["deepest"]["distance"]:
            self.band["deepest"] = at(k)

    def _note_collisions(self, steps: np.ndarray, dist: np.ndarray, ia: np.ndarray, ib: np.ndarray) -> None:
        """Every pair closer than the collision distance: when it first was, and its closest."""
        close = dist < self.collision_distance
        if not close.any():
            return
        for p in np.flatnonzero(close.any(axis=0)):
            rows = np.flatnonzero(close[:, p])
            low = rows[int(np.argmin(dist[rows, p]))]
            pair = (self.ids[ia[p]], self.ids[ib[p]])
            c = self.collisions.get(pair)
            if c is None:
                c = self.collisions[pair] = {"pair": list(pair), "t": int(steps[rows[0]]) * self.dt,
                                             "closest": np.inf, "t_closest": None}
                if len(self.collisions) <= 10:
                    self.event(int(steps[rows[0]]), f"collision: agents {pair[0]} and {pair[1]} closer than "
                                                    f"{self.collision_distance:g} m at t = {c['t']:.3f} s", "WARN")
            if dist[low, p] < c["closest"]:
                c["closest"], c["t_closest"] = float(dist[low, p]), int(steps[low]) * self.dt

    def flush(self, wait: bool = True) -> None:
        """Send what is buffered and flush the file: a killed world keeps up to here.

        With `wait=False` a copy of the batch is sent from the recorder's own thread, so
        that the world's step loop does not stop for it (several ms at 50 agents, a missed
        deadline for every agent in real time); batches go out in order, and a flush that
        waits first waits for those still under way (and raises what failed there)."""
        k = self.buffered
        batch = None
        if k:
            batch = (self.buf_steps[:k].copy(), self.buf_pos[:k].copy(), self.buf_agreed[:k].copy(),
                     self.buf_v[:k].copy(), self.buf_reported[:k].copy())
            self.buffered = 0
        job = (batch, self.last_step, self.path + [self.last], wait)
        if wait:
            self._drain()
            self._send(*job)
            return
        if self._worker is None:
            self._worker = threading.Thread(target=self._work, name="world-recorder", daemon=True)
            self._worker.start()
        self._jobs.put(job)

    def _send(self, batch, last_step: int, path: list[np.ndarray], wait_file: bool = True) -> None:
        rec = self.rec
        if batch is not None:
            steps, pos, agreed, v, reported = batch
            self._send_batch(steps, pos, agreed, v, reported)
            recording.send_points(rec, "world/agents", steps, self.dt_ns, pos.astype(np.float32))
            self._send_graph(steps, pos)
        recording.set_time(rec, last_step, self.dt_ns)  # per thread in rerun: this one's own
        strips = np.stack(path, axis=1)  # (n, points, m)
        Strips = rr.LineStrips2D if strips.shape[2] == 2 else rr.LineStrips3D
        rec.log("world/paths", Strips(strips, labels=[f"{i}" for i in self.ids], colors=self._colours()))
        if any(ob.moving for ob in self.obstacles):
            self._log_obstacles(last_step, static=False)
        recording.flush(rec, 10.0 if wait_file else 0.0)

    def _work(self) -> None:
        while True:
            job = self._jobs.get()
            try:
                self._send(*job)
            except Exception as exc:  # raised again by the next flush that waits
                self._failed.append(exc)
            finally:
                self._jobs.task_done()

    def _drain(self) -> None:
        if self._worker is not None:
            self._jobs.join()
        if self._failed:
            raise self._failed.pop(0)

    def event(self, step: int, message: str, level: str = "INFO") -> None:
        recording.text(self.rec, "log/world", step, self.dt_ns, message, level)

    def numbers(self, steps_done: int) -> dict:
        """The run's metrics for world.json / summary.json."""
        sc, dt = self.sc, self.dt
        beta = sc.control.beta if "beta" in sc.control.resolved.control_fields else None  # a built-in's
        band = metrics.chattering_band(len(sc.graph.sensing), sc.run.dim, beta or 0.0, self.f_max, dt)
        errors = self.errors[: steps_done + 1]
        flew_apart, limit = metrics.diverged(errors, self.delta, self.edges)
        collisions = sorted(self.collisions.values(), key=lambda c: c["t"])
        return {
            "collisions": {"distance": self.collision_distance, "pairs": len(collisions),
                           "first": collisions[:20]},
            "max_speed": {"value": self.top_speed[0], "t": self.top_speed[1], "agent": self.top_speed[2]},
            "diverged": flew_apart,
            "divergence_limit": limit,
            "min_distance": {"value": self.min_d[0], "t": self.min_d[1], "pair": list(self.min_d[2])},
            "final_formation_error": float(errors[-1]),
            "convergence_time": metrics.convergence_time(np.arange(steps_done + 1) * dt, errors, band),
            "formation_error_band": band,
            "remark2_bound": (metrics.remark2_bound(sc.start, sc.delta, sc.index(sc.leader.id), beta, self.f_max)
                              if beta is not None else None),  # Remark 2 is about eq. (6)-(7)
            "max_step_displacement": self.max_disp,
            "min_obstacle_distance": (
                {"value": self.min_obstacle[0], "t": self.min_obstacle[1], "agent": self.min_obstacle[2],
                 "obstacle": self.min_obstacle[3]} if self.obstacles else None),
            "inside_obstacle": ({"steps": self.inside_steps, "first": self.first_inside} if self.obstacles else None),
            "agreed_pairs": self.pair_list(steps_done),
            "overshoot_band": ({"below": self.overshoot, **self.band} if self.overshoot is not None else None),
        }

    def pair_list(self, steps_done: int) -> list[dict]:
        """Every (σ, θ) an agent reported, in the order they came, (1, 0) first: the passage
        it comes from (None for (1, 0), and for a pair no passage implies, whose
        `legitimate` is false), when it came first, the agents that held it and for how
        many agent-steps, and the agent-steps it was reported but not measured against."""
        out = {pair: dict(entry) for pair, entry in self.agreed_pairs.items()}
        for pair, since in self.holding:
            out[pair]["agent_steps"] += steps_done + 1 - since
        return sorted(out.values(), key=lambda e: (e["first_step"], e["sigma"], e["theta"]))

    def _colours(self) -> list[list[int]]:
        return [[230, 60, 60] if i == self.sc.leader.id else [60, 120, 230] for i in self.ids]

    def _log_static(self) -> None:
        rec, m = self.rec, self.sc.run.dim
        Points = rr.Points2D if m == 2 else rr.Points3D
        rec.log("world/agents", Points.from_fields(labels=[f"{i}" for i in self.ids], colors=self._colours(), radii=0.08),
                static=True)
        rec.log("world/graph", (rr.Arrows2D if m == 2 else rr.Arrows3D).from_fields(colors=[[150, 150, 150]]), static=True)
        for name in ("min_distance", "formation_error"):
            rec.log(f"metrics/{name}", rr.SeriesLines(names=[name]), static=True)
        for i in self.ids:
            rec.log(f"world/truth/agent_{i}", rr.SeriesLines(names=["x", "y", "z"][:m]), static=True)
        self._log_obstacles(0, static=True)

    def _log_obstacles(self, step: int, static: bool) -> None:
        """Stationary obstacles once (static), moving ones at each flush."""
        rec, m = self.rec, self.sc.run.dim
        if not static:
            recording.set_time(rec, step, self.dt_ns)
        for k, (ob, now) in enumerate(zip(self.obstacles, obstacles_at(self.obstacles, step * self.dt))):
            if ob.moving == static:
                continue
            colour = [120, 120, 120] if ob.convex else [200, 140, 40]
            if ob.shape == "polygon":
                ring = np.vstack([now.vertices, now.vertices[:1]])
                rec.log(f"world/obstacles/{k}", rr.LineStrips2D([ring], colors=[colour]), static=static)
            elif m == 2:
                rec.log(f"world/obstacles/{k}", rr.Points2D([now.center], radii=[ob.radius], colors=[colour]), static=static)
            else:
                rec.log(f"world/obstacles/{k}", rr.Ellipsoids3D(centers=[now.center], half_sizes=[[ob.radius] * 3],
                                                              colors=[colour]), static=static)

    def _send_graph(self, steps: np.ndarray, positions: np.ndarray) -> None:
        """The sensing graph as arrows i -> j (i senses j), one set per step."""
        rows, _, m = positions.shape
        e = self.edges
        origins = positions[:, e[:, 0], :].reshape(-1, m).astype(np.float32)
        vectors = (positions[:, e[:, 1], :] - positions[:, e[:, 0], :]).reshape(-1, m).astype(np.float32)
        Arrows = rr.Arrows2D if m == 2 else rr.Arrows3D
        self.rec.send_columns(
            "world/graph",
            indexes=recording.time_columns(steps, self.dt_ns),
            columns=Arrows.columns(origins=origins, vectors=vectors).partition(np.full(rows, len(e))),
        )
