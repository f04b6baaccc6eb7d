"""The falsifier's `report.png`: the lowest robustness so far against evaluations, for the
optimiser and the uniform baseline (every evaluation a dot), and the worst run's paths and
its minimum inter-agent distance over time."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure  # a figure of its own: the caller's backend is left alone

COLOURS = {"cma": "tab:blue", "uniform": "tab:orange"}


def draw(path: Path, spec, evaluations: list, worst_run: Path | None) -> None:
    fig = Figure(figsize=(12, 4.2))
    FigureCanvasAgg(fig)
    ax, paths, dist = fig.subplots(1, 3)
    for method in dict.fromkeys(e.method for e in evaluations):
        evs = [e for e in evaluations if e.method == method and e.robustness is not None]
        if not evs:
            continue
        n = np.array([e.n for e in evs])
        r = np.array([e.robustness for e in evs])
        c = COLOURS.get(method, "tab:gray")
        ax.plot(n, r, ".", color=c, alpha=0.35)
        ax.step(n, np.minimum.accumulate(r), where="post", color=c, label=f"{method}: lowest so far")
    ax.axhline(0.0, color="k", lw=0.8)
    ax.set_xlabel("evaluation (runs)")
    ax.set_ylabel("robustness")
    ax.set_title("robustness (< 0: violated)")
    ax.legend(fontsize=8)
    if worst_run is not None:
        _worst(paths, dist, worst_run)
    fig.suptitle(f"{spec.path.name}: budget {spec.budget} runs per method, seed {spec.seed}")
    fig.tight_layout(rect=(0, 0, 1, 0.94))
    fig.savefig(path, dpi=110)


def _worst(paths, dist, run_dir: Path) -> None:
    from formation_swarm.experiments import open_run
    from formation_swarm.scenario import load

    got = open_run(run_dir)
    sc = load(run_dir / "scenario.toml")
    s = got.s
    for r, i in enumerate(got.ids):
        paths.plot(s[:, r, 0], s[:, r, 1], lw=1, color="k" if i == sc.leader.id else None,
                   label=f"{i}" + (" (leader)" if i == sc.leader.id else ""))
        paths.plot(*s[0, r, :2], "o", ms=3, color="0.4")
    paths.set_aspect("equal", adjustable="datalim")
    paths.set_title(f"worst run {run_dir.name}: paths")
    paths.legend(fontsize=7, ncol=2)
    from formation_swarm.core import metrics

    md = metrics.min_distances(s)[0]
    dist.plot(got.t, md, lw=1)
    dist.axhline(sc.control.collision_distance, color="tab:red", lw=0.8, ls="--", label="collision distance")
    dist.set_yscale("log")
    dist.set_xlabel("t (s)")
    dist.set_ylabel("min inter-agent distance (m)")
    dist.set_title(f"closest {md.min():.3g} m at t = {got.t[int(np.argmin(md))]:.3g} s")
    dist.legend(fontsize=8)
