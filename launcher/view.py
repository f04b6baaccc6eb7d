"""`formation view RUN_DIR`: the Rerun viewer on a run. A running run with a live stream
(`--view`/`--serve`) is joined through its proxy, which replays the run from its start; a
finished run opens its merged recording."""

from __future__ import annotations

import os
import sys
from pathlib import Path

import recording
from launcher.rundir import UserError, read_run


def viewer_targets(run_dir: Path) -> list[str]:
    """What to open: the live stream's URL, the merged recording, or (a run that ended
    without a merge, e.g. its launcher was killed) every process's own file: they share
    the run's recording id, so the viewer shows them as one recording."""
    info = read_run(run_dir)
    running = info.launcher_alive() is not False and info.finished_status() is None
    if running:
        if info.stream:
            return [info.stream]
        raise UserError(f"{run_dir}: the run is running without a live stream (start it with --view or --serve); "
                        f"its recording is merged when it ends")
    rrd = info.run_dir / "recording.rrd"
    if rrd.is_file():
        return [str(rrd)]
    parts = sorted(str(p) for p in info.run_dir.glob("*.rrd"))
    if not parts:
        raise UserError(f"{run_dir}: no recording at all (the run wrote no .rrd file)")
    return parts


def view(run_dir: Path, viewer_args: list[str] = ()) -> int:
    """Become the viewer (exec): a signal to this process reaches the viewer itself, and no
    viewer is left behind when this process is stopped."""
    args = list(viewer_args)
    if args[:1] == ["--"]:
        args = args[1:]
    targets = viewer_targets(run_dir)
    binary = recording.rerun_binary()
    sys.stdout.flush()
    sys.stderr.flush()
    os.execv(binary, [binary, *targets, *args])
    return 1  # not reached
