"""`formation`: run a scenario as a distributed swarm, check scenario files, export a run."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from launcher.scenario import ScenarioError, load


def _cmd_run(a: argparse.Namespace) -> int:
    from launcher.run import launch

    from launcher.modes import at_rate, check_mode

    try:
        check_mode(a.mode, a.rate)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    sc = at_rate(load(a.scenario), a.rate)
    out = a.out if a.out is not None else Path("runs") / sc.run.name
    return launch(sc, a.scenario, out, listen=a.listen, connect=a.connect or [],
                  startup_timeout=a.startup_timeout, command_timeout=a.command_timeout,
                  step_deadline=a.step_deadline, mode=a.mode, rate=a.rate)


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
    import json

    from launcher.report import report

    info = json.loads((a.run_dir / "run.json").read_text()) if (a.run_dir / "run.json").exists() else {}
    scenario = a.scenario or info.get("scenario_path")
    if scenario is None:
        raise FileNotFoundError(f"{a.run_dir}/run.json: no scenario recorded; pass --scenario")
    for path in report(a.run_dir, load(scenario)):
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
    r.add_argument("--startup-timeout", type=float, default=60.0, metavar="S",
                   help="seconds for every process to come up (default 60)")
    r.add_argument("--command-timeout", type=float, default=10.0, metavar="S",
                   help="seconds with no agent answering at all before the world fails the run (default 10)")
    r.add_argument("--step-deadline", type=float, default=2.0, metavar="S",
                   help="seconds the world waits for an agent's command of a step; a late agent "
                        "stops in place until it answers again (default 2)")
    r.add_argument("--mode", choices=["lockstep", "realtime"], default="lockstep",
                   help="lockstep (default): the world waits for every command; realtime: it steps on the wall clock")
    r.add_argument("--rate", type=float, metavar="HZ",
                   help="realtime only: steps per second of wall time; dt becomes 1/HZ (default: 1/dt)")
    r.set_defaults(func=_cmd_run)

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
    rp.add_argument("--scenario", type=Path, help="scenario file (default: the one the run used)")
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
