"""Real time beyond what the machine carries: the miss rate over a sliding window, and what
the world does about it (`--on-overload`: slow down, stop, or only warn)."""

from __future__ import annotations

from collections import deque

from formation_swarm.scenario.modes import OVERLOAD_MISS_RATE

OVERLOAD_WINDOW = 0.5  # s of simulated steps (at least 10 steps) over which the miss rate is measured
SLOW_FACTOR = 1.5  # `on_overload` slow: the wall-clock period grows by this factor at a time ...
MAX_SLOWDOWN = 64.0  # ... up to this many times dt


class Overload:
    """The miss rate over a sliding window of steps, overload intervals and what is done
    about them (`action`: "slow", "stop" or "warn"). Times are simulated (step x dt)."""

    def __init__(self, dt: float, action: str, window: int | None = None):
        self.dt, self.action = dt, action
        self.window = window if window is not None else max(10, int(round(OVERLOAD_WINDOW / dt)))
        self.period = dt  # the wall-clock period of a step
        self.recent: deque = deque(maxlen=self.window)  # (misses, commands) per step
        self.intervals: list[dict] = []
        self.changes: list[dict] = []  # each slowdown: step, new period
        self.since = [0, 0]  # misses and commands since the last slowdown (or the start)
        self.events: list[tuple[str, str]] = []

    @property
    def overloaded(self) -> bool:
        return bool(self.intervals) and self.intervals[-1]["end"] is None

    def step(self, k: int, misses: int, commands: int) -> str | None:
        """Step k had `misses` deadline misses among `commands` expected commands. Returns
        "slowed" when the period just grew, "stop" when the run should end, else None."""
        self.recent.append((misses, commands))
        self.since[0] += misses
        self.since[1] += commands
        if len(self.recent) < self.window:
            return None
        m, n = (sum(x) for x in zip(*self.recent))
        rate = m / n if n else 0.0
        t = k * self.dt
        if not self.overloaded:
            if rate <= OVERLOAD_MISS_RATE:
                return None
            self.intervals.append({"start": t, "end": None, "start_step": k, "end_step": None,
                                   "peak_miss_rate": rate, "period_at_start": self.period})
            self.events.append(("WARN", f"overload at t = {t:.3f} s: {100 * rate:.0f} % of the commands of the last "
                                        f"{self.window} steps missed their deadline (over "
                                        f"{100 * OVERLOAD_MISS_RATE:.0f} %); on-overload {self.action}"))
            return self._act(k, rate)
        iv = self.intervals[-1]
        iv["peak_miss_rate"] = max(iv["peak_miss_rate"], rate)
        if rate <= OVERLOAD_MISS_RATE:
            iv["end"], iv["end_step"] = t, k
            self.events.append(("INFO", f"overload over at t = {t:.3f} s: {100 * rate:.0f} % misses over the last "
                                        f"{self.window} steps at a period of {1e3 * self.period:.4g} ms "
                                        f"({self.slowdown:.3g} x slower than real time)"))
            return None
        return self._act(k, rate) if self.action == "slow" else None

    def _act(self, k: int, rate: float) -> str | None:
        if self.action == "stop":
            return "stop"
        if self.action != "slow" or self.period >= MAX_SLOWDOWN * self.dt * (1 - 1e-12):
            return None
        self.period = min(self.period * SLOW_FACTOR, MAX_SLOWDOWN * self.dt)
        self.changes.append({"step": k, "t": k * self.dt, "period": self.period, "miss_rate": rate})
        self.recent.clear()  # judge the new rate on its own steps
        self.since = [0, 0]
        self.events.append(("WARN", f"slowing down at t = {k * self.dt:.3f} s: a step now takes "
                                    f"{1e3 * self.period:.4g} ms of wall time for {1e3 * self.dt:.4g} ms simulated "
                                    f"({self.slowdown:.3g} x slower than real time)"))
        return "slowed"

    @property
    def slowdown(self) -> float:
        return self.period / self.dt

    def take_events(self) -> list[tuple[str, str]]:
        out, self.events = self.events, []
        return out

    def numbers(self) -> dict:
        m, n = self.since
        return {"on_overload": self.action, "window_steps": self.window, "miss_rate_threshold": OVERLOAD_MISS_RATE,
                "intervals": self.intervals, "slowdowns": self.changes, "slowdown": self.slowdown,
                "period_s": self.period,
                "settled_miss_rate": m / n if n else None,  # since the last slowdown (or the start)
                "settled_from_step": self.changes[-1]["step"] if self.changes else 0}
