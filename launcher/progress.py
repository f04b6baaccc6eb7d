"""The progress line of a run, as `formation run` shows it and `formation status` prints it."""

from __future__ import annotations

from bus import wire


def _clock(seconds: float) -> str:
    seconds = int(round(seconds))
    h, rest = divmod(seconds, 3600)
    return f"{h}:{rest // 60:02d}:{rest % 60:02d}" if h else f"{rest // 60}:{rest % 60:02d}"


def progress_line(name: str, p: wire.Progress, final: bool = False) -> str:
    """`[name] t = … s  step k/K  … steps/s  ETA m:ss`: the estimate is the steps left at
    the world's current rate (none once the run is over or before it has a rate)."""
    line = ((f"[{name}] " if name else "")
            + f"t = {p.t:.2f} s  step {p.step + 1}/{p.steps}  {p.steps_per_second:,.0f} steps/s")
    left = p.steps - (p.step + 1)
    if not final and left > 0 and p.steps_per_second > 0:
        line += f"  ETA {_clock(left / p.steps_per_second)}"
    return line
