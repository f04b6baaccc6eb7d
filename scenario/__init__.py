"""The scenario model: frozen dataclasses loaded once from TOML and validated once.

`model` holds the dataclasses and the checks that need the whole scenario, `faults` the
fault tables and their codec, `files` the TOML reader and writer, `modes` the lockstep and
real-time settings of a run.
"""

import importlib

# Loaded on first use (PEP 562): the wire format needs only `faults` and `fields`, and a
# short command (`formation status`) should not pay for the model, numpy and the laws.
_WHERE = {
    **dict.fromkeys(("FAULT_KINDS", "LAYERS", "Fault", "check_fault", "parse_fault"), "formation_swarm.scenario.faults"),
    "ScenarioError": "formation_swarm.scenario.fields",
    **dict.fromkeys(("dumps", "load", "loads"), "formation_swarm.scenario.files"),
    **dict.fromkeys(("AgentSpec", "Control", "Leader", "Obstacle", "Passage", "RunSettings", "Scenario"),
                    "formation_swarm.scenario.model"),
}
__all__ = sorted(_WHERE)


def __getattr__(name: str):
    if name not in _WHERE:
        raise AttributeError(f"module 'formation_swarm.scenario' has no attribute {name!r}")
    return getattr(importlib.import_module(_WHERE[name]), name)


def __dir__() -> list[str]:
    return sorted({*globals(), *_WHERE})
