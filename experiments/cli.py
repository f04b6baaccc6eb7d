"""`formation sweep SPEC --out DIR`: run every point of a sweep spec (docs/experiments.md),
resumably, here (`--jobs N` swarms at once) or on a Dask cluster (`--cluster ADDRESS`), and
write DIR/results.csv (a row per run), DIR/points.csv (a row per point), DIR/report.png and
DIR/sweep.json.

Running it again with the same spec and --out keeps the finished runs and runs only the
missing or unfinished ones. Exit codes: 0 every run ended (safe or not: see the tables);
1 the cluster cannot run it (no scheduler, or no worker within a minute), or `--verify`
found a swarm whose trajectory differs; 2 a bad spec, --out or --cluster, said in one
line, nothing run; 130 interrupted (Ctrl-C, SIGTERM: the runs in flight are stopped, the
finished ones kept).
"""

from __future__ import annotations

import argparse
import signal
import sys
from pathlib import Path

from formation_swarm.experiments.cluster import ClusterError, check_address
from formation_swarm.experiments.spec import SpecError
from formation_swarm.experiments.sweeping import DEFAULT_JOBS, execute, open_sweep
from formation_swarm.scenario import ScenarioError


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="formation sweep", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("spec", type=Path, help="sweep spec (TOML: [sweep], [[axis]], [jitter])")
    p.add_argument("--out", type=Path, required=True, help="the sweep's folder (made, or resumed)")
    p.add_argument("--jobs", type=int, metavar="N",
                   help=f"swarms run at once on this machine (default {DEFAULT_JOBS}, measured on 2 cores: "
                        f"docs/experiments.md)")
    p.add_argument("--cluster", metavar="ADDRESS",
                   help="run each run as a task on this Dask scheduler, tls://sched:8786 with --keys (the dask "
                        "extra; docs/experiments.md)")
    p.add_argument("--keys", type=Path, metavar="FILE",
                   help="this machine's key bundle (formation keys) for a tls:// --cluster: mutual TLS")
    p.add_argument("--insecure", action="store_true",
                   help="allow a plain tcp:// --cluster (anyone who reaches the scheduler runs code on its workers)")
    p.add_argument("--engine", choices=("swarm", "inprocess"), default="swarm",
                   help="swarm (default): each run a `formation run`; inprocess: each run by the in-process "
                        "reference, the same pure step, --jobs processes at once (default: one per core)")
    p.add_argument("--verify", type=int, metavar="K", default=0,
                   help="--engine inprocess: run K of the runs (by seed) also as swarms; exit 1 if a "
                        "trajectory differs by more than 1e-9 m")
    p.add_argument("--fresh", action="store_true",
                   help="--out holds a sweep of another spec: delete its runs and tables and start again")
    return p


def _interrupted(signum, _frame) -> None:
    raise KeyboardInterrupt  # SIGTERM stops the sweep as Ctrl-C does


def main(argv: list[str] | None = None) -> int:
    a = parser().parse_args(argv)
    if a.jobs is not None and a.jobs < 1:
        print("error: --jobs: expected at least 1", file=sys.stderr)
        return 2
    if a.verify and (a.verify < 0 or a.engine != "inprocess"):
        print("error: --verify: expected K >= 1 with --engine inprocess", file=sys.stderr)
        return 2
    security = None
    if a.cluster:  # before anything is made or sent
        try:
            security, warning = check_address(a.cluster, a.keys, a.insecure)
        except (ValueError, OSError) as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 2
        if warning:
            sys.stderr.write(warning)
    signal.signal(signal.SIGTERM, _interrupted)
    try:
        sw = open_sweep(a.spec, a.out, fresh=a.fresh)
        execute(sw, jobs=a.jobs, cluster=a.cluster, security=security, engine=a.engine)
        if a.verify:
            from formation_swarm.experiments.inprocess import verify

            if not all(v["ok"] for v in verify(sw, a.verify, sys.stderr)):
                print("error: --verify: a swarm's trajectory differs from the in-process one (above)",
                      file=sys.stderr)
                return 1
    except (SpecError, ScenarioError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except ClusterError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"\n[sweep] interrupted: the finished runs are kept in {a.out}; run the same command to go on",
              file=sys.stderr)
        return 130
    print(f"{a.out / 'results.csv'}\n{a.out / 'points.csv'}\n{a.out / 'report.png'}")
    return 0
