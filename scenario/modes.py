"""How a run is run: its mode, rate and bounded waits, each default written here once.

- `lockstep` (the default): the world waits for every agent's command before it steps;
  deterministic, as fast as the machine allows.
- `realtime`: the world steps on the wall clock; each agent acts on the latest sensing it
  has and its command applies when it arrives (`world/realtime.py`).

The launcher applies `rate` once (`at_rate`) and writes the resolved scenario into the run
folder; every process and every later reader loads that file.
"""

from __future__ import annotations

import argparse
import dataclasses
from dataclasses import dataclass

MODES = ("lockstep", "realtime")
STREAM_SCHEMES = ("rerun+http://", "rerun+https://")  # Rerun's gRPC, as in rerun+http://127.0.0.1:9876/proxy
LOG_LEVELS = ("DEBUG", "INFO", "WARNING", "ERROR")  # `formation -v` / `-q` move one step either way
ON_OVERLOAD = ("slow", "stop", "warn")


@dataclass(frozen=True)
class RunOptions:
    mode: str = "lockstep"
    rate: float | None = None  # realtime: steps per second of wall time; dt becomes 1/rate
    startup_timeout: float = 60.0  # s for every process to come up
    command_timeout: float = 10.0  # s with no agent answering at all before the run fails
    step_deadline: float = 2.0  # s the world waits for one agent's command of a step
    log_level: str = "INFO"  # of every child process's log (`formation -v` DEBUG, `-q` WARNING)
    stream: str | None = None  # a live view: every process also streams its recording to this gRPC URL
    # realtime: the oldest sensing (s of simulated time before the step it applies to) a
    # command may be computed from and still be applied; the world's watchdog stops an
    # agent whose newest command is older, an agent does not act on sensing that waited longer
    command_max_age: float = 0.05
    on_overload: str = "slow"  # realtime, when too many deadlines are missed: slow down, stop, or only warn

    def __post_init__(self) -> None:
        for name, choices in (("mode", MODES), ("log_level", LOG_LEVELS), ("on_overload", ON_OVERLOAD)):
            if getattr(self, name) not in choices:
                raise ValueError(f"{name.replace('_', '-')}: expected one of {', '.join(choices)}, "
                                 f"got {getattr(self, name)!r}")
        if self.stream is not None and not self.stream.startswith(STREAM_SCHEMES):
            raise ValueError(f"stream: expected a {' or '.join(STREAM_SCHEMES)} URL, got {self.stream!r}")
        if self.rate is not None:
            if self.mode != "realtime":
                raise ValueError("rate: only the realtime mode has a rate")
            if not self.rate > 0:
                raise ValueError(f"rate: must be positive, got {self.rate}")
        for name in ("startup_timeout", "command_timeout", "step_deadline", "command_max_age"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name.replace('_', '-')}: must be positive, got {getattr(self, name)}")


# The options each process takes (`rate` is applied by the launcher, in the scenario file).
AGENT_OPTIONS = ("mode", "startup_timeout", "log_level", "stream", "command_max_age")
WORLD_OPTIONS = AGENT_OPTIONS + ("command_timeout", "step_deadline", "on_overload")

_DEFAULTS = RunOptions()
_HELP = {
    "mode": "lockstep (default): the world waits for every command; realtime: it steps on the wall clock",
    "rate": "realtime only: steps per second of wall time; dt becomes 1/HZ (default: 1/dt)",
    "startup_timeout": f"seconds for every process to come up (default {_DEFAULTS.startup_timeout:g})",
    "command_timeout": f"seconds with no agent answering at all before the world fails the run "
                       f"(default {_DEFAULTS.command_timeout:g})",
    "step_deadline": f"seconds the world waits for an agent's command of a step; a late agent stops in place "
                     f"until it answers again; in real time, for step 0 before the clock starts "
                     f"(default {_DEFAULTS.step_deadline:g})",
    "log_level": f"level of the process's log (default {_DEFAULTS.log_level})",
    "stream": "also stream the recording, live, to this Rerun gRPC URL (the .rrd file is written as well)",
    "command_max_age": f"realtime only: the world applies a command only while the sensing it answers is at most S "
                       f"seconds (simulated) older than the step; otherwise the agent stops in place until a fresh "
                       f"command comes (default {_DEFAULTS.command_max_age:g})",
    "on_overload": f"realtime only: when more than a fifth of the commands miss their deadline over a sliding window, "
                   f"slow: lower the step rate until deadlines hold; stop: end the run (status overloaded); "
                   f"warn: only log it (default {_DEFAULTS.on_overload})",
}


def add_option_args(parser: argparse.ArgumentParser, names: tuple[str, ...]) -> None:
    """Command-line flags for the named `RunOptions` fields, with the dataclass's defaults."""
    for name in names:
        flag = "--" + name.replace("_", "-")
        if name in ("mode", "on_overload"):
            parser.add_argument(flag, choices=MODES if name == "mode" else ON_OVERLOAD, default=getattr(_DEFAULTS, name),
                                help=_HELP[name])
        elif name == "stream":
            parser.add_argument(flag, metavar="URL", help=_HELP[name])
        elif name == "log_level":
            parser.add_argument(flag, choices=LOG_LEVELS, default=_DEFAULTS.log_level, help=_HELP[name])
        else:
            parser.add_argument(flag, type=float, default=getattr(_DEFAULTS, name), help=_HELP[name],
                                metavar="HZ" if name == "rate" else "S")


def option_flags(opts: RunOptions, names: tuple[str, ...]) -> list[str]:
    """The flags that `add_option_args(parser, names)` parses back into these options (a
    field that is None is left out)."""
    out: list[str] = []
    for name in names:
        value = getattr(opts, name)
        if value is not None:
            out += ["--" + name.replace("_", "-"), value if isinstance(value, str) else repr(value)]
    return out


def options_from_args(a: argparse.Namespace) -> RunOptions:
    """The `RunOptions` of parsed flags (fields without a flag keep their defaults)."""
    names = [f.name for f in dataclasses.fields(RunOptions) if hasattr(a, f.name)]
    return RunOptions(**{n: getattr(a, n) for n in names})


def at_rate(scenario, rate: float | None):
    """The scenario with dt = 1/rate (same duration), or unchanged when rate is None.

    In real time the simulated step is the wall-clock period, so a rate replaces dt, and
    the number of steps follows from the duration.
    """
    if rate is None:
        return scenario
    run = dataclasses.replace(scenario.run, dt=1.0 / rate)
    return dataclasses.replace(scenario, run=run)

OVERLOAD_MISS_RATE = 0.2  # a window with more misses than this fraction of its commands is overloaded
