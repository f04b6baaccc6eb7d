"""summary.json's sections as built from what a run wrote into its folder: the world's
numbers (world.json), each agent's (agent_<i>.json), the processes' exits and the reason the
run ended. One builder for every engine that leaves a run folder: the launcher's swarm
(launcher/summarise.py) and the in-process engine of the experiments
(experiments/inprocess.py), so a summary means the same whichever made it."""

from __future__ import annotations

import json
import signal
import subprocess
import time
from pathlib import Path
from typing import TextIO

from formation_swarm import recording
from formation_swarm.core.disagreement import origins, summarize as agreement_summary
from formation_swarm.rundir.summary import Status
from formation_swarm.rundir.verdict import stiffness_summary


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


def agreement(sc, run_dir: Path, records: dict[int, list[dict]] | None = None) -> dict | None:
    """Algorithm 1 in this run, one entry per instance (core.disagreement.summarize): from
    the world's intervals of disagreement and what each agent process wrote of each
    instance (or `records`, agent -> its instance records, from an engine with no agent
    processes); None for a scenario without passages (nothing starts an instance)."""
    try:
        whole = json.loads((run_dir / "world.json").read_text())
    except (OSError, ValueError):
        whole = {}
    world = whole.get("agreement")
    if world is None:
        return None
    if records is None:
        records = _instance_records(run_dir)
    records = {i: [] for i in sc.ids} | records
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
