"""Assumption 1 while running (issue 9, item 5): a sensing fault that cuts a follower's
only path to the leader is a world warning naming it, counted in summary.json."""

import json

from formation_swarm.recording.read import read_text_log
from tests.conftest import SCENARIOS, run_scenario, variant


def test_a_cut_path_to_the_leader_is_a_warning_naming_the_agent_and_counted(tmp_path):
    path = variant(SCENARIOS / "paper-fig4.toml", tmp_path / "cut.toml", duration="0.6", name='"a1-cut"')
    # agent 3 senses only the leader (fig. 4's graph): cut it for 0.2 s
    path.write_text(path.read_text() + '\n[[fault]]\nat = 0.2\nduration = 0.2\nkind = "drop-link"\n'
                                       'link = [3, 1]\nlayer = "sensing"\ndirected = true\n')
    out = run_scenario(path, tmp_path / "run")
    assert out.returncode == 0, out.stderr
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    a1 = summary["assumptions"]["assumption1"]
    assert a1["breaks"] == 1 and a1["agents"] == [3] and a1["steps"] == 200
    assert summary["assumptions"]["assumption3"] == {"breaks": 0, "steps": 0, "agents": []}
    lines = read_text_log(tmp_path / "run" / "recording.rrd", "log/world")
    broken = [line for line in lines if "Assumption 1 broken" in line]
    assert len(broken) == 1 and "agent(s) [3] have no sensing path to the leader 1" in broken[0]
    assert any("Assumption 1 holds again at step 400" in line for line in lines)


def test_unfollowing_an_evading_agent_that_carries_the_only_path_is_a_warning(tmp_path):
    # Fig. 8 with agent 2 sensing only agent 3: while 3 evades (Algorithm 2), 2 follows no one.
    import numpy as np

    from formation_swarm.recording.read import read_scalars

    path = variant(SCENARIOS / "paper-fig8.toml", tmp_path / "a1-evade.toml", dt="0.002", duration="4.0",
                   name='"a1-evade"', sensing="[[2, 3], [3, 1], [4, 1], [5, 1], [4, 5]]")
    out = run_scenario(path, tmp_path / "run")
    assert out.returncode == 0, out.stderr
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    a1 = summary["assumptions"]["assumption1"]
    omega = read_scalars(tmp_path / "run" / "recording.rrd", "agents/3/law")["/agents/3/law/omega"][1][:, 0]
    assert omega.any(), "agent 3 evades the first obstacle"
    # unfollowed from the step after each step it evades, up to the last step checked
    assert a1["agents"] == [2] and a1["steps"] == int(omega[:-1].sum())
    assert a1["breaks"] == int((np.diff(np.concatenate([[0.0], omega[:-1]])) > 0).sum())
    lines = read_text_log(tmp_path / "run" / "recording.rrd", "log/world")
    broken = [line for line in lines if "Assumption 1 broken" in line]
    assert len(broken) == a1["breaks"]
    assert all("agent(s) [2] have no sensing path to the leader 1" in line and "(2, 3)" in line for line in broken)
