"""A run whose agents applied an agreement the scenario's passages cannot give (issue 29,
attack 4) is not a plain `completed`."""

import numpy as np

from formation_swarm.rundir.verdict import judge


def test_a_run_whose_agents_held_a_pair_no_passage_implies_is_degraded():
    summary = {"status": "completed", "agreed_pairs": [
        {"sigma": 1.0, "theta": 0.0, "passage": None, "legitimate": True, "first_step": 0, "agents": [1, 2]},
        {"sigma": 1.0, "theta": np.pi / 2, "passage": None, "legitimate": False, "first_step": 40, "agents": [2]}]}
    judge(summary)
    assert summary["status"] == "degraded"
    assert summary["degraded"] == ["agents held a (sigma, theta) no passage implies: (1, 1.5708) by agent(s) [2] from step 40"]
    clean = {"status": "completed", "agreed_pairs": summary["agreed_pairs"][:1]}
    judge(clean)
    assert clean["status"] == "completed"
