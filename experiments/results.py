"""What a sweep writes from its run folders: `results.csv` (one row per run) and
`points.csv` (one row per point), both rebuilt from what is on disk, so a resumed or a
cluster sweep writes the same tables as one that ran at once on this machine."""

from __future__ import annotations

import csv
import io
import json
import math
from pathlib import Path

import numpy as np

from formation_swarm.bus.access import write_file
from formation_swarm.experiments.spec import PlannedRun, Spec
from formation_swarm.rundir import summary as run_summary
from formation_swarm.rundir.summary import Status

SAFE = tuple(s.value for s in Status if s.safe)  # ran to the end, no collision, no obstacle entered, no divergence
RUN_COLUMNS = ("run", "point", "repeat", "seed")
METRIC_COLUMNS = ("status", "min_distance", "collisions", "min_obstacle_distance", "final_formation_error",
                  "convergence_time", "agreements", "agreement_warnings", "wall_time", "steps_per_second", "failure")
TIMING_COLUMNS = ("wall_time", "steps_per_second")  # differ between machines; every other column does not
POINT_COLUMNS = ("runs", "safe", "degraded", "unsafe", "failed", "success_rate", "success_rate_low",
                 "success_rate_high", "min_distance_min", "min_distance_median")
Z95 = 1.959963984540054  # the normal quantile of a two-sided 95 % interval


def wilson(k: int, n: int, z: float = Z95) -> tuple[float, float]:
    """The Wilson score interval of a success rate k / n."""
    if n == 0:
        return (math.nan, math.nan)
    p = k / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z / (1 + z * z / n) * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    return (max(0.0, centre - half), min(1.0, centre + half))


def agreements(run_dir: Path, summary: dict) -> int:
    """Algorithm 1 instances of a run: those of the summary's `agreement` section when it has
    one (launcher/summarise.py), else the distinct instances the agents' files list."""
    section = summary.get("agreement")
    if isinstance(section, dict) and isinstance(section.get("instances"), list):
        return len(section["instances"])
    seen = set()
    for f in run_dir.glob("agent_*.json"):
        try:
            for inst in json.loads(f.read_text()).get("algorithm1_instances", []):
                seen.add(inst.get("instance"))
        except (OSError, ValueError, AttributeError):
            continue
    return len(seen)


def read_summary(run_dir: Path) -> dict | None:
    try:
        return run_summary.read_summary(run_dir)
    except run_summary.SummaryError:
        return None


def finished(run_dir: Path) -> bool:
    """A run that need not run again: it has a summary, and was not interrupted."""
    s = read_summary(run_dir)
    return s is not None and s["status"] != Status.INTERRUPTED


def _value(v):
    """A summary's extreme as a number: {"value": v, "t": ..., ...} -> v (None stays None)."""
    return v.get("value") if isinstance(v, dict) else v


def row(spec: Spec, run: PlannedRun, run_dir: Path, record: dict | None) -> dict:
    """One run's row; a run without a summary (its `formation run` ended without one) is
    `failed`, with the reason its record in sweep.json gives."""
    out = {"run": run.name, "point": run.point, "repeat": run.repeat, "seed": run.seed}
    out |= {a.field: v for a, v in zip(spec.axes, run.values)}
    s = read_summary(run_dir)
    if s is None:
        why = (record or {}).get("failure") or f"no summary.json (exit code {(record or {}).get('exit_code')})"
        return out | dict.fromkeys(METRIC_COLUMNS) | {"status": Status.FAILED.value, "failure": why}
    warnings = ((s.get("faults") or {}).get("agreement_warnings") or {}).values()
    return out | {
        "status": s["status"],
        "min_distance": _value(s.get("min_distance")),
        "collisions": (s.get("collisions") or {}).get("pairs"),
        "min_obstacle_distance": _value(s.get("min_obstacle_distance")),
        "final_formation_error": s.get("final_formation_error"),
        "convergence_time": s.get("convergence_time"),
        "agreements": agreements(run_dir, s),
        "agreement_warnings": sum(warnings),
        "wall_time": s.get("wall_time"),
        "steps_per_second": s.get("steps_per_second"),
        "failure": s.get("failure"),
    }


def point_rows(spec: Spec, rows: list[dict]) -> list[dict]:
    """One row per point that has finished runs: counts, success rate with its Wilson
    interval, and the minimum distance's min and median over the point's runs."""
    by_point: dict[int, list[dict]] = {}
    for r in rows:
        by_point.setdefault(r["point"], []).append(r)
    out = []
    for p in sorted(by_point):
        rs = by_point[p]
        n, safe = len(rs), sum(r["status"] in SAFE for r in rs)
        low, high = wilson(safe, n)
        md = [r["min_distance"] for r in rs if r["min_distance"] is not None]
        out.append({"point": p} | {a.field: rs[0][a.field] for a in spec.axes} | {
            "runs": n, "safe": safe, "degraded": sum(r["status"] == Status.DEGRADED for r in rs),
            "unsafe": sum(r["status"] == Status.UNSAFE for r in rs),
            "failed": sum(r["status"] not in (*SAFE, Status.UNSAFE) for r in rs),
            "success_rate": safe / n, "success_rate_low": low, "success_rate_high": high,
            "min_distance_min": min(md) if md else None,
            "min_distance_median": float(np.median(md)) if md else None})
    return out


def _cell(v) -> str:
    if v is None:
        return ""
    if isinstance(v, (list, tuple, dict)):
        return json.dumps(v)
    return str(v)  # repr of a float: read back bit for bit


def write_csv(path: Path, rows: list[dict], columns: list[str]) -> None:
    """The table at `path`, through the run's writer (bus.access.write_file)."""
    buf = io.StringIO(newline="")
    w = csv.writer(buf)
    w.writerow(columns)
    for r in rows:
        w.writerow([_cell(r.get(c)) for c in columns])
    write_file(path, buf.getvalue())


def run_columns(spec: Spec) -> list[str]:
    return [*RUN_COLUMNS, *(a.field for a in spec.axes), *METRIC_COLUMNS]


def point_columns(spec: Spec) -> list[str]:
    return ["point", *(a.field for a in spec.axes), *POINT_COLUMNS]


def parse_cell(text: str):
    """A CSV cell back as a value: empty -> None, numbers, JSON lists, else the text."""
    if text == "":
        return None
    for kind in (int, float):
        try:
            return kind(text)
        except ValueError:
            pass
    if text[:1] in "[{":
        try:
            return json.loads(text)
        except ValueError:
            pass
    if text in ("True", "False"):
        return text == "True"
    return text


def read_csv(path: Path) -> list[dict]:
    with open(path, newline="") as f:
        return [{k: parse_cell(v) for k, v in r.items()} for r in csv.DictReader(f)]
