"""`formation run SCENARIO --set FIELD=VALUE`: one field changed for one run, without copying
the file; validated as the file is, and the run folder's scenario.toml holds the result."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from formation_swarm.cli.main import main
from formation_swarm.scenario import load
from tests.conftest import ROOT, SCENARIOS, kill_run


@pytest.mark.parametrize("sets, message", [
    (["control.dd=1"], r"paper-fig4\.toml: control\.dd: unknown key .*\(after --set control\.dd\)"),
    (["control.d=-0.1"], r"control\.d: must be positive"),
    (["nonsense"], r"--set: expected FIELD=VALUE"),
    (["agent[7].offset=[1.0, 0.0]"], r"--set agent\[7\]\.offset: the scenario has no agent\[7\]"),
])
def test_a_bad_set_is_refused_in_one_line_naming_the_field(tmp_path, capsys, sets, message):
    import re

    argv = ["run", str(SCENARIOS / "paper-fig4.toml"), "--out", str(tmp_path / "run")]
    for s in sets:
        argv += ["--set", s]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and re.search(message, err[0]), err
    assert not (tmp_path / "run").exists()


@pytest.mark.swarm
@pytest.mark.slow
def test_a_run_with_set_fields_runs_them_and_keeps_them_in_its_folder(tmp_path):
    run_dir = tmp_path / "run"
    try:
        out = subprocess.run([sys.executable, "-m", "formation_swarm", "-q", "run", str(SCENARIOS / "paper-fig4.toml"),
                              "--out", str(run_dir), "--set", "scenario.duration=0.2", "--set", "control.d=0.3",
                              "--set", "agent[2].start=[0.9, 0.1]"],
                             cwd=ROOT, capture_output=True, text=True, timeout=120)
    finally:
        kill_run(run_dir)
    assert out.returncode in (0, 4), out.stderr[-2000:]
    sc = load(run_dir / "scenario.toml")
    assert (sc.run.duration, sc.control.d, sc.agents[2].start) == (0.2, 0.3, (0.9, 0.1))
    assert json.loads((run_dir / "summary.json").read_text())["steps"] == 200
