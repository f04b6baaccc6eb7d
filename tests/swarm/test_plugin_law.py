"""A user's law through a real swarm: the example plugin equals the in-process reference,
and a law that fails stops its agent with the reason in summary.json."""

import json
import subprocess
import sys

import numpy as np
import pytest

from formation_swarm.cli.lawcheck import check_scenario
from formation_swarm.core.reference import run_reference
from formation_swarm.recording.read import read_text_log, read_trajectories
from formation_swarm.scenario import load, registry as laws
from formation_swarm.scenario.files import dumps
from tests.conftest import ROOT, run_scenario


def _scenario(tmp_path, name):
    path = tmp_path / f"{name}.toml"
    path.write_text(dumps(check_scenario(name, None)))  # the standard 5 agents, 100 steps
    return path


@pytest.mark.skipif("linear" not in laws.names(),
                    reason="examples/linear-law is not installed (pip install -e examples/linear-law)")
def test_the_linear_law_runs_as_a_swarm_equal_to_the_reference(tmp_path):
    path = _scenario(tmp_path, "linear")
    got = run_scenario(path, tmp_path / "run")
    assert got.returncode == 0, got.stderr
    tr = read_trajectories(tmp_path / "run")
    ref = run_reference(load(path))
    assert np.abs(tr.s - ref.s).max() <= 1e-9
    assert np.linalg.norm(tr.s[-1] - tr.s[0]) > 0.1  # the law moved them
    # report and export take the run as any other
    for args in (["report", str(tmp_path / "run")], ["export", str(tmp_path / "run"), "--csv", str(tmp_path / "t.csv")]):
        done = subprocess.run([sys.executable, "-m", "formation_swarm", *args], cwd=ROOT, capture_output=True, text=True,
                              timeout=120)
        assert done.returncode == 0, done.stderr
    rows = np.loadtxt(tmp_path / "t.csv", delimiter=",", skiprows=1)
    assert np.abs(rows[rows[:, 1] == 2][:, 2:] - tr.s[:, list(tr.ids).index(2)]).max() <= 1e-9


def test_a_failing_law_stops_its_agent_with_the_reason_and_the_run_goes_on(tmp_path, law_plugins):
    path = _scenario(tmp_path, "broken")
    got = run_scenario(path, tmp_path / "run")
    assert got.returncode == 4, got.stderr  # degraded: safe, but two agents stopped
    assert "Traceback" not in got.stdout + got.stderr
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    reason = "law broken raised ZeroDivisionError: the test law divides by zero"
    assert summary["faults"]["law_failures"] == {"2": reason, "4": reason}  # they follow two agents each
    assert summary["steps"] == 100 and summary["faults"]["deaths"] == 0 and summary["status"] == "degraded"
    assert summary["degraded"][0].startswith("the control law failed in agent(s) 2, 4, which stopped in place")
    assert f"law failure: agent 2: {reason}" in got.stdout + got.stderr
    tr = read_trajectories(tmp_path / "run")
    ref = run_reference(load(path))
    assert ref.law_failures == {2: reason, 4: reason}
    assert np.abs(tr.s - ref.s).max() <= 1e-9  # 2 and 4 stood still from t = 0.05 s, as in the reference
    rows = {i: r for r, i in enumerate(tr.ids)}
    assert np.array_equal(tr.s[5, rows[2]], tr.s[-1, rows[2]]) and np.array_equal(tr.s[5, rows[4]], tr.s[-1, rows[4]])
    assert not np.array_equal(tr.s[5, rows[3]], tr.s[-1, rows[3]])  # the others go on
    assert any(reason in line for line in read_text_log(tmp_path / "run" / "recording.rrd", "log/world"))
