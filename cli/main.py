"""`formation`: run a scenario as a distributed swarm, watch, stop and inspect a run,
check scenario files, export a run; `formation sweep` runs many (the experiments package,
`python -m formation_swarm.experiments`, started in this process's place).
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
from pathlib import Path

from formation_swarm.rundir.folder import UserError, read_run
from formation_swarm.scenario.fields import ScenarioError
from formation_swarm.scenario.modes import LOG_LEVELS, RunOptions, add_option_args, at_rate, options_from_args


def log_level(verbose: int, quiet: int) -> str:
    """INFO by default; each -v one step towards DEBUG, each -q one towards ERROR."""
    k = LOG_LEVELS.index(RunOptions().log_level) - verbose + quiet
    return LOG_LEVELS[min(max(k, 0), len(LOG_LEVELS) - 1)]


def warnings(sc) -> list[str]:
    """What a user should know about a scenario that is valid but may not run as meant."""
    from formation_swarm.rundir.verdict import stiffness_warning

    thin = sc.thinly_connected
    tolerance = (f"[agreement] tolerate = {sc.agreement.tolerate}: agent(s) {thin} have fewer than "
                 f"{sc.agreement.tolerate + 1} communication neighbours; they take a passage's (sigma, theta) "
                 "only once they sense the passage themselves") if thin else None
    return [w for w in (stiffness_warning(sc), tolerance) if w]


def _warn(sc) -> None:
    for line in warnings(sc):
        print(f"warning: {sc.source}: {line}", file=sys.stderr)


def _cmd_run(a: argparse.Namespace) -> int:
    from formation_swarm.hosts.forkserver import ForkServer

    # First: the children's imports (numpy, zenoh, rerun: about a second) run beside this
    # process's own and its checks. `launch` closes it; so does a mistake found before.
    spawner = ForkServer()
    try:
        return _run(a, spawner)
    finally:
        spawner.close()


def _run(a: argparse.Namespace, spawner) -> int:
    from formation_swarm.bus.session import check_endpoint
    from formation_swarm.hosts.placement import parse_places
    from formation_swarm.launcher.live import DEFAULT_BIND, LiveView
    from formation_swarm.launcher.run import LaunchOptions, launch
    from formation_swarm.scenario import load

    try:
        opts = dataclasses.replace(options_from_args(a), log_level=log_level(a.verbose, a.quiet))
        for e in a.listen or []:
            check_endpoint(e, "--listen")
        for e in a.connect or []:
            check_endpoint(e, "--connect")
    except ValueError as exc:  # a bad flag: the user's mistake
        raise UserError(str(exc)) from None
    from formation_swarm.bus.tls import link_keys

    try:
        _, warning = link_keys([*(a.listen or []), *(a.connect or [])], a.keys, a.insecure)
    except (ValueError, OSError) as exc:  # InsecureEndpoint is a ValueError
        raise UserError(str(exc)) from None
    if warning:
        sys.stderr.write(warning)
    sc = load(a.scenario)
    if a.sets:
        from formation_swarm.scenario.paths import parse_assignment, with_fields

        try:
            assignments = [parse_assignment(x) for x in a.sets]
        except ValueError as exc:
            raise UserError(f"--set: {exc}") from None
        sc = with_fields(sc, assignments)  # ScenarioError (exit 2) naming the field
    sc = at_rate(sc, opts.rate)  # the stiffness check: in the summary, printed if the run met it
    if sc.world.kind == "ros2" and opts.mode != "realtime":  # robots cannot wait for a lockstep
        raise UserError(f"{a.scenario}: [world] kind = \"ros2\" runs in real time only: add --mode realtime")
    try:
        places = parse_places(a.place or [], sc.ids)
        if places and not a.listen:
            raise ValueError("--place: give the router an endpoint the hosts connect to, with --listen ENDPOINT")
    except ValueError as exc:
        raise UserError(str(exc)) from None
    out = a.out if a.out is not None else Path("runs") / sc.run.name
    if a.ros2:
        _need_rclpy("the ROS 2 bridge")
    if sc.world.kind == "ros2":  # before any process starts, not as a world that exits 2
        _need_rclpy(f"{a.scenario}: [world] kind = \"ros2\"")
    if a.serve_open and a.serve is None:
        raise UserError("--serve-open: only with --serve ADDR:PORT")
    live = None
    if a.view or a.serve is not None:
        bind, port = a.serve if a.serve is not None else (DEFAULT_BIND, None)
        live = LiveView(view=a.view, serve=port, bind=bind, open=a.serve_open)
        live.check()  # an open stream nobody asked for: refused before the run folder is made
    options = LaunchOptions(run=opts, listen=tuple(a.listen or ()), connect=tuple(a.connect or ()), live=live,
                            tls_keys=a.keys, places=places, ros2=a.ros2)
    return launch(sc, out, options, spawner=spawner)


def _need_rclpy(what: str) -> None:
    import importlib.util

    if importlib.util.find_spec("rclpy") is None:
        raise UserError(f"{what} needs the ros2 extra: pip install -e '.[ros2]' (docs/ros2.md)")


def _cmd_keys(a: argparse.Namespace) -> int:
    from formation_swarm.security.authority import main as keys_main

    return keys_main(a)


def _cmd_fault(a: argparse.Namespace) -> int:
    from formation_swarm.cli.inject import inject, table_from_args

    return inject(a.run_dir, table_from_args(a), a.timeout)


def _cmd_stop(a: argparse.Namespace) -> int:
    from formation_swarm.cli.running import stop

    return stop(a.run_dir, a.timeout)


def _cmd_view(a: argparse.Namespace) -> int:
    from formation_swarm.tools.view import screenshot, view

    if a.screenshot is not None:
        if a.viewer_args:
            raise UserError("view --screenshot takes no viewer arguments")
        print(screenshot(a.run_dir, a.screenshot, a.time))
        return 0
    if a.time is not None:
        raise UserError("view --time: only with --screenshot FILE")
    return view(a.run_dir, a.viewer_args)


def _cmd_status(a: argparse.Namespace) -> int:
    from formation_swarm.cli.running import status

    return status(a.run_dir)


def _cmd_check(a: argparse.Namespace) -> int:
    """Every file is checked and reported; exit 2 if any is bad."""
    from formation_swarm.scenario import load

    bad = 0
    for path in a.scenarios:
        try:
            sc = load(path)
        except ScenarioError as exc:
            print(f"error: {exc}", file=sys.stderr)
            bad += 1
            continue
        print(f"{path}: ok ({sc.run.name}: {sc.n} agents, {sc.run.steps} steps, law {sc.control.law}, "
              f"L_G = {sc.communication_diameter}" + (f", {len(sc.faults)} fault(s)" if sc.faults else "") + ")")
        for what in sc.unchecked:
            print(f"  not checked: {what}")
        for what in sc.checked_while_running:
            print(f"  checked while running: {what}")
        _warn(sc)
    if bad and len(a.scenarios) > 1:
        print(f"{bad} of {len(a.scenarios)} scenario files are bad", file=sys.stderr)
    return 2 if bad else 0


def _cmd_laws(a: argparse.Namespace) -> int:
    from formation_swarm.cli import lawcheck as laws

    if a.laws_command == "check":
        return laws.run_check(a.name, a.scenario, sys.stdout)
    return laws.print_listing(sys.stdout)


def _cmd_export(a: argparse.Namespace) -> int:
    from formation_swarm.tools.export import export_csv, export_mcap

    read_run(a.run_dir)  # UserError: not a run folder
    if a.csv is not None:
        rows = export_csv(a.run_dir, a.csv)
        print(f"{a.csv}: {rows} rows from {a.run_dir / 'recording.rrd'}")
    if a.mcap is not None:
        counts = export_mcap(a.run_dir, a.mcap)
        print(f"{a.mcap}: {sum(counts.values())} ROS 2 messages on {len(counts)} topics from {a.run_dir / 'recording.rrd'}")
    return 0


def _cmd_bridge(a: argparse.Namespace) -> int:
    """Become `python -P -m bridge ros2 …` (exec: the same pid, Ctrl-C reaches it) with the
    run's bridge credential, after checking the run is running and the extra is there."""
    import os

    from formation_swarm.rundir.folder import SCENARIO_FILE, require_running
    from formation_swarm.security.runaccess import bridge_args

    info = read_run(a.run_dir)  # UserError: not a run folder
    require_running(info)
    _need_rclpy("the ROS 2 bridge")
    args = [sys.executable, "-P", "-m", "formation_swarm.bridge", a.kind, "--scenario", str(info.run_dir / SCENARIO_FILE),
            "--run-id", info.run_id, "--log-level", log_level(a.verbose, a.quiet)]
    for endpoint in info.router:
        args += ["--connect", endpoint]
    args += bridge_args(info.run_dir)
    sys.stdout.flush()
    os.execv(sys.executable, args)
    return 1  # not reached


def _cmd_report(a: argparse.Namespace) -> int:
    from formation_swarm.rundir.folder import SCENARIO_FILE
    from formation_swarm.scenario import load
    from formation_swarm.tools.report import report

    read_run(a.run_dir)  # UserError: not a run folder
    for path in report(a.run_dir, load(a.scenario or a.run_dir / SCENARIO_FILE)):
        print(path)
    return 0


def _sweep(argv: list[str]) -> int:
    """`formation sweep` is the experiments package, one layer above the launcher, which
    the launcher never imports: this process becomes `python -m formation_swarm.experiments ARGV`."""
    os.execv(sys.executable, [sys.executable, "-m", "formation_swarm.experiments", *argv])


def _falsify(argv: list[str]) -> int:
    """`formation falsify` is the experiments package too: `python -m formation_swarm.experiments falsify ARGV`."""
    os.execv(sys.executable, [sys.executable, "-m", "formation_swarm.experiments", "falsify", *argv])


class _Version(argparse.Action):
    """`--version`: asks the installed metadata only when given (importlib.metadata is a
    noticeable part of a short command's start-up)."""

    def __init__(self, option_strings, dest=argparse.SUPPRESS, default=argparse.SUPPRESS, help=None):
        super().__init__(option_strings, dest=dest, default=default, nargs=0, help=help)

    def __call__(self, parser, namespace, values, option_string=None):
        import importlib.metadata

        try:
            version = importlib.metadata.version("formation-swarm")
        except importlib.metadata.PackageNotFoundError:
            version = "unknown (not installed)"
        print(f"formation {version}")  # on stdout, as argparse's own version action
        parser.exit()


def _serve_arg(text: str) -> tuple[str, int]:
    from formation_swarm.launcher.live import serve_address

    try:
        return serve_address(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc).split(": ", 1)[1]) from None


def _run_args(r: argparse.ArgumentParser) -> None:
    from formation_swarm.launcher.live import DEFAULT_BIND, DEFAULT_PORT

    r.add_argument("scenario", type=Path, help="scenario TOML file")
    r.add_argument("--out", type=Path, help="run folder (default: runs/<scenario name>)")
    r.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE", dest="sets",
                   help="change one field of the scenario for this run, by the sweep's dotted path (control.d=0.3, "
                        "agent[2].start=[0.5, 1.0], control.law=eq6; VALUE as in TOML); repeatable; the run "
                        "folder's scenario.toml holds the result")
    r.add_argument("--listen", action="append", metavar="ENDPOINT",
                   help="endpoint of the launcher's zenoh router (default: tcp/127.0.0.1:<free port>)")
    r.add_argument("--connect", action="append", metavar="ENDPOINT",
                   help="another zenoh router to link to, e.g. on another host (repeatable)")
    r.add_argument("--view", action="store_true",
                   help="open the Rerun viewer and stream every process's recording to it live (the files are "
                        "written as well; closing the viewer does not stop the run)")
    r.add_argument("--serve", type=_serve_arg, nargs="?", const=(DEFAULT_BIND, DEFAULT_PORT), metavar="[ADDR:]PORT",
                   help=f"serve the live stream for a viewer or a browser on PORT (default {DEFAULT_PORT}) of "
                        f"{DEFAULT_BIND}, or of ADDR (with --serve-open); prints the URLs to open. The stream has no "
                        f"authentication: from another machine, an SSH tunnel (docs/security.md)")
    r.add_argument("--serve-open", action="store_true",
                   help="--serve ADDR:PORT off loopback: the stream is open to anyone who reaches the port (they "
                        "read the whole run and can write into what viewers see)")
    # The log level comes from -v/-q, the stream from --view/--serve.
    add_option_args(r, tuple(f.name for f in dataclasses.fields(RunOptions) if f.name not in ("log_level", "stream")))
    r.add_argument("--ros2", action="store_true",
                   help="start a ROS 2 bridge too: the run's poses, commands and metrics live on ROS 2 topics "
                        "(formation bridge ros2; the ros2 extra; docs/ros2.md)")
    r.add_argument("--place", action="append", metavar="NAME=ID,ID,...",
                   help="start these agents on the `formation host --name NAME` daemon (repeatable)")
    r.add_argument("--keys", type=Path, metavar="FILE",
                   help="this host's key bundle for tls/ endpoints (formation keys init; docs/security.md)")
    r.add_argument("--insecure", action="store_true", help="allow tcp/ endpoints off loopback (unencrypted)")
    r.set_defaults(func=_cmd_run)


def _keys_args(k: argparse.ArgumentParser) -> None:
    from formation_swarm.security.authority import add_arguments

    add_arguments(k)
    k.set_defaults(func=_cmd_keys)


def _host_args(h: argparse.ArgumentParser) -> None:
    from formation_swarm.hosts import daemon as host

    host.add_arguments(h)
    h.set_defaults(func=host.main)


def _stop_args(st: argparse.ArgumentParser) -> None:
    st.add_argument("run_dir", type=Path)
    st.add_argument("--timeout", type=float, default=60.0, metavar="S",
                    help="seconds to wait for the launcher to stop (default 60)")
    st.set_defaults(func=_cmd_stop)


def _status_args(ss: argparse.ArgumentParser) -> None:
    ss.add_argument("run_dir", type=Path)
    ss.set_defaults(func=_cmd_status)


def _view_args(v: argparse.ArgumentParser) -> None:
    v.add_argument("run_dir", type=Path)
    v.add_argument("--screenshot", type=Path, metavar="FILE",
                   help="render the run to this PNG with no display, once its recording has loaded")
    v.add_argument("--time", type=float, metavar="T",
                   help="with --screenshot: the simulated time to show, in s (default: the run's last)")
    v.add_argument("viewer_args", nargs="*", metavar="-- VIEWER_ARGS",
                   help="passed to the viewer, e.g. -- --window-size 1600x900")
    v.set_defaults(func=_cmd_view)


def _fault_args(f: argparse.ArgumentParser) -> None:
    from formation_swarm.cli.inject import add_arguments

    add_arguments(f)
    f.set_defaults(func=_cmd_fault)


def _check_args(c: argparse.ArgumentParser) -> None:
    c.add_argument("scenarios", type=Path, nargs="+")
    c.set_defaults(func=_cmd_check)


def _laws_args(lw: argparse.ArgumentParser) -> None:
    lw.set_defaults(func=_cmd_laws, laws_command=None)
    lsub = lw.add_subparsers(dest="laws_command")
    lc = lsub.add_parser("check", help="check law NAME: finite, deterministic, validated, and a short distributed "
                                       "run equal to the in-process reference")
    lc.add_argument("name", metavar="NAME", help="the law's entry-point name, as [control] law gives it")
    lc.add_argument("--scenario", type=Path, metavar="FILE",
                    help="run this scenario with law NAME (default: a standard 5-agent scenario, 100 steps)")


def _export_args(e: argparse.ArgumentParser) -> None:
    e.add_argument("run_dir", type=Path)
    e.add_argument("--csv", type=Path, help="output file: t,agent,x,y[,z] per step")
    e.add_argument("--mcap", type=Path, help="output file: ROS 2 messages (CDR) in MCAP, for Foxglove and ros2 bag "
                                             "(the ros2 extra; docs/ros2.md)")
    e.set_defaults(func=_cmd_export)


def _bridge_args(b: argparse.ArgumentParser) -> None:
    b.add_argument("kind", choices=["ros2"])
    b.add_argument("run_dir", type=Path)
    b.set_defaults(func=_cmd_bridge)


def _report_args(rp: argparse.ArgumentParser) -> None:
    rp.add_argument("run_dir", type=Path)
    rp.add_argument("--scenario", type=Path, help="scenario file (default: the run's own, DIR/scenario.toml)")
    rp.set_defaults(func=_cmd_report)


# name: (help, the function that adds its arguments; None: taken by main() before parsing,
# its flags are the experiments package's own).
COMMANDS = {
    "run": ("run a scenario: router, world and one process per agent", _run_args),
    "keys": ("the swarm's certificate authority and the hosts' key bundles", _keys_args),
    "host": ("serve `formation run --place` on this machine: a router and its agents", _host_args),
    "stop": ("stop a running swarm from any terminal, as Ctrl-C on its `formation run`", _stop_args),
    "status": ("whether a run is running: its step, steps/s and the processes alive", _status_args),
    "view": ("open a run in the Rerun viewer: a finished run's recording, or a running run's live stream from its "
             "start", _view_args),
    "fault": ("inject a fault into a running swarm (no restart)", _fault_args),
    "check": ("validate scenario files without running them", _check_args),
    "laws": ("the installed control laws (docs/laws.md); `laws check NAME`: a law's conformance check", _laws_args),
    "export": ("write a run's trajectories, read back from its recording", _export_args),
    "bridge": ("republish a running swarm live: `formation bridge ros2 DIR` (ROS 2 topics for rviz2, Foxglove, "
               "ros2 topic echo; the ros2 extra; docs/ros2.md)", _bridge_args),
    "report": ("figures and a metrics table from a run's recording", _report_args),
    "sweep": ("run a sweep spec: many runs of a scenario over a grid or random samples of its fields, here or on a "
              "Dask cluster, into one table and figure (python -m formation_swarm.experiments; `formation sweep --help`, "
              "docs/experiments.md)", None),
    "falsify": ("search a scenario's fields for the run that breaks a requirement (STL, robustness; CMA-ES against "
                "uniform sampling), each run in-process; the worst runs as runnable scenarios (the falsify extra; "
                "`formation falsify --help`, docs/experiments.md)", None),
}


# The exit codes, as the README's table has them (tests/cli/test_cli.py keeps the two equal);
# `formation --help` prints them. summary.json's statuses map onto them (rundir.summary.EXIT_CODE).
EXIT_CODES: tuple[tuple[int, str], ...] = (
    (0, 'done: the run completed clean (the faults it survived are listed in the summary), the command did what it was asked; `status`: the run is running'),
    (1, 'the run failed: the world failed, an agent did not exit, or `--on-overload stop` ended it (status `overloaded`); `fault`: the world did not accept the fault in time; `stop`: the launcher did not stop in time; `sweep`: its Dask cluster cannot run it (no scheduler, or no worker within 60 s)'),
    (2, "a mistake of the user's, said in one line: a bad scenario, flag or endpoint, a folder that is not a run (no readable `run.json`) or that `--out` may not use (another user's, writable by others, or holding a symlink), a scenario path that no longer exists, a fault or stop sent to a run that is not running, a port that is taken, a plain `--cluster` without `--insecure`"),
    (3, '`run`: the run ended but was unsafe (status `unsafe`: a collision, an agent inside an obstacle or a diverged formation, see the summary); `status`: the run is not running (it has finished, or its launcher is gone)'),
    (4, '`run`: the run ended safely but degraded (status `degraded`: the formation never converged, agents missed step deadlines, an agent died with no fault to kill it or a restarted one never rejoined, or agents held a (σ, θ) no passage implies; `summary.json: degraded` lists why)'),
    (130, 'interrupted: Ctrl-C, SIGTERM or `formation stop`'),
)


def _exit_codes_help() -> str:
    import textwrap

    return "exit codes:\n" + "\n".join(textwrap.fill(m.replace("`", ""), 100, initial_indent=f"  {c:<4} ",
                                                       subsequent_indent=" " * 7) for c, m in EXIT_CODES)


def _command_of(argv: list[str]) -> str | None:
    """The subcommand argv names: its first word that is not a flag (the top level's flags
    take no value)."""
    return next((w for w in argv if not w.startswith("-")), None)


def parser(command: str | None = None) -> argparse.ArgumentParser:
    """The whole command line; with `command`, only that subcommand's arguments are added
    (each brings its module's imports, and a short command should not pay for all)."""
    p = argparse.ArgumentParser(prog="formation", description=__doc__, epilog=_exit_codes_help(),
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--version", action=_Version, help="show the installed version and exit")
    # -v/-q before or after the subcommand (a subcommand's flags land in a namespace of their own).
    levels = argparse.ArgumentParser(add_help=False)
    for parser_, prefix in ((p, ""), (levels, "sub_")):
        parser_.add_argument("-v", "--verbose", action="count", default=0, dest=prefix + "verbose",
                             help="more log from every process of a run (DEBUG)")
        parser_.add_argument("-q", "--quiet", action="count", default=0, dest=prefix + "quiet",
                             help="less log from every process of a run (WARNING; -qq ERROR)")
    sub = p.add_subparsers(dest="command", required=True)
    for name, (help_, add_arguments) in COMMANDS.items():
        if add_arguments is None:
            sub.add_parser(name, help=help_)
            continue
        sp = sub.add_parser(name, parents=[levels], help=help_)
        if command is None or command == name or command not in COMMANDS:
            add_arguments(sp)
    return p


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["sweep"]:
        return _sweep(argv[1:])
    if argv[:1] == ["falsify"]:
        return _falsify(argv[1:])
    p = parser(_command_of(argv))
    a = p.parse_args(argv)
    if a.command == "export" and a.csv is None and a.mcap is None:
        p.error("export: give --csv FILE, --mcap FILE or both")
    a.verbose, a.quiet = a.verbose + a.sub_verbose, a.quiet + a.sub_quiet
    try:
        return a.func(a)
    except (ScenarioError, UserError, FileNotFoundError) as exc:
        # A mistake of the user's: one line, never a traceback.
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
