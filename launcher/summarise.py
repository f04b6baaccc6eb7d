"""summary.json as the launcher builds it when a run has ended, and the lines `formation
run` prints of it. The sections are built by rundir/assemble.py (shared with the in-process
engine of the experiments); the schema's status words and its reader are rundir/summary.py."""

from __future__ import annotations

from pathlib import Path
from typing import TextIO

from formation_swarm.rundir.assemble import agreement, build, fault_summary, interruption, merge
from formation_swarm.rundir.summary import SUMMARY_FILE
from formation_swarm.rundir.verdict import entered_band
from formation_swarm.tools.view import view_hint

__all__ = ["agreement", "build", "fault_summary", "interruption", "merge", "print_summary"]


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
