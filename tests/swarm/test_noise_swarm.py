"""With sensor noise on, the distributed lockstep run still equals the in-process reference:
the world adds to each agent's sensing the errors the reference draws (core/noise.py)."""

from __future__ import annotations

import json

import numpy as np

from formation_swarm.core.reference import run_reference
from formation_swarm.recording.read import read_trajectories
from formation_swarm.scenario import load
from formation_swarm.scenario.model import SensingNoise
from tests.conftest import SCENARIOS, run_scenario

# Past the first agent sensing the corridor (t = 1.57 s) and the first Algorithm 1 instances
# on noisy proposals: the agents hold no map (issue 35), so the swarm agrees as the
# reference does. Every step carries position noise on every neighbour and agent within d.
DURATION = 2.5


def test_a_noisy_lockstep_run_equals_the_reference(tmp_path):
    run_dir = tmp_path / "run"
    out = run_scenario(SCENARIOS / "paper-fig6.toml", run_dir, "--set", "sensing.noise.position=0.005",
                       "--set", "sensing.noise.passage=0.01", "--set", f"scenario.duration={DURATION}")
    assert out.returncode == 0, out.stderr
    sc = load(run_dir / "scenario.toml")  # what the processes ran
    assert sc.sensing_noise == SensingNoise(position=0.005, passage=0.01)
    tr, ref = read_trajectories(run_dir), run_reference(sc)
    assert tr.ids == ref.ids
    np.testing.assert_array_equal(tr.t, ref.t)
    assert np.abs(tr.s - ref.s).max() <= 1e-9
    # and the noise is there: the same run without it goes elsewhere, by millimetres
    exact = run_reference(load(SCENARIOS / "paper-fig6.toml"), steps=sc.run.steps)
    assert 1e-4 < np.abs(tr.s - exact.s).max() < 0.05


def test_a_noisy_passage_in_real_time_is_agreed_on_one_sigma_and_passed_safely(tmp_path):
    """Issue 35, "Done when", in real time: paper-fig6 at 200 Hz with 5 mm of position noise
    and 1 cm of passage noise. Each instance ends with one σ for every agent that took part,
    near the true 4; the formation passes without collision and never enters a wall; no
    split outlasts the bound (in seconds, from the end of any fault) or is left open."""
    run_dir = tmp_path / "rt"
    out = run_scenario(SCENARIOS / "paper-fig6.toml", run_dir, "--mode", "realtime", "--rate", "200",
                       "--set", "scenario.dt=0.005", "--set", "scenario.duration=8.0",
                       "--set", "sensing.noise.position=0.005", "--set", "sensing.noise.passage=0.01")
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["status"] in ("completed", "degraded"), (summary["status"], summary.get("failure"))
    assert summary["collisions"]["pairs"] == 0 and summary["inside_obstacle"]["steps"] == 0
    a = summary["agreement"]
    agreed = [tuple(e["agreed"]) for e in a["instances"] if not e["abandoned"]]
    shrinks = [p for p in agreed if p[0] > 1.0]
    assert shrinks and all(abs(p[0] - 4.0) < 0.1 for p in shrinks), agreed
    assert all(e["never"] == [] for e in a["instances"] if not e["abandoned"]), a["instances"]
    assert a["longest"] is None or (a["longest"]["to"] is not None
                                    and a["longest"]["after_faults_seconds"] <= a["bound_seconds"])
    assert not [r for r in summary.get("degraded", []) if "sigma, theta" in r], summary["degraded"]
    assert out.returncode in (0, 4), out.stderr[-2000:]
    s = read_trajectories(run_dir).s
    assert s[-1, :, 0].min() > 6.0  # all through the corridor (x = 4 to 6)
