"""`python -m bench [--sizes N ...] [--skip ...] [--out DIR]`: measure the swarm against
what the bus allows on the same machine, in the same run.

For every size n: the fan-out floor (`bench.rtt`), then `formation run` in lockstep (its
steps/s as a ratio to that floor, start-up, peak memory per process), then in real time at
100 Hz. Also the 2-process round trip, the in-process reference, Algorithm 1's rounds and
the shipped scenarios with obstacles, and `formation sweep` against the same runs started one
after another (bench/sweep.py).
Prints a table and the targets met or missed, and writes it all as JSON (default
`runs/bench/bench.json`). Every process it starts is stopped by its pid, on failure and on
Ctrl-C too. Takes several minutes on a 2-core machine (the 100-agent runs most of it).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import re
import signal
import subprocess
import sys
import threading
import time
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

from bench import engines, rtt, sweep as sweep_bench
from bench.scenarios import write_circle, write_column
from formation_swarm.core.reference import run_reference
from formation_swarm.rundir.summary import Status, read_summary
from formation_swarm.scenario import load

ROOT = Path(__file__).resolve().parents[1]
SIZES = (5, 10, 20, 50, 100)
FLOOR_AGENT = 3  # the 2-process floor's replier: a follower of the 5-agent circle that senses two

# The targets of issue 11 (docs/benchmarks.md).
RATIO_GOAL = 0.7  # lockstep steps/s over the fan-out floor's, same n, same run
STARTUP_GOAL_S = {50: 5.0, 100: 10.0}
PSS_GOAL_MB = 40.0  # per agent process
MISS_GOAL = 0.01  # deadline misses in real time at 100 Hz
MISS_GOAL_N = 50
A1_GOAL = 2.0  # 2-process floor round trips per Algorithm 1 round

# Shipped scenarios with obstacles and passages, run whole in lockstep: no target, a
# record of what sensing and recording obstacles costs (docs/benchmarks.md, items 18-20).
SHIPPED = ("paper-fig5", "paper-fig6", "paper-fig8", "paper-fig9")

PROGRESS = re.compile(r"step \d+/\d+")  # `formation run`'s progress line (stderr): the world is stepping


def machine() -> dict:
    model = "unknown"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    # The cores this run may use (taskset, a container's cpuset), which can be fewer than the machine's.
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    return {"cores": cores, "machine_cores": os.cpu_count(), "cpu": model, "python": platform.python_version(),
            "date": datetime.now(UTC).strftime("%Y-%m-%d %H:%M UTC"),
            "load_average_1min_at_start": os.getloadavg()[0]}


def in_process(path: Path) -> dict:
    sc = load(path)
    t0 = time.perf_counter()
    run_reference(sc)
    wall = time.perf_counter() - t0
    return {"n": sc.n, "steps": sc.run.steps, "steps_per_second": sc.run.steps / wall}


def _proc_kb(pid: int, name: str, field: str) -> int | None:
    """`field` (e.g. "VmHWM:") of /proc/PID/<name> in kB; None if the process is gone."""
    try:
        for line in Path(f"/proc/{pid}/{name}").read_text().splitlines():
            if line.startswith(field):
                return int(line.split()[1])
    except (OSError, ValueError):
        pass
    return None


class Memory(threading.Thread):
    """Peak memory of a run's processes (pids from its run.json), by role.

    RSS: `VmHWM`, the kernel's own peak. PSS: `Pss` of /proc/PID/smaps_rollup, the max over
    polls taken while every process of the run is alive, from `stepping` to the world's last
    step (`numbers`' window). PSS divides each shared page among the processes that map it,
    so it is an agent's share only once all have mapped their libraries and before any has
    begun to exit: in the tens of ms after the last step, with its RSS unchanged, an
    agent's PSS doubles as the others unmap theirs. A PSS read walks the page
    tables (about 1-2 ms for an agent), so PSS polls are spaced to take at most
    `PSS_SHARE` of one core."""

    PERIOD = 0.2
    PSS_SHARE = 0.05

    def __init__(self, run_dir: Path, stepping: threading.Event, launched: float):
        super().__init__(daemon=True)
        self.run_dir, self.stepping, self.done = run_dir, stepping, threading.Event()
        self.launched = launched  # time.time() before the launch: an older run.json is a previous run's
        self.hwm: dict[str, int] = {}
        self.pss_polls: list[tuple[float, dict[str, int]]] = []  # (time.time() once read, kB by role)

    def run(self) -> None:
        pids: dict[str, int] = {}
        next_pss = 0.0
        while not self.done.wait(self.PERIOD):
            if not pids:
                try:
                    info = json.loads((self.run_dir / "run.json").read_text())
                except (OSError, ValueError):
                    continue
                if info.get("launched", 0.0) >= self.launched:
                    pids = info.get("processes", {})
                if not pids:
                    continue
            alive = True
            for role, pid in pids.items():
                kb = _proc_kb(pid, "status", "VmHWM:")  # a zombie has none
                if kb is None:
                    alive = False
                else:
                    self.hwm[role] = max(self.hwm.get(role, 0), kb)
            if alive and self.stepping.is_set() and time.monotonic() >= next_pss:
                t0 = time.monotonic()
                got = {role: _proc_kb(pid, "smaps_rollup", "Pss:") for role, pid in pids.items()}
                if all(kb is not None for kb in got.values()):
                    self.pss_polls.append((time.time(), got))
                next_pss = time.monotonic() + max(1.0, (time.monotonic() - t0) / self.PSS_SHARE)

    def numbers(self, until: float) -> dict:
        """Peaks by role; PSS from the polls read by `until` (the world's last step, time.time())."""
        polls = [got for at, got in self.pss_polls if at <= until]
        pss: dict[str, int] = {}
        for got in polls:
            for role, kb in got.items():
                pss[role] = max(pss.get(role, 0), kb)

        def by_role(peak: dict[str, int]) -> dict:
            agents = [kb / 1024 for role, kb in peak.items() if role.startswith("agent")]
            return {"world": peak["world"] / 1024 if "world" in peak else None,
                    "agent_mean": float(np.mean(agents)) if agents else None,
                    "agent_max": max(agents) if agents else None}
        return {"pss_mb": {**by_role(pss), "polls": len(polls)}, "peak_rss_mb": by_role(self.hwm)}


def _drain(stream, keep: list[str], on_line=None) -> threading.Thread:
    """Read a child's pipe to its end in a thread (a full pipe would block the child)."""
    def run() -> None:
        for line in stream:
            keep.append(line)
            del keep[:-200]
            if on_line is not None:
                on_line(line)
    t = threading.Thread(target=run, daemon=True)
    t.start()
    return t


def swarm(path: Path, run_dir: Path, n: int, *extra: str, memory: bool = True) -> dict:
    """`formation run` as a child; start-up from its launch to the world's first step, and
    (`memory`) peak memory per process. Real-time and Algorithm 1 runs go without: a PSS
    poll of 50 processes is a burst of about 0.1 s of CPU, a missed deadline for each."""
    startup_timeout = 60.0 + 2.0 * n  # n agents import numpy, zenoh and rerun on the machine's cores
    stepping = threading.Event()
    out: list[str] = []
    err: list[str] = []
    t0 = time.time()
    mem = Memory(run_dir, stepping, t0)
    proc = subprocess.Popen([sys.executable, "-m", "formation_swarm", "run", str(path), "--out", str(run_dir),
                             "--startup-timeout", repr(startup_timeout), *extra],
                            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        def on_line(line: str) -> None:
            if PROGRESS.search(line):
                stepping.set()

        readers = [_drain(proc.stdout, out, on_line), _drain(proc.stderr, err, on_line)]
        if memory:
            mem.start()
        proc.wait(startup_timeout + 600.0 + 5.0 * n)
        for r in readers:
            r.join(10.0)
    finally:
        mem.done.set()
        rtt.stop(proc)
        _kill_run(run_dir)
    tail = "".join(err)[-2000:]
    try:
        info = json.loads((run_dir / "run.json").read_text())
        summary = read_summary(run_dir)
        world = json.loads((run_dir / "world.json").read_text())
        if info["launched"] < t0 or summary["run_id"] != info["run_id"]:
            raise ValueError("the folder holds a previous run's")
    except (OSError, ValueError, KeyError) as exc:
        raise RuntimeError(f"{path.name}: no summary of this run ({exc}); exit code {proc.returncode}\n{tail}") from None
    if summary["status"] != Status.COMPLETED:
        raise RuntimeError(f"{path.name}: {summary['status']}: {summary['failure']}\n{tail}")
    summary["startup_from_command"] = world["wall_first_step"] - t0
    summary["memory"] = mem.numbers(world["wall_last_step"]) if memory else None
    return summary


def algorithm1(path: Path, run_dir: Path) -> dict:
    """Wall time per round and per agreement of the run's Algorithm 1 instances, from the
    agents' own clocks (agent_<i>.json): an agreement is the longest any agent took."""
    sc = load(path)
    swarm(path, run_dir, sc.n, memory=False)
    rounds, per_instance = [], {}
    for f in sorted(run_dir.glob("agent_*.json")):
        for inst in json.loads(f.read_text()).get("algorithm1", []):
            rounds += inst["round_seconds"]
            per_instance[inst["instance"]] = max(per_instance.get(inst["instance"], 0.0), inst["seconds"])
    if not per_instance:
        raise RuntimeError(f"{path.name}: no Algorithm 1 instance ran")
    agreements = sorted(per_instance.values())
    return {"rounds": sc.communication_diameter, "instances": len(agreements),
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


def _measure(res: dict, section: str, key, what: str, fn, show) -> None:
    """res[section][key] = fn(), printed by `show`; a failure is recorded and the benchmark
    goes on (Ctrl-C is not caught)."""
    try:
        r = fn()
    except (RuntimeError, OSError, ValueError, subprocess.TimeoutExpired) as exc:
        r = {"error": str(exc)}
        print(f"{what}: FAILED: {str(exc).splitlines()[0] if str(exc) else type(exc).__name__}", flush=True)
    else:
        print(f"{what}: {show(r)}", flush=True)
    if key is None:
        res[section] = r
    else:
        res.setdefault(section, {})[key] = r


def _interrupted(signum, _frame) -> None:
    raise KeyboardInterrupt  # a SIGTERM stops the benchmark as Ctrl-C does: through every `finally`


def main(argv=None) -> int:
    signal.signal(signal.SIGTERM, _interrupted)
    p = argparse.ArgumentParser(prog="python -m bench", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", type=Path, default=ROOT / "runs" / "bench")
    p.add_argument("--sizes", type=int, nargs="+", default=list(SIZES))
    p.add_argument("--duration", type=float, default=2.0, help="simulated seconds of a lockstep run (dt 1 ms)")
    p.add_argument("--rt-duration", type=float, default=5.0, help="simulated seconds of a real-time run at 100 Hz")
    p.add_argument("--floor-rounds", type=int, default=3000, help="fan-out rounds per n after 200 of warm-up")
    p.add_argument("--floor-seconds", type=float, default=10.0, help="stop a fan-out floor after this long")
    p.add_argument("--skip", nargs="*", default=[],
                   choices=["floor", "fanout", "inproc", "lockstep", "realtime", "algorithm1", "shipped", "sweep",
                            "engines", "falsify"])
    p.add_argument("--sweep-jobs", type=int, nargs="*", default=list(sweep_bench.JOBS),
                   help="--jobs values the sweep is measured at, besides its default")
    p.add_argument("--sweep-duration", type=float, default=None,
                   help="simulated seconds of each paper-fig4 run of the sweep benchmark (default: the file's 10 s)")
    a = p.parse_args(argv)
    out = a.out
    out.mkdir(parents=True, exist_ok=True)
    scenarios = out / "scenarios"
    res: dict = {"machine": machine(), "sizes": a.sizes}
    if "floor" not in a.skip:
        _measure(res, "floor", None, "floor: 2-process round trip",
                 lambda: rtt.fanout(write_circle(scenarios, 5, a.duration), out / "floor", [FLOOR_AGENT], 5000, 500,
                                    a.floor_seconds),
                 lambda r: f"{r['median_us']:.0f} µs median, {r['rate_hz']:,.0f} round trips/s")
    if "inproc" not in a.skip:
        _measure(res, "in_process", None, "in-process reference, 5 agents",
                 lambda: in_process(write_circle(scenarios, 5, a.duration)),
                 lambda r: f"{r['steps_per_second']:,.0f} steps/s")
    for n in a.sizes:
        lock_path = write_circle(scenarios, n, a.duration)
        if "fanout" not in a.skip:
            _measure(res, "fanout", n, f"fan-out floor n={n}",
                     lambda lock_path=lock_path, n=n:
                         rtt.fanout(lock_path, out / f"fanout-{n}", None, a.floor_rounds, 200, a.floor_seconds),
                     lambda r: f"{r['rate_hz']:,.0f} steps/s ({r['rounds']} rounds, median {r['median_us']:,.0f} µs)")
        if "lockstep" not in a.skip:
            _measure(res, "lockstep", n, f"lockstep n={n}",
                     lambda lock_path=lock_path, n=n: lockstep_row(lock_path, out / f"lockstep-{n}", n),
                     lambda r: f"{r['steps_per_second']:,.0f} steps/s, {r['agent_steps_per_second']:,.0f} "
                               f"agent-steps/s, start-up {r['startup_seconds']:.1f} s, agent PSS max "
                               f"{_num(r['memory']['pss_mb']['agent_max'], '{:.0f}')} MB")
        if "realtime" not in a.skip:
            _measure(res, "realtime", n, f"real-time n={n} at 100 Hz",
                     lambda n=n: swarm(write_circle(scenarios, n, a.rt_duration, dt=0.01), out / f"realtime-{n}", n,
                                       "--mode", "realtime", "--rate", "100", "--on-overload", "warn",
                                       memory=False)["realtime"],
                     lambda r: f"deadline misses {100 * r['deadline_miss_rate']:.2f} %")
    if "algorithm1" not in a.skip:
        for comm in ("path", "ring"):
            _measure(res, "algorithm1", comm, f"Algorithm 1, {comm} of 10",
                     lambda comm=comm: algorithm1(write_column(scenarios, 10, comm), out / f"a1-{comm}-10"),
                     lambda r: f"{1e3 * r['round_median_s']:.2f} ms per round, "
                               f"{1e3 * r['agreement_median_s']:.1f} ms per agreement")
    if "shipped" not in a.skip:
        for name in SHIPPED:
            _measure(res, "shipped", name, f"{name} in lockstep", lambda name=name: shipped(name, out / name),
                     lambda r: f"{r['steps_per_second']:,.0f} steps/s, sensing resent {r['sensing_resent']}")
    if "sweep" not in a.skip:
        _measure(res, "sweep", None, f"formation sweep of {sweep_bench.RUNS} paper-fig4 runs",
                 lambda: sweep_bench.measure(out / "sweep", a.sweep_duration, tuple(a.sweep_jobs)),
                 lambda r: ", ".join(f"--jobs {v['jobs']}: {v['vs_one_after_another']:.2f}" for v in
                                     r["sweeps"].values()) + " of one after another")
    if "engines" not in a.skip:
        for name in engines.SCENARIOS:
            _measure(res, "engines", name, f"{name}: runs per hour, in-process against swarms",
                     lambda name=name: engines.rate(out / "engines", name),
                     lambda r: f"{r['inprocess']['runs_per_hour']:,.0f} against {r['swarm']['runs_per_hour']:,.0f} "
                               f"runs/h = {r['ratio']:.1f} x")
    if "falsify" not in a.skip:
        _measure(res, "falsify", None, "falsifier: runs to the first violation",
                 lambda: engines.falsifier(out / "falsify"),
                 lambda r: f"median CMA-ES {r['median']['cma']:g}, uniform {r['median']['uniform']:g} runs")
    res["machine"]["load_average_1min_at_end"] = os.getloadavg()[0]
    derive(res)
    (out / "bench.json").write_text(json.dumps(res, indent=2))
    print()
    print(table(res))
    print(f"\nwritten: {out / 'bench.json'}")
    return 0


def shipped(name: str, run_dir: Path) -> dict:
    """A shipped scenario run whole: steps/s, and the sensing the world had to send again
    (a step that waited RESEND_AFTER for a command: a stall, on a quiet machine)."""
    path = ROOT / "scenarios" / f"{name}.toml"
    s = swarm(path, run_dir, load(path).n, memory=False)
    world = json.loads((run_dir / "world.json").read_text())
    return {"steps": s["steps"], "steps_per_second": s["steps_per_second"], "sensing_resent": world["sensing_resent"]}


def lockstep_row(path: Path, run_dir: Path, n: int) -> dict:
    s = swarm(path, run_dir, n)
    return {"steps_per_second": s["steps_per_second"], "agent_steps_per_second": s["steps_per_second"] * n,
            "startup_seconds": s["startup_from_command"], "memory": s["memory"]}


def _ok(r) -> bool:
    return isinstance(r, dict) and "error" not in r


def derive(res: dict) -> None:
    """Ratios to the floors, the largest real-time n within MISS_GOAL, and the targets."""
    fanout, lock, rt = res.get("fanout", {}), res.get("lockstep", {}), res.get("realtime", {})
    fl = res.get("floor")
    for n, r in lock.items():
        if _ok(r) and _ok(fanout.get(n)):
            r["vs_fanout_floor"] = r["steps_per_second"] / fanout[n]["rate_hz"]
    for r in res.get("algorithm1", {}).values():
        if _ok(r) and _ok(fl):
            r["floor_round_trips_per_round"] = r["round_median_s"] * 1e6 / fl["median_us"]
    held = [n for n, r in rt.items() if _ok(r) and r["deadline_miss_rate"] <= MISS_GOAL]
    res["realtime_largest_n_within_goal"] = max(held, default=None)

    targets = []

    def target(name: str, value, met, shown: str) -> None:
        targets.append({"target": name, "value": value, "shown": shown, "met": met})

    for n in res["sizes"]:
        r = lock.get(n)
        if r is not None:
            v = r.get("vs_fanout_floor")
            target(f"lockstep, {n} agents: at least {RATIO_GOAL} of the fan-out floor", v,
                   None if v is None else v >= RATIO_GOAL, "not measured" if v is None else f"{v:.2f}")
    for n, goal in STARTUP_GOAL_S.items():
        if n in lock:
            v = lock[n].get("startup_seconds")
            target(f"start-up, {n} agents: under {goal:g} s", v, None if v is None else v < goal,
                   "failed" if v is None else f"{v:.1f} s")
    pss = [r["memory"]["pss_mb"]["agent_max"] for r in lock.values() if _ok(r)]
    pss = [v for v in pss if v is not None]
    if lock:
        v = max(pss, default=None)
        target(f"peak PSS per agent process under {PSS_GOAL_MB:g} MB (goal; largest over the lockstep runs)", v,
               None if v is None else v < PSS_GOAL_MB, "not measured" if v is None else f"{v:.0f} MB")
    if MISS_GOAL_N in rt:
        r = rt[MISS_GOAL_N]
        v = r["deadline_miss_rate"] if _ok(r) else None
        target(f"real time at 100 Hz, {MISS_GOAL_N} agents: at most {100 * MISS_GOAL:g} % deadline misses", v,
               None if v is None else v <= MISS_GOAL, "failed" if v is None else f"{100 * v:.2f} %")
    if rt:
        v = res["realtime_largest_n_within_goal"]
        target(f"real time at 100 Hz: largest n within {100 * MISS_GOAL:g} % misses (reported)", v, None,
               "none" if v is None else str(v))
    for comm, r in res.get("algorithm1", {}).items():
        v = r.get("floor_round_trips_per_round")
        target(f"Algorithm 1, {comm} of 10: at most {A1_GOAL:g} floor round trips per round", v,
               None if v is None else v <= A1_GOAL, "not measured" if v is None else f"{v:.2f}")
    sw = res.get("sweep")
    if sw is not None:
        v = sw["sweeps"]["default"]["vs_one_after_another"] if _ok(sw) else None
        target(f"formation sweep of {sweep_bench.RUNS} paper-fig4 runs at its default --jobs: at most "
               f"{sweep_bench.RATIO_GOAL:g} x the same runs one after another", v,
               None if v is None else v <= sweep_bench.RATIO_GOAL, "failed" if v is None else f"{v:.2f}")
        v = sw.get("overhead_per_run_s") if _ok(sw) else None
        target(f"the sweep's own overhead per run under {sweep_bench.OVERHEAD_GOAL_S:g} s", v,
               None if v is None else v < sweep_bench.OVERHEAD_GOAL_S,
               "not measured" if v is None else f"{v:.2f} s")
    for name, r in res.get("engines", {}).items():
        v = r.get("ratio") if _ok(r) else None
        target(f"{name}: in-process runs per hour at least {engines.RATE_GOAL:g} x the swarm's", v,
               None if v is None else v >= engines.RATE_GOAL, "failed" if v is None else f"{v:.1f} x")
    fz = res.get("falsify")
    if fz is not None:
        v = fz.get("uniform_over_cma") if _ok(fz) else None
        target("falsifier: uniform sampling's median runs to the first violation over CMA-ES's (reported)", v, None,
               "failed" if v is None else f"{v:.2f} (CMA-ES {fz['median']['cma']:g}, uniform {fz['median']['uniform']:g})")
    target("trajectories bit-identical to the in-process reference", None, None,
           "checked by the test suite, not here")
    res["targets"] = targets


def _num(v, fmt: str) -> str:
    return "–" if v is None else fmt.format(v)


def table(res: dict) -> str:
    mc = res["machine"]
    of = f" of {mc['machine_cores']}" if mc.get("machine_cores", mc["cores"]) != mc["cores"] else ""
    rows = [f"{mc['cores']}{of} cores, {mc['cpu']}, Python {mc['python']}, {mc['date']}; load average "
            f"{mc['load_average_1min_at_start']:.1f} at start, {mc.get('load_average_1min_at_end', float('nan')):.1f} "
            "at end", ""]
    fl = res.get("floor")
    if _ok(fl):
        rows.append(f"2-process floor: round trip median {fl['median_us']:.0f} µs, p99 {fl['p99_us']:.0f} µs "
                    f"({fl['bytes_out']['max']} B out, {fl['bytes_back']} B back); {fl['rate_hz']:,.0f} round trips/s")
    if _ok(res.get("in_process")):
        rows.append(f"in-process reference, 5 agents: {res['in_process']['steps_per_second']:,.0f} steps/s")
    rows += ["", "| n | fan-out floor | lockstep | agent-steps/s | vs floor | start-up | PSS world / agent mean / max "
                 "| peak RSS world / agent max | real time 100 Hz: misses, latency p99 |",
             "|---|---|---|---|---|---|---|---|---|"]
    fanout, lock, rt = res.get("fanout", {}), res.get("lockstep", {}), res.get("realtime", {})
    for n in res["sizes"]:
        f, lk, r = fanout.get(n), lock.get(n), rt.get(n)
        cells = [str(n)]
        cells.append(f"{f['rate_hz']:,.0f} steps/s" if _ok(f) else ("failed" if f else "–"))
        if _ok(lk):
            pss, rss = lk["memory"]["pss_mb"], lk["memory"]["peak_rss_mb"]
            cells += [f"{lk['steps_per_second']:,.0f} steps/s", f"{lk['agent_steps_per_second']:,.0f}",
                      _num(lk.get("vs_fanout_floor"), "{:.2f}"), f"{lk['startup_seconds']:.1f} s",
                      " / ".join(_num(pss[k], "{:.0f}") for k in ("world", "agent_mean", "agent_max")) + " MB",
                      " / ".join(_num(rss[k], "{:.0f}") for k in ("world", "agent_max")) + " MB"]
        else:
            cells += ["failed" if lk else "–"] + ["–"] * 5
        cells.append(f"{100 * r['deadline_miss_rate']:.2f} %, {r['command_latency_ms']['p99']:.1f} ms" if _ok(r)
                     else ("failed" if r else "–"))
        rows.append("| " + " | ".join(cells) + " |")
    for comm, r in res.get("algorithm1", {}).items():
        if _ok(r):
            rows.append(f"Algorithm 1, {comm} of 10 agents (L_G = {r['rounds']}): {r['round_median_s'] * 1e6:,.0f} µs "
                        f"per round (p99 {r['round_p99_s'] * 1e6:,.0f}), {r['agreement_median_s'] * 1e3:.1f} ms per "
                        f"agreement, {_num(r.get('floor_round_trips_per_round'), '{:.2f}')} floor round trips per round")
        else:
            rows.append(f"Algorithm 1, {comm} of 10 agents: failed")
    if res.get("shipped"):
        rows.append("Shipped scenarios in lockstep: " + ", ".join(
            f"{name} {r['steps_per_second']:,.0f} steps/s ({r['sensing_resent']} sensing resent)" if _ok(r)
            else f"{name} failed" for name, r in res["shipped"].items()))
    sw = res.get("sweep")
    if _ok(sw):
        base = sw["one_after_another"]["wall_s"]
        rows.append(f"formation sweep of {sweep_bench.RUNS} paper-fig4 runs ({_num(sw['duration'], '{:g} s')} each; "
                    f"one after another {base:.1f} s): " + ", ".join(
                        f"--jobs {v['jobs']}{' (default)' if k == 'default' else ''} {v['wall_s']:.1f} s = "
                        f"{v['vs_one_after_another']:.2f}" for k, v in sw["sweeps"].items())
                    + f"; overhead {_num(sw['overhead_per_run_s'], '{:.2f}')} s per run (the sweep process's CPU "
                      f"{sw['sweeps']['default']['cpu_per_run_s']:.2f} s per run)")
    elif sw:
        rows.append("formation sweep: failed")
    for name, r in res.get("engines", {}).items():
        if _ok(r):
            rows.append(f"{name}, {r['runs']} runs: in-process (--jobs {r['inprocess']['jobs']}) "
                        f"{r['inprocess']['wall_s']:.1f} s = {r['inprocess']['runs_per_hour']:,.0f} runs/h, swarms "
                        f"(--jobs {r['swarm']['jobs']}) {r['swarm']['wall_s']:.1f} s = "
                        f"{r['swarm']['runs_per_hour']:,.0f} runs/h: {r['ratio']:.1f} x")
    fz = res.get("falsify")
    if _ok(fz):
        rows.append(f"falsifier, Fig. 3 law (6), agent 2's start within ±0.5 m, budget {fz['budget']} per method: runs "
                    f"to the first violation CMA-ES {fz['first_violation']['cma']}, uniform "
                    f"{fz['first_violation']['uniform']} (seeds {fz['seeds']}); medians {fz['median']['cma']:g} and "
                    f"{fz['median']['uniform']:g}")
    rows += ["", "| target | this run | met |", "|---|---|---|"]
    for t in res.get("targets", []):
        rows.append(f"| {t['target']} | {t['shown']} | {'–' if t['met'] is None else ('yes' if t['met'] else 'no')} |")
    return "\n".join(rows)


if __name__ == "__main__":
    sys.exit(main())
