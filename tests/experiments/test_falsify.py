"""The falsifier (`formation falsify`): it finds the collision of law (6) from the starts it
searches, says which of the paper's conditions the worst run breaks, hands it back as a
scenario that runs as a swarm with the same robustness, and refuses a bad spec naming
the field."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest

from formation_swarm.experiments import falsifycli
from formation_swarm.experiments.falsify import falsify, load_falsify
from formation_swarm.experiments.requirement import missing_extra
from formation_swarm.experiments.spec import SpecError
from formation_swarm.scenario import load
from tests.conftest import SCENARIOS, variant

pytestmark = pytest.mark.skipif(missing_extra() is not None, reason=str(missing_extra()))

# Agent 2 of Fig. 3 starts on a path through the leader; its start is searched within ±0.5 m.
SPEC = """[falsify]
scenario = "fig3.toml"
budget = {budget}
seed = 3
{extra}
[[axis]]
field = "agent[1].start[0]"
uniform = [0.1, 1.1]

[[axis]]
field = "agent[1].start[1]"
uniform = [-0.95, 0.05]
"""


def _spec(tmp_path: Path, budget: int = 10, extra: str = "") -> Path:
    variant(SCENARIOS / "paper-fig3.toml", tmp_path / "fig3.toml", duration="0.3")
    spec = tmp_path / "spec.toml"
    spec.write_text(SPEC.format(budget=budget, extra=extra))
    return spec


def test_the_falsifier_finds_law6s_collision_and_a_swarm_confirms_it(tmp_path):
    out = tmp_path / "out"
    record = falsify(_spec(tmp_path), out, jobs=2, worst=1, confirm=True, stream=None)
    rows = list(csv.DictReader(open(out / "evaluations.csv")))
    assert len(rows) == 20 and {r["method"] for r in rows} == {"cma", "uniform"}
    cma = record["methods"]["cma"]
    assert cma["first_violation"] is not None and cma["lowest_robustness"] < 0, record["methods"]
    worst = record["worst"][0]
    summary = json.loads((out / "runs" / worst["run"] / "summary.json").read_text())
    # robustness of the default requirement: the closest approach less the collision distance
    assert worst["robustness"] == pytest.approx(summary["min_distance"]["value"] - 0.03, abs=1e-12)
    assert summary["status"] == "unsafe" and summary["collisions"]["pairs"] >= 1
    assert worst["conditions"]["law"]["holds"] is False and "law" in worst["broken"]
    assert worst["verdict"].startswith("outside the paper's assumptions")
    assert json.loads((out / "worst" / "0" / "conditions.json").read_text())["run"] == worst["run"]
    sc = load(out / "worst" / "0" / "scenario.toml")  # runnable as it is: the searched start is in it
    assert list(sc.agent(2).start) == [worst["values"]["agent[1].start[0]"], worst["values"]["agent[1].start[1]"]]
    confirmed = record["confirm"][0]
    assert confirmed["swarm_status"] == "unsafe" and confirmed["agrees"], confirmed
    assert (out / "report.png").stat().st_size > 10_000


@pytest.mark.parametrize(("extra", "field"), [
    ('optimizer = "nelder"\n', "falsify.optimizer"),
    ('requirement = "always (min_distance >= "\n', "falsify.requirement"),
    ('colour = 3\n', "falsify.colour"),
])
def test_a_bad_spec_is_refused_in_one_line_naming_the_field(tmp_path, capsys, extra, field):
    spec = _spec(tmp_path, extra=extra)
    with pytest.raises(SpecError, match=field.replace(".", r"\.")):
        load_falsify(spec)
    assert falsifycli.main([str(spec), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and field in err[0], err


def test_an_axis_outside_the_scenario_and_a_budget_of_zero_are_refused(tmp_path):
    spec = _spec(tmp_path, budget=0)
    with pytest.raises(SpecError, match=r"falsify\.budget"):
        load_falsify(spec)
    spec.write_text(SPEC.format(budget=4, extra="").replace("agent[1].start[1]", "agent[9].start[1]"))
    with pytest.raises(SpecError, match=r"axis agent\[9\]\.start\[1\]"):
        load_falsify(spec)


@pytest.mark.parametrize("path", sorted((Path(__file__).resolve().parents[2] / "sweeps" / "falsify").glob("*.toml")),
                         ids=lambda p: p.name)
def test_the_shipped_falsifier_specs_load(path):
    spec = load_falsify(path)
    assert spec.budget > 1 and spec.axes
