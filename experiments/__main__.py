import sys

if sys.argv[1:2] == ["falsify"]:
    from formation_swarm.experiments.falsifycli import main as falsify_main

    sys.exit(falsify_main(sys.argv[2:]))

from formation_swarm.experiments.cli import main

sys.exit(main())
