import sys

from formation_swarm.experiments.cli import main

sys.exit(main())
