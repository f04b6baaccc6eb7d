"""The scenario model: frozen dataclasses loaded once from TOML and validated once.

`model` holds the dataclasses and the checks that need the whole scenario, `faults` the
fault tables and their codec, `load` the TOML reader and writer, `modes` the lockstep and
real-time settings of a run.
"""

from scenario.faults import FAULT_KINDS, LAYERS, Fault, check_fault, parse_fault
from scenario.fields import ScenarioError
from scenario.load import dumps, load, loads
from scenario.model import AgentSpec, Control, Leader, Obstacle, Passage, RunSettings, Scenario

__all__ = ["FAULT_KINDS", "LAYERS", "AgentSpec", "Control", "Fault", "Leader", "Obstacle", "Passage",
           "RunSettings", "Scenario", "ScenarioError", "check_fault", "dumps", "load", "loads", "parse_fault"]
