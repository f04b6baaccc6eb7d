"""One field of a scenario by dotted path (`formation run --set`, a sweep's axes and [set])."""

from __future__ import annotations

import pytest

from formation_swarm.scenario import ScenarioError, dumps, load, loads
from formation_swarm.scenario.paths import flatten, parse_assignment, parse_path, with_fields
from tests.conftest import SCENARIOS


def test_assignments_read_their_value_as_toml_or_as_a_string():
    assert parse_assignment("control.d=0.3") == ("control.d", 0.3)
    assert parse_assignment("agent[2].start = [0.5, 1.0]") == ("agent[2].start", [0.5, 1.0])
    assert parse_assignment("control.law=eq6") == ("control.law", "eq6")
    assert parse_assignment('control.law="eq6"') == ("control.law", "eq6")
    for bad in ("control.d", "=0.3", "control..d=1"):
        with pytest.raises(ValueError):
            parse_assignment(bad)
    assert parse_path("fault[0].probability") == ("fault", 0, "probability")


def test_a_field_set_is_validated_as_a_file_is_and_named_when_refused():
    sc = load(SCENARIOS / "paper-fig4.toml")
    changed = with_fields(sc, [("control.d", 0.3), ("agent[1].start", [0.5, 0.5]), ("scenario.duration", 0.2)])
    assert (changed.control.d, changed.agents[1].start, changed.run.duration) == (0.3, (0.5, 0.5), 0.2)
    assert loads(dumps(changed), "again") .control.d == 0.3 and sc.control.d != 0.3  # the original is unchanged
    for assignment, message in ((("control.dd", 1.0), r"control\.dd: unknown key"),
                                (("control.d", -1.0), r"control\.d: must be positive"),
                                (("agent[9].start", [0, 0]), r"--set agent\[9\]\.start: the scenario has no agent\[9\]"),
                                (("control", 1.0), r"--set control: control is a table, not a field")):
        with pytest.raises(ScenarioError, match=message):
            with_fields(sc, [assignment])


def test_a_set_table_flattens_into_dotted_paths():
    assert flatten({"control.eps": 0.1, "scenario": {"duration": 2.0}, "agent[2].start": [1, 2]}) == [
        ("control.eps", 0.1), ("scenario.duration", 2.0), ("agent[2].start", [1, 2])]
