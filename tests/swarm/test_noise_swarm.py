"""With sensor noise on, the distributed lockstep run still equals the in-process reference:
the world adds to each agent's sensing the errors the reference draws (core/noise.py)."""

from __future__ import annotations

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
