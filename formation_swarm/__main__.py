"""`python -m formation_swarm`: the `formation` command."""

import sys

from formation_swarm.cli.main import main

if __name__ == "__main__":
    sys.exit(main())
