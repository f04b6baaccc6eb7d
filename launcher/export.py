"""`formation export DIR --csv FILE`: a run's trajectories, read back from its recording."""

from __future__ import annotations

import csv
from pathlib import Path

from recording.read import read_trajectories


def export_csv(run_dir: Path, out: Path) -> int:
    """Write t,agent,x,y[,z] for every step and agent; returns the number of rows."""
    tr = read_trajectories(run_dir)
    m = tr.s.shape[2]
    with open(out, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["t", "agent", *"xyz"[:m]])
        for k, t in enumerate(tr.t):
            for r, i in enumerate(tr.ids):
                # repr() of a float64 round-trips exactly
                w.writerow([repr(float(t)), i, *(repr(float(x)) for x in tr.s[k, r])])
    return len(tr.t) * len(tr.ids)
