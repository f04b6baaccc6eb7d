"""`report.png`: the success rate of each point with its 95 % interval, and the minimum
distance of its runs. One axis: both against its values, as lines; two axes: two heat
maps over the grid; none or more: one position per point."""

from __future__ import annotations

import io
import json
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure  # a figure of its own: the caller's backend (a notebook's) is left alone

from formation_swarm.bus.access import write_file
from formation_swarm.experiments.results import SAFE
from formation_swarm.experiments.spec import Spec


def _numeric(values: list) -> bool:
    return all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values)


def _label(v) -> str:
    return json.dumps(v) if isinstance(v, (list, tuple)) else f"{v:g}" if isinstance(v, float) else str(v)


def draw(path: Path, spec: Spec, rows: list[dict], points: list[dict], collision_distance: float | None) -> None:
    title = f"{spec.path.name}: {sum(p['runs'] for p in points)} runs, {len(points)} points"
    axes = [a.field for a in spec.axes]
    if len(axes) == 2 and all(a.uniform is None for a in spec.axes):
        fig = _grid(spec, points)
    else:
        fig = _lines(spec, rows, points, collision_distance)
    fig.suptitle(title)
    fig.tight_layout(rect=(0, 0, 1, 0.96))
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    write_file(path, buf.getvalue())  # the run's writer, as every file of the sweep


def _lines(spec: Spec, rows: list[dict], points: list[dict], collision_distance: float | None):
    fig = Figure(figsize=(7, 7))
    FigureCanvasAgg(fig)  # files only: Agg draws this figure, whatever the process's backend
    top, bottom = fig.subplots(2, 1, sharex=True)
    if len(spec.axes) == 1 and _numeric([p[spec.axes[0].field] for p in points]):
        field = spec.axes[0].field
        x_of = {p["point"]: float(p[field]) for p in points}
        xlabel, ticks = field, None
    else:
        x_of = {p["point"]: float(k) for k, p in enumerate(points)}
        xlabel = "point"
        ticks = ([x_of[p["point"]] for p in points],
                 ["\n".join(f"{a.field}={_label(p[a.field])}" for a in spec.axes) or "all" for p in points])
    order = sorted(points, key=lambda p: x_of[p["point"]])
    x = np.array([x_of[p["point"]] for p in order])
    rate = np.array([p["success_rate"] for p in order])
    err = np.array([[p["success_rate"] - p["success_rate_low"] for p in order],
                    [p["success_rate_high"] - p["success_rate"] for p in order]])
    top.errorbar(x, rate, yerr=err, marker="o", capsize=4, linestyle="-" if len(spec.axes) == 1 else "none")
    top.set_ylim(-0.05, 1.05)
    top.set_ylabel("completed safely (95 % Wilson interval)")
    top.grid(alpha=0.3)
    for p in order:
        md = [r["min_distance"] for r in rows if r["point"] == p["point"] and r["min_distance"] is not None]
        bad = [r["min_distance"] for r in rows if r["point"] == p["point"] and r["min_distance"] is not None
               and r["status"] not in SAFE]
        bottom.scatter([x_of[p["point"]]] * len(md), md, color="tab:blue", alpha=0.5, s=18)
        if bad:
            bottom.scatter([x_of[p["point"]]] * len(bad), bad, color="tab:red", marker="x", s=30)
    med = [p["min_distance_median"] for p in order]
    lows = [p["min_distance_min"] for p in order]
    if any(m is not None for m in med):
        style = "-" if len(spec.axes) == 1 else "none"
        bottom.plot(x, [np.nan if m is None else m for m in med], marker="_", linestyle=style, label="median")
        bottom.plot(x, [np.nan if m is None else m for m in lows], marker="v", linestyle=style, label="min")
    if collision_distance is not None:
        bottom.axhline(collision_distance, color="tab:red", linewidth=0.8, label="collision distance")
    bottom.set_ylabel("minimum inter-agent distance (m)")
    bottom.set_xlabel(xlabel)
    bottom.legend(loc="best", fontsize="small")
    bottom.grid(alpha=0.3)
    if ticks:
        bottom.set_xticks(*ticks, fontsize="small")
    return fig


def _grid(spec: Spec, points: list[dict]):
    a, b = spec.axes
    fig = Figure(figsize=(11, 4.8))
    FigureCanvasAgg(fig)  # files only: Agg draws this figure, whatever the process's backend
    panels = fig.subplots(1, 2)
    for panel, key, label, cmap in ((panels[0], "success_rate", "completed safely", "RdYlGn"),
                                    (panels[1], "min_distance_median", "median minimum distance (m)", "viridis")):
        z = np.full((len(b.values), len(a.values)), np.nan)
        text = {}
        for p in points:
            i, j = b.values.index(p[b.field]), a.values.index(p[a.field])
            v = p[key]
            z[i, j] = np.nan if v is None else v
            text[i, j] = ("–" if v is None else f"{v:.2f}" if key != "success_rate"
                          else f"{v:.2f}\n[{p['success_rate_low']:.2f}, {p['success_rate_high']:.2f}]")
        im = panel.imshow(z, origin="lower", cmap=cmap, aspect="auto",
                          vmin=0 if key == "success_rate" else None, vmax=1 if key == "success_rate" else None)
        for (i, j), s in text.items():
            panel.text(j, i, s, ha="center", va="center", fontsize="small")
        panel.set_xticks(range(len(a.values)), [_label(v) for v in a.values])
        panel.set_yticks(range(len(b.values)), [_label(v) for v in b.values])
        panel.set_xlabel(a.field)
        panel.set_ylabel(b.field)
        panel.set_title(label)
        fig.colorbar(im, ax=panel)
    return fig
