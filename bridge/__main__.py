"""`python -m formation_swarm.bridge ros2 --scenario FILE --run-id R --connect ENDPOINT --credentials FILE`

Started by `formation bridge ros2 DIR` (cli/main.py), which reads the run folder. The
credentials file (0600) is the run's `bridge` credential (docs/security.md)."""

import argparse
import logging
import sys
from pathlib import Path

from formation_swarm.bus.access import authenticate, read_credential
from formation_swarm.bus.lifecycle import add_launcher_arg, die_with_launcher
from formation_swarm.bus.session import add_connect_arg, client_config_from_args
from formation_swarm.scenario import ScenarioError, load


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m formation_swarm.bridge", description="Republish a running swarm over ROS 2.")
    p.add_argument("kind", choices=["ros2"])
    p.add_argument("--scenario", required=True, type=Path)
    p.add_argument("--run-id", required=True)
    p.add_argument("--log-level", default="INFO")
    add_launcher_arg(p)
    add_connect_arg(p)
    a = p.parse_args(argv)
    if a.launcher_pid is not None:  # started by `formation run --ros2`
        die_with_launcher(a.launcher_pid)
    logging.basicConfig(level=a.log_level, format="%(asctime)s bridge %(levelname)s %(message)s")
    try:
        sc = load(a.scenario)
        conf = client_config_from_args(a)
        if a.credentials is not None:
            # slot 0's zid: over TCP or TLS the launcher's router admits a session by it
            # (security/guard.py), one bridge per run
            authenticate(conf, read_credential(a.credentials), slot=0)
    except (ScenarioError, ValueError, OSError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    from formation_swarm.bridge.ros2 import run  # rclpy: imported here only

    return run(conf, sc, a.run_id)


if __name__ == "__main__":
    sys.exit(main())
