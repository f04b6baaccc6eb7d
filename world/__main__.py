"""`python -m world --scenario FILE --run-id R --run-dir DIR --connect ENDPOINT`"""

import argparse
import logging
import sys
from pathlib import Path

from bus.session import add_connect_arg, client_config
from launcher.modes import add_mode_args, load_for_mode
from launcher.scenario import ScenarioError
from world.node import run


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m world", description="Run the world of a formation.")
    p.add_argument("--scenario", required=True, type=Path)
    p.add_argument("--run-id", required=True)
    p.add_argument("--run-dir", required=True, type=Path)
    p.add_argument("--startup-timeout", type=float, default=60.0, help="seconds to wait for every agent")
    p.add_argument("--command-timeout", type=float, default=10.0,
                   help="seconds with no agent answering before the run fails")
    p.add_argument("--step-deadline", type=float, default=2.0,
                   help="seconds to wait for an agent's command of a step before it counts as stopped")
    add_mode_args(p)
    add_connect_arg(p)
    a = p.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s world %(levelname)s %(message)s")
    try:
        sc = load_for_mode(a.scenario, a.mode, a.rate)
    except (ScenarioError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return run(client_config(a.connect), sc, a.run_id, a.run_dir, a.startup_timeout, a.command_timeout,
               a.step_deadline, a.mode)


if __name__ == "__main__":
    sys.exit(main())
