"""`formation report DIR`: figures in the paper's style and a metrics table, made from the
run's recording (trajectories on the left; minimum inter-agent distance and formation
error against time on the right, as in the paper's Fig. 3-4)."""

from __future__ import annotations

import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only, no screen needed
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from launcher.export import read_trajectories  # noqa: E402
from world import metrics  # noqa: E402


def _series(tr, delta, edges):
    dist = np.array([metrics.min_distance(s)[0] for s in tr.s])
    err = np.array([metrics.formation_error(s, delta, edges) for s in tr.s])
    return dist, err


def report(run_dir: Path, scenario) -> list[Path]:
    """Write DIR/report/overview.png and DIR/report/metrics.txt; returns the paths."""
    run_dir = Path(run_dir)
    out = run_dir / "report"
    out.mkdir(exist_ok=True)
    sc = scenario
    tr = read_trajectories(run_dir)
    edges = np.array([[sc.index(i), sc.index(j)] for i, j in sc.graph.sensing])
    dist, err = _series(tr, sc.delta, edges)
    summary = json.loads((run_dir / "summary.json").read_text())

    fig = plt.figure(figsize=(14, 4.2))
    m = tr.s.shape[2]
    ax = fig.add_subplot(1, 3, 1, projection="3d" if m == 3 else None)
    for r, i in enumerate(tr.ids):
        leader = i == sc.leader.id
        xyz = [tr.s[:, r, c] for c in range(m)]
        ax.plot(*xyz, color="tab:red" if leader else "tab:blue", lw=1.6 if leader else 0.9,
                label="leader" if leader else ("followers" if r == (1 if tr.ids[0] == sc.leader.id else 0) else None))
        ax.plot(*[c[:1] for c in xyz], "o", color="0.4", ms=4)
        ax.plot(*[c[-1:] for c in xyz], "s", color="k", ms=4)
    final = tr.s[-1]
    for a, b in edges:
        ax.plot(*[[final[a, c], final[b, c]] for c in range(m)], color="0.6", lw=0.6, ls=":")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    if m == 2:
        ax.set_aspect("equal", adjustable="datalim")
    ax.set_title(f"{sc.run.name}: trajectories (o start, \u25a0 end)")
    ax.legend(loc="best", fontsize=8)

    # The whole run, and its first moments, where the shape forms.
    conv = summary.get("convergence_time")
    t_zoom = min(tr.t[-1], max(1.0, 3 * conv) if conv else tr.t[-1] / 5)
    for col, (t_max, title) in enumerate([(tr.t[-1], f"law {sc.control.law}"), (t_zoom, f"first {t_zoom:.2g} s")], 2):
        ax2 = fig.add_subplot(1, 3, col)
        keep = tr.t <= t_max
        ax2.plot(tr.t[keep], dist[keep], color="tab:blue", label="minimum inter-agent distance")
        ax2.plot(tr.t[keep], err[keep], "k--", label="formation error")
        ax2.set_xlabel("t [s]")
        ax2.set_ylabel("[m]")
        ax2.set_ylim(bottom=0)
        ax2.set_title(title)
        ax2.legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    png = out / "overview.png"
    fig.savefig(png, dpi=110)
    plt.close(fig)

    k = int(np.argmin(dist))
    rows = [
        ("scenario", sc.run.name),
        ("status", summary["status"]),
        ("steps", summary["steps"]),
        ("simulated time [s]", f"{tr.t[-1]:.3f}"),
        ("steps per second", f"{summary['steps_per_second']:.0f}" if summary["steps_per_second"] else "-"),
        ("min inter-agent distance [m]", f"{dist[k]:.4f} at t = {tr.t[k]:.3f} s"),
        ("final formation error [m]", f"{err[-1]:.4f}"),
        ("formation error band [m]", f"{summary['formation_error_band']:.4f}"),
        ("convergence time [s]", f"{summary['convergence_time']:.3f}" if summary["convergence_time"] is not None else "never"),
        ("Remark 2 bound [s]", f"{summary['remark2_bound']:.3f}"),
        ("largest step displacement [m]", f"{summary['max_step_displacement']:.5f}"),
    ]
    width = max(len(a) for a, _ in rows)
    txt = out / "metrics.txt"
    txt.write_text("".join(f"{a:<{width}}  {b}\n" for a, b in rows))
    return [png, txt]
