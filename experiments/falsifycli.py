"""`formation falsify SPEC --out DIR`: search a scenario's fields for the run that breaks
a requirement (an STL formula over the run's signals; by default the safety requirement),
with CMA-ES and, on the same budget, uniform random sampling; each evaluation an in-process
run. Writes DIR/evaluations.csv, DIR/worst/<k>/scenario.toml (runnable with `formation
run`) and conditions.json (which of the paper's conditions the run breaks), DIR/report.png
and DIR/falsify.json (docs/experiments.md, "Falsification"). Needs the falsify extra.

Exit codes: 0 the search ran (violations or not: see falsify.json); 1 `--confirm` found a
swarm whose robustness differs from the in-process one; 2 a bad spec or --out, said in one
line, nothing run; 130 interrupted.
"""

from __future__ import annotations

import argparse
import signal
import sys
from pathlib import Path

from formation_swarm.experiments.falsify import DEFAULT_WORST, falsify
from formation_swarm.experiments.spec import SpecError
from formation_swarm.scenario import ScenarioError


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="formation falsify", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("spec", type=Path, help="falsifier spec (TOML: [falsify], [[axis]])")
    p.add_argument("--out", type=Path, required=True, help="the falsification's folder (made)")
    p.add_argument("--jobs", type=int, metavar="N", help="runs at once (default: one per core)")
    p.add_argument("--worst", type=int, metavar="K", default=DEFAULT_WORST,
                   help=f"how many of the worst runs to write to DIR/worst/ (default {DEFAULT_WORST})")
    p.add_argument("--confirm", action="store_true",
                   help="run the K worst again as distributed swarms (lockstep) and compare their robustness")
    p.add_argument("--realtime", action="store_true", help="with --confirm: the swarms in real time")
    p.add_argument("--fresh", action="store_true", help="--out holds a falsification: replace it")
    return p


def _interrupted(signum, _frame) -> None:
    raise KeyboardInterrupt


def main(argv: list[str] | None = None) -> int:
    a = parser().parse_args(argv)
    for name in ("jobs", "worst"):
        if getattr(a, name) is not None and getattr(a, name) < 1:
            print(f"error: --{name}: expected at least 1", file=sys.stderr)
            return 2
    if a.realtime and not a.confirm:
        print("error: --realtime: only with --confirm (the search runs in-process, in lockstep)", file=sys.stderr)
        return 2
    signal.signal(signal.SIGTERM, _interrupted)
    try:
        record = falsify(a.spec, a.out, jobs=a.jobs, worst=a.worst, confirm=a.confirm,
                         confirm_flags=("--mode", "realtime") if a.realtime else (), fresh=a.fresh)
    except (SpecError, ScenarioError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"\n[falsify] interrupted: what ran is in {a.out}", file=sys.stderr)
        return 130
    print(f"{a.out / 'evaluations.csv'}\n{a.out / 'report.png'}\n{a.out / 'falsify.json'}")
    if a.confirm and not a.realtime and not all(c["agrees"] for c in record.get("confirm", [])):
        print("error: --confirm: a swarm's robustness differs from the in-process one (above)", file=sys.stderr)
        return 1
    return 0
