"""The progress line of a run, as `formation run` shows it and `formation status` prints it."""

from __future__ import annotations

import json
import os
import time
from pathlib import Path
from typing import TYPE_CHECKING, NamedTuple

if TYPE_CHECKING:  # `formation status` prints the line without importing the codec (and numpy)
    from formation_swarm.bus import wire


class Kept(NamedTuple):
    """What the line shows of the world's latest Progress, as the launcher keeps it in
    `DIR/.progress` (JSON: `formation status` reads it instead of waiting for the next one)."""

    t: float
    step: int
    steps: int
    steps_per_second: float


def keep(path: Path, p: wire.Progress) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(Kept(p.t, p.step, p.steps, p.steps_per_second)._asdict()))
    os.replace(tmp, path)


def kept(path: Path, fresh: float = 2.0) -> Kept | None:
    """The kept progress if it is at most `fresh` s old (the world sends one about twice a
    second), else None."""
    try:
        if time.time() - path.stat().st_mtime > fresh:
            return None
        return Kept(**json.loads(path.read_text()))
    except (OSError, ValueError, TypeError):
        return None


def clock(seconds: float) -> str:
    """`m:ss`, or `h:mm:ss` from an hour on (an ETA, an elapsed time)."""
    seconds = int(round(seconds))
    h, rest = divmod(seconds, 3600)
    return f"{h}:{rest // 60:02d}:{rest % 60:02d}" if h else f"{rest // 60}:{rest % 60:02d}"


def progress_line(name: str, p: wire.Progress | Kept, final: bool = False) -> str:
    """`[name] t = … s  step k/K  … steps/s  ETA m:ss`: the estimate is the steps left at
    the world's current rate (none once the run is over or before it has a rate)."""
    line = ((f"[{name}] " if name else "")
            + f"t = {p.t:.2f} s  step {p.step + 1}/{p.steps}  {p.steps_per_second:,.0f} steps/s")
    left = p.steps - (p.step + 1)
    if not final and left > 0 and p.steps_per_second > 0:
        line += f"  ETA {clock(left / p.steps_per_second)}"
    return line
