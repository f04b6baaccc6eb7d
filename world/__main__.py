"""`python -m formation_swarm.world --scenario FILE --run-id R --run-dir DIR --connect ENDPOINT
--credentials FILE --scenario-sha256 HEX`

The scenario is the resolved one the launcher wrote into the run folder (`--rate` already
applied); a file whose SHA-256 is not the one the launcher gave is refused (exit 2).
The credentials file (0600) is the one the launcher wrote for this process into the run
folder (docs/security.md); `--keys FILE` adds this host's TLS bundle."""

import argparse
import logging
import sys
from pathlib import Path

from formation_swarm.bus.lifecycle import add_launcher_arg, die_with_launcher
from formation_swarm.bus.session import add_connect_arg, client_config_from_args
from formation_swarm.scenario import ScenarioError, load
from formation_swarm.scenario.modes import WORLD_OPTIONS, add_option_args, options_from_args
from formation_swarm.world.node import run


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m formation_swarm.world", description="Run the world of a formation.")
    p.add_argument("--scenario", required=True, type=Path)
    p.add_argument("--scenario-sha256", metavar="HEX",
                   help="the SHA-256 of the scenario file its launcher wrote: any other file is refused")
    p.add_argument("--run-id", required=True)
    p.add_argument("--run-dir", required=True, type=Path)
    add_option_args(p, WORLD_OPTIONS)
    add_launcher_arg(p)
    add_connect_arg(p)
    a = p.parse_args(argv)
    if a.launcher_pid is not None:
        die_with_launcher(a.launcher_pid)  # before anything that takes time
    try:
        opts = options_from_args(a)
        logging.basicConfig(level=opts.log_level, format="%(asctime)s world %(levelname)s %(message)s")
        sc = load(a.scenario, a.scenario_sha256)
        conf = client_config_from_args(a)
        world_run = run if sc.world.kind == "sim" else _ros2_run()
    except (ScenarioError, ValueError, OSError, ImportError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return world_run(conf, sc, a.run_id, a.run_dir, opts)


def _ros2_run():
    """The ROS 2 world's `run`: its module is the only one that imports rclpy."""
    try:
        from formation_swarm.world.ros2 import run as ros2_run
    except ImportError as exc:
        raise ImportError(f"[world] kind = \"ros2\" needs the ros2 extra (pip install -e '.[ros2]'): {exc}") from None
    return ros2_run


if __name__ == "__main__":
    sys.exit(main())
