"""`[agreement]` and a passage's `rotation = "auto"` (issue 35): parsed, validated naming the
field, written back by `dumps`, and changeable with `--set`'s paths."""

import pytest

from formation_swarm.scenario import ScenarioError, dumps, loads
from formation_swarm.scenario.paths import with_fields
from tests.conftest import SCENARIOS

FIG6 = (SCENARIOS / "paper-fig6.toml").read_text()


def test_the_default_is_the_papers_algorithm_1():
    sc = loads(FIG6)
    assert (sc.agreement.extent, sc.agreement.tolerate) == ("circle", 0)
    assert 'extent = "circle"\ntolerate = 0' in dumps(sc)  # every field is written, defaults too


def test_agreement_and_auto_rotation_round_trip():
    text = FIG6.replace("[graph]", "[agreement]\nextent = \"across\"\ntolerate = 1\n\n[graph]").replace(
        "width = 1.1071067811865475", "width = 1.1071067811865475\nrotation = \"auto\"")
    sc = loads(text)
    assert (sc.agreement.extent, sc.agreement.tolerate, sc.passages[0].rotation) == ("across", 1, "auto")
    assert loads(dumps(sc)) == sc
    assert sc.thinly_connected == [1, 5]  # the path 1-2-3-4-5: its ends have one neighbour


@pytest.mark.parametrize("table, message", [
    ("extent = \"square\"", "agreement.extent: expected one of 'circle', 'across'"),
    ("tolerate = -1", "agreement.tolerate: must be a whole number >= 0"),
    ("tolerate = 1.5", "agreement.tolerate: expected an integer"),
    ("trust = 2", "agreement.trust: unknown key"),
])
def test_a_bad_agreement_table_is_refused_naming_the_field(table, message):
    with pytest.raises(ScenarioError, match=message):
        loads(FIG6.replace("[graph]", f"[agreement]\n{table}\n\n[graph]"), "x.toml")


@pytest.mark.parametrize("rotation", ["4.0", "\"sideways\""])
def test_a_rotation_outside_minus_pi_pi_or_not_auto_is_refused(rotation):
    with pytest.raises(ScenarioError, match=r"passage\[0\]\.rotation"):
        loads(FIG6.replace("width = 1.1071067811865475", f"width = 1.1071067811865475\nrotation = {rotation}"), "x.toml")


def test_set_reaches_the_agreement_table():
    sc = with_fields(loads(FIG6), [("agreement.tolerate", 1)])
    assert sc.agreement.tolerate == 1 and sc.agent_params(3).rule.tolerate == 1


def test_check_names_the_agents_a_trimmed_max_cannot_reach():
    from formation_swarm.cli.main import warnings

    sc = with_fields(loads(FIG6, "fig6.toml"), [("agreement.tolerate", 1)])
    (line,) = [w for w in warnings(sc) if "tolerate" in w]
    assert "agent(s) [1, 5] have fewer than 2 communication neighbours" in line
    assert not [w for w in warnings(loads(FIG6)) if "tolerate" in w]
