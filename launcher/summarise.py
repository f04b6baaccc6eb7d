"""summary.json as the launcher builds it when a run has ended: from the world's numbers
(world.json), each agent's (agent_<i>.json), the processes' exits and the launcher's own
reason; and the lines `formation run` prints of it. The schema's status words and its
reader are rundir/summary.py."""

from __future__ import annotations

import json
import signal
import subprocess
import time
from pathlib import Path
from typing import TextIO

from formation_swarm import recording
from formation_swarm.core.disagreement import origins, summarize as agreement_summary
from formation_swarm.rundir.summary import SUMMARY_FILE, Status
from formation_swarm.rundir.verdict import entered_band, stiffness_summary
from formation_swarm.tools.view import view_hint


def merge(run_dir: Path, stream: TextIO) -> dict:
    parts = sorted(p for p in run_dir.glob("*.rrd") if p.name != "recording.rrd")
    out = run_dir / "recording.rrd"
    if not parts:
        return {"ok": False, "error": "no recordings were written"}
    try:
        result = recording.merge(parts, out)
    except (OSError, subprocess.SubprocessError) as exc:
        return {"ok": False, "error": str(exc), "parts": [p.name for p in parts]}
    if result.returncode != 0:
        stream.write(f"warning: rerun rrd merge failed: {result.stderr.strip()[-500:]}\n")
        return {"ok": False, "error": result.stderr.strip()[-2000:], "parts": [p.name for p in parts]}
    return {"ok": True, "parts": [p.name for p in parts]}


def interruption(cause: int | str) -> str:
    """summary.json's `failure` of an interrupted run: a signal to the launcher, or the
    reason a stop request gave (`formation stop`)."""
    if cause == signal.SIGINT:
        return "interrupted by Ctrl-C (SIGINT to the launcher)"
    if isinstance(cause, int):
        return f"interrupted by {signal.Signals(cause).name} to the launcher"
    return f"interrupted by a stop request: {cause}"


def build(sc, run_dir: Path, run_id: str, children: list, t_launch: float,
             interrupted: list[int | str], failure: str | None, merged: dict) -> dict:
    try:
        world = json.loads((run_dir / "world.json").read_text())
    except (OSError, ValueError):
        world = {}
    status = world.get("status", Status.FAILED.value)
    if status not in set(Status):
        status = Status.FAILED.value
    if interrupted:
        status = Status.INTERRUPTED.value
    elif failure:
        status = Status.FAILED.value
    first = world.get("wall_first_step")
    summary = {
        "scenario": sc.run.name,
        "run_id": run_id,
        "status": status,
        # The launcher's own reason first: the world only saw the SIGTERM it was stopped with.
        "failure": interruption(interrupted[0]) if interrupted else failure or world.get("reason"),
        "steps": world.get("steps_done", 0),
        "sim_time": world.get("sim_time", 0.0),
        "wall_time": time.time() - t_launch,
        "startup_seconds": (first - t_launch) if first else None,
        "steps_per_second": world.get("steps_per_second"),
        "mode": world.get("mode"),
        "min_distance": world.get("min_distance"),
        "final_formation_error": world.get("final_formation_error"),
        "convergence_time": world.get("convergence_time"),
        "formation_error_band": world.get("formation_error_band"),
        "remark2_bound": world.get("remark2_bound"),
        "max_step_displacement": world.get("max_step_displacement"),
        "min_obstacle_distance": world.get("min_obstacle_distance"),
        "inside_obstacle": world.get("inside_obstacle"),
        "stiffness": stiffness_summary(sc, world.get("overshoot_band")),
        "unsafe": world.get("unsafe", []),
        "collisions": world.get("collisions"),
        "max_speed": world.get("max_speed"),
        "speed_limit": world.get("speed_limit"),
        "diverged": world.get("diverged"),
        "divergence_limit": world.get("divergence_limit"),
        "bad_messages": world.get("bad_messages", {}),
        "assumptions": world.get("assumptions"),
        "agreed_pairs": pair_origins(world.get("agreed_pairs"), run_dir),
        "recording": "recording.rrd" if merged.get("ok") else None,
        "merge": merged,
        "processes": {
            c.role: {"pid": c.proc.pid, "exit_code": c.returncode, "stopped_by": c.stopped_by, "host": c.host}
            for c in children
        },
    }
    if "realtime" in world:
        summary["realtime"] = world["realtime"]
        stale = 0
        for f in run_dir.glob("agent_*.json"):
            try:
                stale += json.loads(f.read_text()).get("stale_sensing", 0)
            except (OSError, ValueError):
                pass
        summary["realtime"]["stale_sensing"] = stale  # sensing the agents did not act on (too old): each got a stop
    return summary


def _instance_records(run_dir: Path) -> dict[int, list[dict]]:
    """What each agent process wrote of each Algorithm 1 instance, by agent:
    agent_<i>.json, then its restarts' agent_<i>.r<n>.json in order."""
    records: dict[int, list[dict]] = {}
    files = sorted(run_dir.glob("agent_*.json"), key=lambda f: (f.stem.split(".")[0], len(f.stem), f.stem))
    for f in files:
        try:
            i = int(f.stem.split(".")[0].split("_")[1])
            records.setdefault(i, []).extend(json.loads(f.read_text()).get("algorithm1_instances", []))
        except (OSError, ValueError, IndexError):
            continue
    return records


def pair_origins(pairs: list[dict] | None, run_dir: Path) -> list[dict] | None:
    """The world's `agreed_pairs`, each pair no passage implies with its `origin`: the
    agents whose value it was (`core.disagreement.origins`)."""
    if not pairs or all(p["legitimate"] for p in pairs):
        return pairs
    records = _instance_records(run_dir)
    return [p if p["legitimate"] else p | {"origin": origins((p["sigma"], p["theta"]), records)} for p in pairs]


def agreement(sc, run_dir: Path) -> dict | None:
    """Algorithm 1 in this run, one entry per instance (core.disagreement.summarize): from
    the world's intervals of disagreement and what each agent process wrote of each
    instance; None for a scenario without passages (nothing starts an instance)."""
    try:
        whole = json.loads((run_dir / "world.json").read_text())
    except (OSError, ValueError):
        whole = {}
    world = whole.get("agreement")
    if world is None:
        return None
    records: dict[int, list[dict]] = {i: [] for i in sc.ids} | _instance_records(run_dir)
    return agreement_summary(sc.ids, records, world["intervals"], world["bound_steps"], sc.run.dt,
                             whole.get("fault_intervals") or [], world.get("bound_seconds"), sc.agreement.tolerate)


def fault_summary(run_dir: Path, children: list, lost: set[str]) -> dict:
    """The world's fault counters, the agents' lost/delayed messages, and the agents that
    died with no fault to kill them."""
    try:
        out = dict(json.loads((run_dir / "world.json").read_text()).get("faults", {}))
    except (OSError, ValueError):
        out = {}
    links = {"lost": 0, "delayed": 0}
    agent_bad: dict[str, int] = {}
    by_sender: dict[str, dict[str, int]] = {}  # whose messages the agents dropped, by kind
    unsure: dict[str, int] = {}
    discarded: dict[str, int] = {}  # [agreement] tolerate >= 1: values the trimmed max discarded, by sender
    for f in sorted(run_dir.glob("agent_*.json")):
        try:
            data = json.loads(f.read_text())
        except (OSError, ValueError):
            continue
        for k, v in data.get("links", {}).items():
            links[k] = links.get(k, 0) + v
        for k, v in data.get("bad_messages", {}).items():
            agent_bad[k] = agent_bad.get(k, 0) + v
        for sender, kinds in data.get("bad_senders", {}).items():
            mine = by_sender.setdefault(sender, {})
            for k, v in kinds.items():
                mine[k] = mine.get(k, 0) + v
        if data.get("agreement_warnings"):
            unsure[f.stem] = data["agreement_warnings"]
        for j, n in data.get("discarded", {}).items():
            discarded[f"agent-{j}"] = discarded.get(f"agent-{j}", 0) + n
    out["messages"] = links
    out["agreement_warnings"] = unsure  # agent -> Algorithm 1 instances it could not be sure of
    out["agreement_discarded"] = dict(sorted(discarded.items()))
    out["agent_bad_messages"] = agent_bad | ({"by_sender": by_sender} if by_sender else {})
    out["killed_by_fault"] = sorted(c.role for c in children if c.killed_by_fault)
    out["restarted"] = sorted(c.role for c in children if ".r" in c.role)
    out["unexpected_exits"] = {c.role: c.returncode for c in children if c.role in lost}
    return out


def print_summary(s: dict, run_dir: Path, stream: TextIO) -> None:
    w = stream.write
    w(f"{s['scenario']}: {s['status']}" + (f" ({s['failure']})" if s["failure"] else "") + "\n")
    for reason in s.get("degraded", []):
        w(f"  DEGRADED: {reason}\n")
    for agent, reason in ((s.get("faults") or {}).get("law_failures") or {}).items():
        w(f"  law failure: agent {agent}: {reason}\n")
    discarded = (s.get("faults") or {}).get("agreement_discarded")
    if discarded:
        w("  Algorithm 1 discarded values of " + ", ".join(f"{k} ({n})" for k, n in discarded.items())
          + " (the trimmed max: too few others held them)\n")
    w(f"  steps {s['steps']}, simulated {s['sim_time']:.3f} s, wall {s['wall_time']:.1f} s")
    if s["steps_per_second"]:
        w(f", {s['steps_per_second']:,.0f} steps/s")
    w("\n")
    rt = s.get("realtime")
    if rt and rt["commands"]:
        lat, jit = rt["command_latency_ms"], rt["step_jitter_ms"]
        w(f"  real time at {rt['rate_hz']:g} Hz: deadline misses {rt['deadline_misses']} of {rt['commands']} commands "
          f"({100 * rt['deadline_miss_rate']:.2f} %), command latency median {lat['median']:.2f} ms, "
          f"p99 {lat['p99']:.2f} ms; step jitter p99 {jit['p99']:.2f} ms\n")
        wd, ov = rt.get("watchdog"), rt.get("overload")
        if wd is not None:
            w(f"  command watchdog ({rt['command_max_age']:g} s): {wd['stops']} stop(s), {wd['resumes']} resume(s), "
              f"{wd['steps']} agent-step(s) stopped; agents skipped {rt.get('stale_sensing', 0)} stale sensing(s)\n")
        if ov is not None:
            if ov["intervals"]:
                first = ov["intervals"][0]
                w(f"  OVERLOAD: {len(ov['intervals'])} interval(s), the first at t = {first['start']:.3f} s "
                  f"(peak {100 * first['peak_miss_rate']:.0f} % misses); on-overload {ov['on_overload']}")
                if ov["slowdowns"]:
                    settled = ov["settled_miss_rate"]
                    w(f"; slowed down {len(ov['slowdowns'])} time(s) to {ov['slowdown']:.3g} x slower than real time"
                      + (f", {100 * settled:.1f} % misses since" if settled is not None else ""))
                w("\n")
            else:
                w("  overload: none\n")
        if rt.get("real_time_factor"):
            w(f"  simulated time ran at {rt['real_time_factor']:.3g} x the wall clock\n")
    if s["min_distance"]:
        md = s["min_distance"]
        w(f"  minimum inter-agent distance {md['value']:.4f} m at t = {md['t']:.3f} s (agents {md['pair'][0]}, {md['pair'][1]})\n")
    c, top, lim = s.get("collisions"), s.get("max_speed"), s.get("speed_limit") or {}
    if c is not None:
        if c["pairs"]:
            first = c["first"][0]
            w(f"  COLLISIONS: {c['pairs']} pair(s) closer than {c['distance']:g} m; first agents {first['pair'][0]}, "
              f"{first['pair'][1]} at t = {first['t']:.3f} s (closest {first['closest']:.4f} m)\n")
        else:
            w(f"  collisions: none (no pair closer than {c['distance']:g} m)\n")
    band = entered_band(s)
    if band:
        w(f"  warning: {band}\n")
    mo, inside = s.get("min_obstacle_distance"), s.get("inside_obstacle")
    if mo:
        w(f"  minimum agent-obstacle distance {mo['value']:.4f} m at t = {mo['t']:.3f} s "
          f"(agent {mo['agent']}, obstacle {mo['obstacle']})\n")
    if inside and inside["steps"]:
        first = inside["first"]
        w(f"  INSIDE AN OBSTACLE: agent {first['agent']} in obstacle {first['obstacle']} at t = {first['t']:.3f} s; "
          f"an agent inside one at {inside['steps']} step(s)\n")
    if top is not None:
        w(f"  largest speed {top['value']:.3f} m/s (agent {top['agent']}, t = {top['t']:.3f} s)")
        if lim.get("max_speed") is not None:
            w(f"; max_speed {lim['max_speed']:g} m/s clipped {lim['clipped']} agent-step(s)")
        w("\n")
    if s.get("diverged"):
        w(f"  DIVERGED: final formation error above {s['divergence_limit']:.4g} m\n")
    if s["final_formation_error"] is not None:
        conv = s["convergence_time"]
        w(f"  final formation error {s['final_formation_error']:.4f} m, converged "
          + (f"at t = {conv:.3f} s" if conv is not None else "never") + "\n")
    f = s.get("faults") or {}
    if f.get("scheduled") or f.get("live") or f.get("deaths") or f.get("deadline_misses"):
        w(f"  faults: {f.get('scheduled', 0)} scheduled, {f.get('live', 0)} live; agents died {f.get('deaths', 0)}, "
          f"rejoined {f.get('rejoins', 0)}, late {f.get('deadline_misses', 0)}; messages lost "
          f"{f['messages']['lost']}, delayed {f['messages']['delayed']}\n")
    a = s.get("agreement")
    if a is not None:
        worst = a["longest"]
        w(f"  agreement: {len(a['instances'])} instance(s); agents held different (sigma, theta) for "
          f"{a['disagreement_steps']} step(s)"
          + (f", the longest {worst['steps']} from t = {worst['t']:.3f} s (agents {worst['agents']}"
             + (", to the end" if worst["to"] is None else "") + ")" if worst else "")
          + (f", {worst.get('after_faults_seconds', 0.0):.3f} s of it after the faults ended" if worst else "")
          + f"; bound {a['bound_seconds']:.3f} s\n")
    if s["recording"]:
        w(f"  recording: {run_dir / s['recording']}   (view: {view_hint(run_dir)})\n")
    else:
        w(f"  recording: merge failed, per-process files are in {run_dir}\n")
    w(f"  summary:   {run_dir / SUMMARY_FILE}\n")
    stream.flush()
