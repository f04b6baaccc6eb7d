"""`formation`: run a scenario as a distributed swarm, check scenario files, export a run."""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

from scenario import ScenarioError, load
from scenario.modes import RunOptions, add_option_args, at_rate, options_from_args


def _cmd_run(a: argparse.Namespace) -> int:
    from launcher.placement import parse_places
    from launcher.run import launch

    try:
        opts = options_from_args(a)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    sc = at_rate(load(a.scenario), opts.rate)
    try:
        places = parse_places(a.place or [], sc.ids)
        if places and not a.listen:
            raise ValueError("--place: give the router an endpoint the hosts connect to, with --listen ENDPOINT")
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    out = a.out if a.out is not None else Path("runs") / sc.run.name
    return launch(sc, out, opts, listen=a.listen, connect=a.connect or [], places=places)


def _cmd_fault(a: argparse.Namespace) -> int:
    from launcher.fault import inject, table_from_args

    return inject(a.run_dir, table_from_args(a), a.timeout)


def _cmd_check(a: argparse.Namespace) -> int:
    for path in a.scenarios:
        sc = load(path)
        print(f"{path}: ok ({sc.run.name}: {sc.n} agents, {sc.run.steps} steps, law {sc.control.law}, "
              f"L_G = {sc.communication_diameter}" + (f", {len(sc.faults)} fault(s)" if sc.faults else "") + ")")
    return 0


def _cmd_export(a: argparse.Namespace) -> int:
    from launcher.export import export_csv

    rows = export_csv(a.run_dir, a.csv)
    print(f"{a.csv}: {rows} rows from {a.run_dir / 'recording.rrd'}")
    return 0


def _cmd_report(a: argparse.Namespace) -> int:
    from launcher.report import report
    from launcher.run import SCENARIO_FILE

    for path in report(a.run_dir, load(a.scenario or a.run_dir / SCENARIO_FILE)):
        print(path)
    return 0


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="formation", description=__doc__)
    sub = p.add_subparsers(dest="command", required=True)

    r = sub.add_parser("run", help="run a scenario: router, world and one process per agent")
    r.add_argument("scenario", type=Path, help="scenario TOML file")
    r.add_argument("--out", type=Path, help="run folder (default: runs/<scenario name>)")
    r.add_argument("--listen", action="append", metavar="ENDPOINT",
                   help="endpoint of the launcher's zenoh router (default: tcp/127.0.0.1:<free port>)")
    r.add_argument("--connect", action="append", metavar="ENDPOINT",
                   help="another zenoh router to link to, e.g. on another host (repeatable)")
    r.add_argument("--place", action="append", metavar="NAME=ID,ID,...",
                   help="start these agents on the `formation host --name NAME` daemon (repeatable)")
    add_option_args(r, tuple(f.name for f in dataclasses.fields(RunOptions)))
    r.set_defaults(func=_cmd_run)

    from launcher import host

    h = sub.add_parser("host", help="serve `formation run --place` on this machine: a router and its agents")
    host.add_arguments(h)
    h.set_defaults(func=host.main)

    f = sub.add_parser("fault", help="inject a fault into a running swarm (no restart)")
    from launcher.fault import add_arguments

    add_arguments(f)
    f.set_defaults(func=_cmd_fault)

    c = sub.add_parser("check", help="validate scenario files without running them")
    c.add_argument("scenarios", type=Path, nargs="+")
    c.set_defaults(func=_cmd_check)

    e = sub.add_parser("export", help="write a run's trajectories, read back from its recording")
    e.add_argument("run_dir", type=Path)
    e.add_argument("--csv", type=Path, required=True, help="output file: t,agent,x,y[,z] per step")
    e.set_defaults(func=_cmd_export)

    rp = sub.add_parser("report", help="figures and a metrics table from a run's recording")
    rp.add_argument("run_dir", type=Path)
    rp.add_argument("--scenario", type=Path, help="scenario file (default: the run's own, DIR/scenario.toml)")
    rp.set_defaults(func=_cmd_report)
    return p


def main(argv: list[str] | None = None) -> int:
    a = parser().parse_args(argv)
    try:
        return a.func(a)
    except ScenarioError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except FileNotFoundError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
