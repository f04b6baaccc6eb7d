"""The world's real-time loop: it steps on the wall clock, whatever the agents do.

Tick k is due at t0 + k dt, t0 being when every agent that is up has answered the sensing
of step 0 (sent before the clock starts; at most the step deadline). At tick k the world
integrates s(k) = s(k-1) + dt v̄, records s(k), then sends every agent its sensing of
s(k). A command applies from the moment it arrives: v̄ is each agent's velocity averaged
over the wall-clock interval between ticks k-1 and k, the command held at tick k-1 up to
the arrival of the next one, that one up to the next arrival or the tick (zero before the
first command). For the step, a command counts as

- fresh: it answers the sensing of step k-1, the one sent at the previous tick;
- late: the latest command answers an older step (the agent missed the deadline and its
  older command keeps applying);
- missing: no command has arrived from that agent yet (v = 0).

A late or missing command is a deadline miss. The world records, per step and agent, that
status and the age of the sensing the applied command was computed from (in steps), and
per command its latency (arrival minus the send time of the sensing it answers). Ticks
are never skipped: a world that falls behind runs the next tick at once, and the lag
shows as step jitter. Integration always uses the nominal dt.

Degrading safely (docs/architecture.md, real-time mode):

- the command watchdog: a command whose sensing is more than `command_max_age` older
  (simulated time) than the step it would apply to is not applied; the agent stops where
  it is (v = 0, from that tick on) until a young enough command comes (`AgentHealth.watchdog`);
- overload (`world.overload.Overload`): the miss rate over a sliding window of `OVERLOAD_WINDOW` s of
  steps above `OVERLOAD_MISS_RATE` is an overload interval, logged; `on_overload` slow
  lengthens the wall-clock period by `SLOW_FACTOR` (up to `MAX_SLOWDOWN` x dt) each
  full window that is still overloaded, until deadlines hold; it never speeds up again
  in the run; stop ends the run with status "overloaded"; warn only logs.
"""

from __future__ import annotations

import sys
import threading
import time

import numpy as np

from formation_swarm import recording
from formation_swarm.bus import wire
from formation_swarm.rundir.summary import Status
from formation_swarm.world.lockstep import RESEND_AFTER
from formation_swarm.world.overload import Overload

FRESH, LATE, MISSING = 0, 1, 2


class Latest:
    """The latest command of each agent; filled from the zenoh callback thread.

    Has the attributes of `world.node.Lockstep` that the world's callbacks use
    (`row`, `offer`, `complete`, `missing`, `stale`).
    """

    def __init__(self, ids: tuple[int, ...], dim: int, steps: int):
        self.ids = ids
        self.row = {i: r for r, i in enumerate(ids)}
        self.v = np.zeros((len(ids), dim))  # the command applying at the last tick
        self.pending: list[list[tuple[float, np.ndarray]]] = [[] for _ in ids]  # arrivals since
        self.step = np.full(len(ids), -1, dtype=np.int64)  # step the newest command answers
        self.arrived = np.full(len(ids), -np.inf)  # monotonic time of its arrival
        self.evading = np.zeros(len(ids), dtype=bool)  # Ω_i of each agent's newest command
        self.agreed = np.tile([1.0, 0.0], (len(ids), 1))  # (σ, θ) of each agent's newest command
        self.sent = np.full(steps + 1, np.nan)  # monotonic send time of each step's sensing
        self.latency = np.full((steps + 1, len(ids)), np.nan)  # s, per step answered
        self.lock = threading.Lock()
        self.complete = threading.Event()  # set only to wake the loop on failure
        self.stale = 0

    def offer(self, agent: int, msg: wire.Command) -> None:
        now = time.monotonic()
        with self.lock:
            r = self.row[agent]
            if not 0 <= msg.step < len(self.sent) or msg.step <= self.step[r] or np.isnan(self.sent[msg.step]):
                self.stale += 1
                return
            self.pending[r].append((now, msg.v))
            self.evading[r] = bool(msg.evading)
            self.agreed[r, 0], self.agreed[r, 1] = msg.sigma, msg.theta
            self.step[r] = msg.step
            self.arrived[r] = now
            self.latency[msg.step, r] = now - self.sent[msg.step]

    def advance(self, t_from: float, t_to: float) -> tuple[np.ndarray, np.ndarray]:
        """Each agent's velocity averaged over [t_from, t_to] (monotonic times of two
        ticks), each command applying from its arrival; and the step each agent's newest
        command answers. Arrivals are then folded into the command held from t_to on."""
        span = t_to - t_from
        with self.lock:
            mean = np.empty_like(self.v)
            for r, arrivals in enumerate(self.pending):
                if not arrivals:
                    mean[r] = self.v[r]
                    continue
                acc, last, v = np.zeros(self.v.shape[1]), t_from, self.v[r]
                for a, v_new in arrivals:
                    a = min(max(a, t_from), t_to)
                    acc += (a - last) * v
                    last, v = a, v_new
                acc += (t_to - last) * v
                mean[r] = acc / span if span > 0 else v
                self.v[r] = v
                arrivals.clear()
            return mean, self.step.copy()

    def halt(self, rows) -> None:
        """The commands held for `rows` stop applying (the watchdog): v = 0 until a new one arrives."""
        with self.lock:
            self.v[rows] = 0.0

    def missing(self) -> list[int]:
        with self.lock:
            return [i for i, k in zip(self.ids, self.step) if k < 0]

    def silent_since(self, t: float) -> list[int]:
        with self.lock:
            return [i for i, a in zip(self.ids, self.arrived) if a < t]


def _stats(x: np.ndarray, scale: float = 1.0) -> dict:
    x = x[np.isfinite(x)]
    if x.size == 0:
        return {"median": None, "p99": None, "max": None, "count": 0}
    return {"median": float(np.median(x)) * scale, "p99": float(np.percentile(x, 99)) * scale,
            "max": float(x.max()) * scale, "count": int(x.size)}


def _first_answers(world, latest: Latest) -> None:
    """Wait until every agent that is up has answered step 0, at most the step deadline;
    sensing goes out drop-when-congested, so a missing agent gets it again every
    RESEND_AFTER, as in lockstep."""
    now = time.monotonic()
    deadline, resend_at = now + world.step_deadline, now + RESEND_AFTER
    while time.monotonic() < deadline and not world.stop.wait(0.001):
        up = set(world.health.up())  # one that dies meanwhile is not waited for
        missing = [i for i in latest.missing() if i in up]  # before the clock, no command yet
        if not missing:
            return
        if time.monotonic() >= resend_at:
            world.resend_sensing(missing)
            resend_at += RESEND_AFTER


def realtime_loop(world) -> dict:
    """Step `world` (a `world.node.World` whose agents are ready) on the wall clock.

    Returns the real-time numbers for world.json. Records, per step, each agent's command
    status (0 fresh, 1 late, 2 missing) and sensing age (steps) under `world/realtime/`.
    """
    sc = world.sc
    dt, K, n = sc.run.dt, sc.run.steps, sc.n
    # The recorder's thread holds the GIL while it sends a batch: the tick waits at most
    # this long for it (Python's default, 5 ms, is half a period at 100 Hz).
    sys.setswitchinterval(0.0005)
    latest = Latest(sc.ids, sc.run.dim, K)
    world.lockstep = latest  # the command callback offers to whatever is here
    status = np.full((K, n), MISSING, dtype=np.int8)
    age = np.full((K, n), -1, dtype=np.int64)
    jitter = np.full(K + 1, np.nan)
    cols = recording.StepColumns(
        world.recorder.rec, recording.dt_nanoseconds(dt),
        {f"world/realtime/agent_{i}/{what}": 1 for i in sc.ids for what in ("status", "sensing_age")})
    max_age = world.command_max_age
    overload = Overload(dt, world.on_overload)
    s = world.begin_run(f"all {n} agents ready; {K} steps of {dt:g} s in real time ({1 / dt:g} Hz); "
                        f"command watchdog {max_age:g} s; on overload: {world.on_overload}")
    # Step 0 is answered before the clock starts: the first message on each route is slow
    # (zenoh resolves it and the router checks it against the access rules, 15-30 ms at
    # 50 agents), and on the clock it made every agent miss the first steps.
    world.begin_step(0)
    latest.sent[0] = time.monotonic()
    world.publish_sensing(0, s)
    _first_answers(world, latest)
    t0 = time.monotonic()
    t_tick = t0
    t_base, k_base = t0, 0  # the period changes only when the swarm is slowed down
    k = 1
    while True:
        target = t_base + (k - k_base) * overload.period
        wait = target - time.monotonic()
        if wait > 0 and world.stop.wait(wait):
            break
        now = time.monotonic()
        jitter[k] = now - target
        if world.stop.is_set():
            break
        world.begin_step(k)
        v, held = latest.advance(t_tick, now)
        st = np.where(held < 0, MISSING, np.where(held == k - 1, FRESH, LATE))
        status[k - 1] = st
        age[k - 1] = np.where(held < 0, -1, (k - 1) - held)
        # The watchdog: a command computed from sensing older than max_age is not applied.
        present = set(world.health.present())
        live = [r for r, i in enumerate(sc.ids) if i in present]
        too_old = [r for r in live if held[r] >= 0 and age[k - 1, r] * dt > max_age * (1 + 1e-9)]
        world.health.watchdog({sc.ids[r]: float(age[k - 1, r] * dt) for r in too_old},
                              [sc.ids[r] for r in live if held[r] >= 0 and r not in too_old], k - 1, max_age)
        if too_old:
            latest.halt(too_old)
        down = [r for r, i in enumerate(sc.ids) if i not in world.health.up()]
        v[down] = 0.0  # a dead, killed or stale agent stops where it is (docs/faults.md)
        action = overload.step(k - 1, int((st[live] != FRESH).sum()), len(live))
        for level, text in overload.take_events():
            world.note(k, text, level)
        if action == "slowed":
            t_base, k_base = target, k
        elif action == "stop" and not world.stop.is_set():
            iv = overload.intervals[-1]
            world.end_early(Status.OVERLOADED.value, f"overloaded: {100 * iv['peak_miss_rate']:.0f} % of the commands missed "
                                          f"their deadline over {overload.window} steps at t = {iv['start']:.3f} s; "
                                          f"--on-overload stop ended the run")
        row = cols.row(k - 1)  # agent by agent: status, sensing age
        row[0::2], row[1::2] = st, age[k - 1]
        with latest.lock:
            evading, agreed = latest.evading.copy(), latest.agreed.copy()
        s = world.end_step(k, s, v, evading, agreed)
        silent = latest.silent_since(now - world.command_timeout) if now - t0 > world.command_timeout else []
        if len(silent) == sc.n and not world.abort:  # as in lockstep: only when no agent answers
            world.fail(f"no command from any agent within {world.command_timeout:g} s (step {k})")
        if world.stop.is_set() or k == K:
            break
        t_tick = now
        latest.sent[k] = time.monotonic()
        world.publish_sensing(k, s)
        k += 1
    t_end = time.monotonic()
    cols.flush()
    done = world.steps_done
    st = status[:done]
    fresh, late, missing = (int((st == c).sum()) for c in (FRESH, LATE, MISSING))
    commands = done * n
    return {
        "rate_hz": 1.0 / dt,
        "steps": done,
        "commands": commands,
        "fresh": fresh,
        "late": late,
        "missing": missing,
        "deadline_misses": late + missing,
        "deadline_miss_rate": (late + missing) / commands if commands else None,
        "command_latency_ms": _stats(latest.latency[:done], 1e3),
        "step_jitter_ms": _stats(jitter[: done + 1], 1e3),
        "sensing_age_steps": _stats(age[:done][age[:done] >= 0].astype(float)),
        "stale_commands": latest.stale,
        "command_max_age": max_age,
        "watchdog": {what: world.health.counts[f"watchdog_{what}"] for what in ("stops", "resumes", "steps")},
        "overload": overload.numbers(),
        # simulated seconds per wall second while stepping (1 in real time; below 1 when slowed or behind)
        "real_time_factor": done * dt / (t_end - t0) if t_end > t0 and done else None,
    }
