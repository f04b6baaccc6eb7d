"""`python -m bench [--quick] [--out DIR]`: measure the swarm against the bus's floor.

Prints a table and writes it as JSON (default `runs/bench/bench.json`). Every process it
starts is stopped by its pid. Takes a few minutes on a 2-core machine.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import signal
import subprocess
import sys
import threading
import time
import uuid
from datetime import datetime, timezone
from pathlib import Path

import numpy as np
import zenoh

from bench.scenarios import write_circle, write_column
from bus.session import free_tcp_endpoint, router_config
from scenario import load
from core.reference import run_reference

ROOT = Path(__file__).resolve().parents[1]
SIZES = (5, 10, 20, 50)


def machine() -> dict:
    model = "unknown"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {"cores": os.cpu_count(), "cpu": model, "python": platform.python_version(),
            "date": datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M UTC"),
            "load_average_1min_at_start": os.getloadavg()[0]}


def _stop(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def floor(count: int) -> dict:
    """Round trip between two processes through a router hosted by this process, as the
    launcher hosts it."""
    endpoint = free_tcp_endpoint()
    run = uuid.uuid4().hex
    with zenoh.open(router_config([endpoint])):
        cmd = [sys.executable, "-m", "bench.rtt"]
        pong = subprocess.Popen([*cmd, "pong", "--connect", endpoint, "--run", run], cwd=ROOT)
        try:
            out = subprocess.run([*cmd, "ping", "--connect", endpoint, "--run", run, "--count", str(count)],
                                 cwd=ROOT, capture_output=True, text=True, timeout=300)
        finally:
            _stop(pong)
    res = json.loads(out.stdout.strip().splitlines()[-1])
    res["rate_hz"] = 1e6 / res["median_us"]
    return res


def in_process(path: Path) -> dict:
    sc = load(path)
    t0 = time.perf_counter()
    run_reference(sc)
    wall = time.perf_counter() - t0
    return {"n": sc.n, "steps": sc.run.steps, "steps_per_second": sc.run.steps / wall}


class Memory(threading.Thread):
    """Polls VmHWM (peak resident set) and the peak PSS (proportional set: each shared page
    divided among the processes that map it) of a run's processes, found in its run.json."""

    def __init__(self, run_dir: Path):
        super().__init__(daemon=True)
        self.run_dir, self.peak, self.peak_pss, self.done = run_dir, {}, {}, threading.Event()

    def run(self) -> None:
        while not self.done.wait(0.2):
            try:
                pids = json.loads((self.run_dir / "run.json").read_text())["processes"]
            except (OSError, ValueError, KeyError):
                continue
            for role, pid in pids.items():
                try:
                    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
                        if line.startswith("VmHWM:"):
                            kb = int(line.split()[1])
                            self.peak[role] = max(self.peak.get(role, 0), kb)
                    for line in Path(f"/proc/{pid}/smaps_rollup").read_text().splitlines():
                        if line.startswith("Pss:"):
                            kb = int(line.split()[1])
                            self.peak_pss[role] = max(self.peak_pss.get(role, 0), kb)
                except (OSError, ValueError):
                    pass


def swarm(path: Path, run_dir: Path, *extra: str, timeout: float = 600.0) -> dict:
    """`formation run` as a child; start-up from its launch to the world's first step."""
    mem = Memory(run_dir)
    t0 = time.time()
    proc = subprocess.Popen([sys.executable, "-m", "launcher", "run", str(path), "--out", str(run_dir), *extra],
                            cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    mem.start()
    try:
        _, err = proc.communicate(timeout=timeout)
    finally:
        mem.done.set()
        _stop(proc)
        _kill_run(run_dir)
    summary = json.loads((run_dir / "summary.json").read_text())
    world = json.loads((run_dir / "world.json").read_text())
    if summary["status"] != "completed":
        raise RuntimeError(f"{path.name}: {summary['status']}: {summary['failure']}\n{err[-2000:]}")
    summary["startup_from_command"] = world["wall_first_step"] - t0
    for key, peak in (("peak_rss_mb", mem.peak), ("peak_pss_mb", mem.peak_pss)):
        agents = [kb for role, kb in peak.items() if role.startswith("agent")]
        summary[key] = {"world": peak.get("world", 0) / 1024, "agent_max": max(agents, default=0) / 1024,
                        "agent_mean": (sum(agents) / len(agents) / 1024) if agents else 0}
    return summary


def algorithm1(path: Path, run_dir: Path) -> dict:
    """Wall time per round and per agreement of the run's Algorithm 1 instances, from the
    agents' own clocks (agent_<i>.json): an agreement is the longest any agent took."""
    swarm(path, run_dir)
    rounds, per_instance = [], {}
    for f in sorted(run_dir.glob("agent_*.json")):
        for inst in json.loads(f.read_text()).get("algorithm1", []):
            rounds += inst["round_seconds"]
            per_instance[inst["instance"]] = max(per_instance.get(inst["instance"], 0.0), inst["seconds"])
    if not per_instance:
        raise RuntimeError(f"{path.name}: no Algorithm 1 instance ran")
    agreements = sorted(per_instance.values())
    return {"rounds": load(path).communication_diameter, "instances": len(agreements),
            "round_median_s": float(np.median(rounds)), "round_p99_s": float(np.percentile(rounds, 99)),
            "agreement_median_s": float(np.median(agreements))}


def _kill_run(run_dir: Path) -> None:
    """SIGKILL whatever of the run is left, by pid, checked against the run id."""
    try:
        info = json.loads((run_dir / "run.json").read_text())
    except (OSError, ValueError):
        return
    for pid in info.get("processes", {}).values():
        try:
            if info["run_id"].encode() in Path(f"/proc/{pid}/cmdline").read_bytes():
                os.kill(pid, signal.SIGKILL)
        except (OSError, ProcessLookupError):
            pass


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m bench", description=__doc__)
    p.add_argument("--out", type=Path, default=ROOT / "runs" / "bench")
    p.add_argument("--sizes", type=int, nargs="+", default=list(SIZES))
    p.add_argument("--duration", type=float, default=2.0, help="simulated seconds of a lockstep run (dt 1 ms)")
    p.add_argument("--rt-duration", type=float, default=5.0, help="simulated seconds of a real-time run at 100 Hz")
    p.add_argument("--skip", nargs="*", default=[], choices=["floor", "inproc", "lockstep", "realtime", "algorithm1"])
    a = p.parse_args(argv)
    out = a.out
    out.mkdir(parents=True, exist_ok=True)
    res: dict = {"machine": machine(), "sizes": a.sizes}
    if "floor" not in a.skip:
        res["floor"] = floor(5000)
        print(f"floor: {res['floor']['median_us']:.0f} µs round trip -> {res['floor']['rate_hz']:.0f} steps/s", flush=True)
    if "inproc" not in a.skip:
        res["in_process"] = in_process(write_circle(out / "scenarios", 5, a.duration))
        print(f"in-process, 5 agents: {res['in_process']['steps_per_second']:.0f} steps/s", flush=True)
    res["lockstep"], res["realtime"] = {}, {}
    for n in a.sizes:
        if "lockstep" not in a.skip:
            s = swarm(write_circle(out / "scenarios", n, a.duration), out / f"lockstep-{n}")
            res["lockstep"][n] = {"steps_per_second": s["steps_per_second"],
                                  "agent_steps_per_second": s["steps_per_second"] * n,
                                  "startup_seconds": s["startup_from_command"], "peak_rss_mb": s["peak_rss_mb"],
                                  "peak_pss_mb": s["peak_pss_mb"]}
            print(f"lockstep n={n}: {s['steps_per_second']:.0f} steps/s, {s['steps_per_second'] * n:.0f} agent-steps/s, "
                  f"start-up {s['startup_from_command']:.1f} s, agent PSS {s['peak_pss_mb']['agent_mean']:.0f} MB",
                  flush=True)
        if "realtime" not in a.skip:
            s = swarm(write_circle(out / "scenarios", n, a.rt_duration, dt=0.01), out / f"realtime-{n}",
                      "--mode", "realtime", "--rate", "100", "--on-overload", "warn")  # measure, do not slow down
            res["realtime"][n] = s["realtime"]
            print(f"real-time n={n} at 100 Hz: deadline misses {100 * s['realtime']['deadline_miss_rate']:.2f} %",
                  flush=True)
    if "algorithm1" not in a.skip:
        res["algorithm1"] = {}
        for comm in ("path", "ring"):
            r = res["algorithm1"][comm] = algorithm1(write_column(out / "scenarios", 10, comm), out / f"a1-{comm}-10")
            print(f"Algorithm 1, {comm} of 10 (L_G = {r['rounds']}): {1e3 * r['round_median_s']:.2f} ms per round, "
                  f"{1e3 * r['agreement_median_s']:.1f} ms per agreement", flush=True)
    res["machine"]["load_average_1min_at_end"] = os.getloadavg()[0]
    (out / "bench.json").write_text(json.dumps(res, indent=2))
    print()
    print(table(res))
    print(f"\nwritten: {out / 'bench.json'}")
    return 0


def table(res: dict) -> str:
    fl = res.get("floor")
    rate = fl["rate_hz"] if fl else None
    mc = res["machine"]
    rows = [f"{mc['cores']} cores, {mc['cpu']}, Python {mc['python']}, {mc['date']}; load average "
            f"{mc['load_average_1min_at_start']:.1f} at start, {mc.get('load_average_1min_at_end', float('nan')):.1f} at end",
            "", "| measure | value | vs floor |", "|---|---|---|"]
    if fl:
        rows.append(f"| floor: zenoh round trip (median / p99) | {fl['median_us']:.0f} / {fl['p99_us']:.0f} µs "
                    f"({fl['bytes_out']} B out, {fl['bytes_back']} B back) | 1 |")
        rows.append(f"| floor rate (one round trip per step) | {rate:,.0f} steps/s | 1 |")
    if "in_process" in res:
        ip = res["in_process"]["steps_per_second"]
        rows.append(f"| in-process reference, 5 agents | {ip:,.0f} steps/s | "
                    + (f"{ip / rate:.2f} |" if rate else "– |"))
    for n, r in res.get("lockstep", {}).items():
        sps = r["steps_per_second"]
        rows.append(f"| lockstep, {n} agents | {sps:,.0f} steps/s, {r['agent_steps_per_second']:,.0f} agent-steps/s | "
                    + (f"{sps / rate:.2f} |" if rate else "– |"))
    for n, r in res.get("lockstep", {}).items():
        m, pss = r["peak_rss_mb"], r.get("peak_pss_mb")
        rows.append(f"| start-up, {n} agents | {r['startup_seconds']:.1f} s; peak RSS world {m['world']:.0f} MB, "
                    f"agent {m['agent_mean']:.0f} MB (max {m['agent_max']:.0f})"
                    + (f"; peak PSS world {pss['world']:.0f} MB, agent {pss['agent_mean']:.0f} MB "
                       f"(max {pss['agent_max']:.0f})" if pss else "") + " | – |")
    for n, r in res.get("realtime", {}).items():
        rows.append(f"| real-time 100 Hz, {n} agents | misses {100 * r['deadline_miss_rate']:.2f} %; latency median "
                    f"{r['command_latency_ms']['median']:.2f} ms, p99 {r['command_latency_ms']['p99']:.2f} ms; "
                    f"jitter p99 {r['step_jitter_ms']['p99']:.2f} ms | – |")
    for comm, r in res.get("algorithm1", {}).items():
        per_round = r["round_median_s"] * 1e6
        rows.append(f"| Algorithm 1, {comm} of 10 agents (L_G = {r['rounds']}) | {per_round:,.0f} µs per round "
                    f"(p99 {r['round_p99_s'] * 1e6:,.0f}), {r['agreement_median_s'] * 1e3:.1f} ms per agreement | "
                    + (f"{per_round / fl['median_us']:.2f} round trips per round |" if fl else "– |"))
    return "\n".join(rows)


if __name__ == "__main__":
    sys.exit(main())
