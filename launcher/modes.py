"""The two ways a swarm runs, and the scenario a real-time rate implies.

- `lockstep` (the default): the world waits for every agent's command before it steps;
  deterministic, as fast as the machine allows.
- `realtime`: the world steps on the wall clock; each agent acts on the latest sensing it
  has and its command applies when it arrives (`world/realtime.py`).
"""

from __future__ import annotations

import dataclasses

from launcher.scenario import load

MODES = ("lockstep", "realtime")


def check_mode(mode: str, rate: float | None) -> None:
    if mode not in MODES:
        raise ValueError(f"mode: expected one of {', '.join(MODES)}, got {mode!r}")
    if rate is not None:
        if mode != "realtime":
            raise ValueError("rate: only the realtime mode has a rate")
        if not rate > 0:
            raise ValueError(f"rate: must be positive, got {rate}")


def at_rate(scenario, rate: float | None):
    """The scenario with dt = 1/rate (same duration), or unchanged when rate is None.

    In real time the simulated step is the wall-clock period, so a rate replaces dt, and
    the number of steps follows from the duration.
    """
    if rate is None:
        return scenario
    run = dataclasses.replace(scenario.run, dt=1.0 / rate)
    return dataclasses.replace(scenario, run=run)


def add_mode_args(parser) -> None:
    """--mode and --rate for the world's and the agents' command lines."""
    parser.add_argument("--mode", choices=MODES, default="lockstep", help="lockstep (default) or realtime")
    parser.add_argument("--rate", type=float, help="realtime: steps per second of wall time (default 1/dt)")


def load_for_mode(path, mode: str, rate: float | None):
    """The scenario a process runs: loaded, checked, at the real-time rate if one is given.
    Raises ScenarioError or ValueError."""
    check_mode(mode, rate)
    return at_rate(load(path), rate)
