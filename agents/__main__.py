"""`python -m formation_swarm.agents --scenario FILE --id I --run-id R --run-dir DIR --connect ENDPOINT
--credentials FILE --scenario-sha256 HEX`

The scenario is the resolved one the launcher wrote into the run folder (`--rate` already
applied); a file whose SHA-256 is not the one the launcher gave is refused (exit 2).
The credentials file (0600) is the one the launcher wrote for this process into the run
folder (docs/security.md); `--keys FILE` adds this host's TLS bundle."""

import argparse
import logging
import sys
from pathlib import Path

from formation_swarm.agents.node import run
from formation_swarm.bus.lifecycle import add_launcher_arg, die_with_launcher
from formation_swarm.bus.session import add_connect_arg, client_config_from_args
from formation_swarm.scenario import ScenarioError, load
from formation_swarm.scenario.modes import AGENT_OPTIONS, add_option_args, options_from_args


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m formation_swarm.agents", description="Run one agent of a formation.")
    p.add_argument("--scenario", required=True, type=Path)
    p.add_argument("--scenario-sha256", metavar="HEX",
                   help="the SHA-256 of the scenario file its launcher wrote: any other file is refused")
    p.add_argument("--id", required=True, type=int, help="agent id in the scenario")
    p.add_argument("--run-id", required=True)
    p.add_argument("--run-dir", required=True, type=Path)
    p.add_argument("--restart", type=int, default=0, metavar="N",
                   help="the Nth restart of this agent in the run (its files get the suffix .rN)")
    add_option_args(p, AGENT_OPTIONS)
    add_launcher_arg(p)
    add_connect_arg(p)
    a = p.parse_args(argv)
    if a.launcher_pid is not None:
        die_with_launcher(a.launcher_pid)  # before anything that takes time
    try:
        opts = options_from_args(a)
        logging.basicConfig(level=opts.log_level, format=f"%(asctime)s agent-{a.id} %(levelname)s %(message)s")
        sc = load(a.scenario, a.scenario_sha256)
        conf = client_config_from_args(a)
    except (ScenarioError, ValueError, OSError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if a.id not in sc.ids:
        print(f"error: {a.scenario}: no agent with id {a.id}", file=sys.stderr)
        return 2
    return run(conf, sc, a.id, a.run_id, a.run_dir, opts.startup_timeout, a.restart, opts.mode, opts.stream,
               opts.command_max_age)


if __name__ == "__main__":
    sys.exit(main())
