"""summary.json: the status words a run ends with, the exit code of each, and the one
reader every room uses (the launcher writes the file; report, export, the sweep, the law
check, the Python API and the benchmark read it back through `read_summary`)."""

from __future__ import annotations

import enum
import json
from pathlib import Path

SUMMARY_FILE = "summary.json"


class Status(enum.StrEnum):
    """How a run ended (summary.json `status`); a str, so it compares with the file's text."""

    COMPLETED = "completed"  # ran to its end, safe and clean
    DEGRADED = "degraded"  # ran to its end, safe, not clean (`degraded` lists why: rundir/verdict.py)
    UNSAFE = "unsafe"  # ran to its end, but collided, entered an obstacle or diverged
    FAILED = "failed"  # a process failed, or the run could not start
    OVERLOADED = "overloaded"  # real time, `--on-overload stop`: the world ended the run (world/realtime.py)
    INTERRUPTED = "interrupted"  # Ctrl-C, SIGTERM or `formation stop`

    @property
    def ran_to_the_end(self) -> bool:
        return self in (Status.COMPLETED, Status.DEGRADED, Status.UNSAFE)

    @property
    def safe(self) -> bool:
        """Ran to the end with no collision, no obstacle entered and no divergence."""
        return self in (Status.COMPLETED, Status.DEGRADED)


# `formation run`'s exit code for each status (README's table; the CLI's help prints it).
EXIT_CODE = {Status.COMPLETED: 0, Status.FAILED: 1, Status.OVERLOADED: 1, Status.INTERRUPTED: 130, Status.UNSAFE: 3,
             Status.DEGRADED: 4}
UNSAFE_EXIT = EXIT_CODE[Status.UNSAFE]
DEGRADED_EXIT = EXIT_CODE[Status.DEGRADED]


class SummaryError(ValueError):
    """A run folder whose summary.json is missing or not a run's summary."""


def read_summary(run_dir: Path) -> dict:
    """The summary of the run in `run_dir` as written, its `status` checked to be a Status
    word; SummaryError saying why not."""
    path = Path(run_dir) / SUMMARY_FILE
    try:
        summary = json.loads(path.read_text())
    except FileNotFoundError:
        raise SummaryError(f"{run_dir}: no {SUMMARY_FILE} (the run has not finished, or never started)") from None
    except (OSError, ValueError) as exc:
        raise SummaryError(f"{path}: not readable: {exc}") from None
    if not isinstance(summary, dict) or summary.get("status") not in set(Status):
        raise SummaryError(f"{path}: not a run's summary (status {summary.get('status') if isinstance(summary, dict) else None!r})")
    return summary


def status_of(run_dir: Path) -> Status | None:
    """The finished run's status, or None when it has no readable summary."""
    try:
        return Status(read_summary(run_dir)["status"])
    except SummaryError:
        return None
