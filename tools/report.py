"""`formation report DIR`: figures in the paper's style and a metrics table, made from the
run's recording (trajectories on the left; minimum inter-agent distance and formation
error against time on the right, as in the paper's Fig. 3-4)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import NamedTuple

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure  # a figure of its own: the caller's backend (a notebook's) is left alone
from matplotlib.patches import Circle

from formation_swarm.core.kinematics import obstacle_distance_rows, obstacles_at
from formation_swarm.recording.read import read_scalars, read_trajectories
from formation_swarm.rundir.folder import REPORT_DIR, REPORT_FILES
from formation_swarm.rundir.summary import read_summary

DPI = 110


class Overview(NamedTuple):
    """The overview figure and what it was drawn from (the run's recording and summary)."""

    fig: Figure
    tr: object  # recording.read.Trajectories
    dist: np.ndarray  # (K+1,) the world's minimum inter-agent distance per step
    err: np.ndarray  # (K+1,) its formation error per step
    summary: dict


def report(run_dir: Path, scenario) -> list[Path]:
    """Write DIR/report/overview.png and DIR/report/metrics.txt; returns the paths."""
    run_dir = Path(run_dir)
    out = run_dir / REPORT_DIR
    out.mkdir(exist_ok=True)
    sc = scenario
    fig, tr, dist, err, summary = overview(run_dir, sc)
    png = out / REPORT_FILES[0]
    fig.savefig(png, dpi=DPI)
    return [png, _metrics_table(out, sc, tr, dist, err, summary)]


def overview(run_dir: Path, scenario) -> Overview:
    """The figure of `report`, laid out at its final size and `DPI`: what is drawn where
    in overview.png is `fig.axes[k].transData` of this figure."""
    run_dir = Path(run_dir)
    sc = scenario
    tr = read_trajectories(run_dir)
    edges = np.array([[sc.index(i), sc.index(j)] for i, j in sc.graph.sensing])
    # The world's own metrics: its formation error uses the offsets as each agent scales them.
    series = read_scalars(run_dir / "recording.rrd", "metrics")
    dist = series["/metrics/min_distance"][1][:, 0]
    err = series["/metrics/formation_error"][1][:, 0]
    summary = read_summary(run_dir)

    # The whole run, and its first moments where the shape forms (if they are short).
    conv = summary.get("convergence_time")
    t_zoom = max(1.0, 3 * conv) if conv else tr.t[-1] / 5
    spans = [(tr.t[-1], f"law {sc.control.law}")]
    if t_zoom < 0.5 * tr.t[-1]:
        spans.append((t_zoom, f"first {t_zoom:.2g} s"))
    n_rows = -(-(1 + len(spans) + bool(sc.all_obstacles) + bool(sc.passages)) // 3)
    fig = Figure(figsize=(14, 4.2 * n_rows), dpi=DPI)
    FigureCanvasAgg(fig)  # files only: Agg draws this figure, whatever the process's backend
    m = tr.s.shape[2]
    ax = fig.add_subplot(n_rows, 3, 1, projection="3d" if m == 3 else None)
    for r, i in enumerate(tr.ids):
        leader = i == sc.leader.id
        xyz = [tr.s[:, r, c] for c in range(m)]
        ax.plot(*xyz, color="tab:red" if leader else "tab:blue", lw=1.6 if leader else 0.9,
                label="leader" if leader else ("followers" if r == (1 if tr.ids[0] == sc.leader.id else 0) else None))
        ax.plot(*[c[:1] for c in xyz], "o", color="0.4", ms=4)
        ax.plot(*[c[-1:] for c in xyz], "s", color="k", ms=4)
    if m == 2:
        for k, now in enumerate(obstacles_at(sc.all_obstacles, 0.0)):
            ob = sc.all_obstacles[k]
            colour = "0.45" if ob.convex else "tab:orange"
            if ob.shape == "polygon":
                ax.fill(now.vertices[:, 0], now.vertices[:, 1], color=colour, alpha=0.6)
            else:
                ax.add_patch(Circle(now.center, ob.radius, color=colour, alpha=0.6))
            if not ob.convex:
                ax.add_patch(Circle(now.enclosing_center, now.enclosing_radius, fill=False, ls="--", color=colour))
            if ob.moving:
                end = obstacles_at([ob], tr.t[-1])[0].center
                ax.annotate("", end, now.center, arrowprops=dict(arrowstyle="->", color=colour))
    final = tr.s[-1]
    for a, b in edges:
        ax.plot(*[[final[a, c], final[b, c]] for c in range(m)], color="0.6", lw=0.6, ls=":")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    if m == 2:
        ax.set_aspect("equal", adjustable="datalim")
    ax.set_title(f"{sc.run.name}: trajectories (o start, \u25a0 end)")
    ax.legend(loc="best", fontsize=8)

    try:
        intervals = json.loads((run_dir / "world.json").read_text()).get("fault_intervals", [])
    except (OSError, ValueError):
        intervals = []

    def mark_faults(axis, t_max):
        """Shade each fault's interval, as the world recorded it."""
        for k, iv in enumerate(intervals):
            end = iv["end"] if iv["end"] is not None else tr.t[-1]
            if iv["start"] <= t_max:
                axis.axvspan(iv["start"], min(end, t_max), color="tab:red", alpha=0.12, lw=0,
                             label="fault" if k == 0 else None)

    for col, (t_max, title) in enumerate(spans, 2):
        ax2 = fig.add_subplot(n_rows, 3, col)
        mark_faults(ax2, t_max)
        keep = tr.t <= t_max
        ax2.plot(tr.t[keep], dist[keep], color="tab:blue", label="minimum inter-agent distance")
        ax2.plot(tr.t[keep], err[keep], "k--", label="formation error")
        ax2.set_xlabel("t [s]")
        ax2.set_ylabel("[m]")
        ax2.set_ylim(bottom=0)
        ax2.set_title(title)
        ax2.legend(loc="upper right", fontsize=8)
    panel = 2 + len(spans)
    if sc.all_obstacles:
        every = max(1, len(tr.t) // 2000)
        t_o = tr.t[::every]
        gaps = obstacle_distance_rows(tr.s[::every], sc.all_obstacles, t_o).min(axis=2)
        ax3 = fig.add_subplot(n_rows, 3, panel)
        panel += 1
        mark_faults(ax3, tr.t[-1])
        for r, i in enumerate(tr.ids):
            ax3.plot(t_o, gaps[:, r], lw=0.9, label=f"agent {i}")
        ax3.axhline(0.0, color="k", lw=0.6)
        ax3.set_xlabel("t [s]")
        ax3.set_ylabel("distance to nearest obstacle [m]")
        ax3.set_title("agent-obstacle distances")
        ax3.legend(fontsize=7)
    if sc.passages:
        sigma = read_scalars(run_dir / "recording.rrd", "metrics/sigma")
        ax4 = fig.add_subplot(n_rows, 3, panel)
        mark_faults(ax4, tr.t[-1])
        for e, (steps, values) in sorted(sigma.items()):
            ax4.plot(steps * sc.run.dt, values[:, 0], lw=0.9, label=e.rsplit("_", 1)[1])
        ax4.set_xlabel("t [s]")
        ax4.set_ylabel("\u03c3")
        ax4.set_title("scaling factor \u03c3 per agent (Algorithm 1)")
        ax4.legend(fontsize=7)
    fig.tight_layout()
    return Overview(fig, tr, dist, err, summary)


def _metrics_table(out: Path, sc, tr, dist: np.ndarray, err: np.ndarray, summary: dict) -> Path:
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
        # Remark 2 is the built-in laws' (eq. 6-7); a plugin law has none
        ("Remark 2 bound [s]", f"{summary['remark2_bound']:.3f}" if summary["remark2_bound"] is not None else "-"),
        ("largest step displacement [m]", f"{summary['max_step_displacement']:.5f}"),
    ]
    if summary.get("collisions") is not None:
        c = summary["collisions"]
        rows.append((f"collisions (< {c['distance']:g} m)", f"{c['pairs']} pair(s)"))
    if summary.get("max_speed") is not None:
        top = summary["max_speed"]
        rows.append(("largest speed [m/s]", f"{top['value']:.3f} (agent {top['agent']}, t = {top['t']:.3f} s)"))
    if summary.get("min_obstacle_distance"):
        mo = summary["min_obstacle_distance"]
        rows.append(("min agent-obstacle distance [m]", f"{mo['value']:.4f} at t = {mo['t']:.3f} s (agent {mo['agent']})"))
    if summary.get("inside_obstacle"):
        rows.append(("steps with an agent inside an obstacle", f"{summary['inside_obstacle']['steps']}"))
    width = max(len(a) for a, _ in rows)
    txt = out / REPORT_FILES[1]
    txt.write_text("".join(f"{a:<{width}}  {b}\n" for a, b in rows))
    return txt
