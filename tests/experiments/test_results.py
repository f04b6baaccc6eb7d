"""A run's row from its folder, and a point's success rate, without running a swarm."""

from __future__ import annotations

import json

import pytest

from formation_swarm.experiments.results import point_rows, row, wilson
from formation_swarm.experiments.spec import PlannedRun, load_spec
from tests.conftest import SCENARIOS


@pytest.fixture
def spec(tmp_path):
    path = tmp_path / "spec.toml"
    path.write_text(f'[sweep]\nscenario = "{SCENARIOS / "paper-fig6.toml"}"\n\n[[axis]]\nfield = "control.d"\n'
                    f'values = [0.2]\n')
    return load_spec(path)


def test_a_row_takes_the_numbers_out_of_the_summarys_extremes(spec, tmp_path):
    run_dir = tmp_path / "p000-r00"
    run_dir.mkdir()
    (run_dir / "summary.json").write_text(json.dumps({  # as the world writes them (world/recorder.py)
        "status": "unsafe", "failure": "agent 3 was inside obstacle 0",
        "min_distance": {"value": 0.29, "t": 3.7, "pair": [2, 3]}, "collisions": {"distance": 0.03, "pairs": 0},
        "min_obstacle_distance": {"value": -0.01, "t": 4.2, "agent": 3, "obstacle": 0},
        "final_formation_error": 5.3, "convergence_time": None, "wall_time": 12.5, "steps_per_second": 900.0,
        "faults": {"agreement_warnings": {"agent_2": 1, "agent_3": 2}}}))
    for i in (2, 3):
        (run_dir / f"agent_{i}.json").write_text(json.dumps({"algorithm1_instances": [{"instance": 0},
                                                                                      {"instance": 1}]}))
    r = row(spec, PlannedRun("p000-r00", 0, 0, 7, (0.2,), ""), run_dir, None)
    assert r == {"run": "p000-r00", "point": 0, "repeat": 0, "seed": 7, "control.d": 0.2, "status": "unsafe",
                 "min_distance": 0.29, "collisions": 0, "min_obstacle_distance": -0.01, "final_formation_error": 5.3,
                 "convergence_time": None, "agreements": 2, "agreement_warnings": 3, "wall_time": 12.5,
                 "steps_per_second": 900.0, "failure": "agent 3 was inside obstacle 0"}


def test_agreements_counts_the_instances_of_the_summarys_agreement_section(spec, tmp_path):
    """Not the section's keys (six, whatever the run did): its instances, as
    core.disagreement.summarize writes them."""
    from formation_swarm.core.disagreement import summarize

    run_dir = tmp_path / "p000-r00"
    run_dir.mkdir()
    records = {i: [{"instance": k, "started": i == 1, "ended": k + 30, "value": [2.0, 0.0]} for k in (100, 900, 2000)]
               for i in (1, 2)}
    section = summarize((1, 2), records, [], 40, 0.001)
    assert len(section["instances"]) == 3 and len(section) != 3
    (run_dir / "summary.json").write_text(json.dumps({"status": "completed", "agreement": section}))
    assert row(spec, PlannedRun("p000-r00", 0, 0, 7, (0.2,), ""), run_dir, None)["agreements"] == 3


def test_a_run_without_a_summary_is_a_failed_row_with_its_reason(spec, tmp_path):
    r = row(spec, PlannedRun("p000-r01", 0, 1, 8, (0.2,), ""), tmp_path / "none", {"exit_code": 1})
    assert r["status"] == "failed" and r["failure"] == "no summary.json (exit code 1)" and r["min_distance"] is None


def test_a_points_success_rate_counts_completed_and_degraded_runs_as_safe(spec):
    rows = [{"point": 0, "control.d": 0.2, "status": s, "min_distance": d}
            for s, d in (("completed", 0.3), ("degraded", 0.2), ("unsafe", 0.01), ("failed", None))]
    (p,) = point_rows(spec, rows)
    assert (p["runs"], p["safe"], p["degraded"], p["unsafe"], p["failed"]) == (4, 2, 1, 1, 1)
    assert p["success_rate"] == 0.5 and (p["success_rate_low"], p["success_rate_high"]) == wilson(2, 4)
    assert p["min_distance_min"] == 0.01 and p["min_distance_median"] == 0.2
    low, high = wilson(2, 4)
    assert 0.15 < low < 0.16 and 0.84 < high < 0.85  # the Wilson score interval of 2 / 4
