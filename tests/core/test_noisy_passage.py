"""Algorithm 1 on noisy sensing (issue 35, "Done when"): paper-fig6 with 5 mm of position
noise and 1 cm of passage noise, 20 seeds, by the in-process reference (the lockstep swarm
equals it: tests/swarm/test_noise_swarm.py). In every run every agent holds one σ at every
step, the largest proposal of each instance, within the noise of the true 4; noise alone
restarts no instance; the formation passes without collision and never enters a wall."""

import dataclasses

import numpy as np
import pytest

from formation_swarm.core import metrics
from formation_swarm.core.kinematics import obstacle_distances, obstacles_at
from formation_swarm.core.reference import run_reference
from formation_swarm.scenario import load
from formation_swarm.scenario.model import SensingNoise
from tests.conftest import SCENARIOS

SEEDS = range(1, 21)


@pytest.fixture(scope="module")
def fig6():
    sc = load(SCENARIOS / "paper-fig6.toml")
    return dataclasses.replace(sc, run=dataclasses.replace(sc.run, dt=0.002, duration=8.0),
                               sensing_noise=SensingNoise(position=0.005, passage=0.01))


@pytest.mark.parametrize("seed", SEEDS)
def test_a_noisy_passage_is_agreed_once_on_the_largest_proposal_and_passed_safely(fig6, seed):
    sc = dataclasses.replace(fig6, run=dataclasses.replace(fig6.run, seed=seed))
    tr = run_reference(sc)
    pairs = tr.agreed
    # One pair for all at every step: no split, permanent or not.
    assert (pairs == pairs[:, :1]).all()
    sigmas = pairs[:, 0, 0]
    changes = np.flatnonzero(np.diff(sigmas)) + 1
    # Shrink once for the passage and regrow once: noise within the margin starts nothing
    # (without the margin it ratcheted σ up in some 30 instances).
    assert len(changes) <= 4, sigmas[changes]
    peak = sigmas.max()
    margin = sc.agreement_rule.margin(4.0, 2 * np.sqrt(2), sc.passages[0].width - 2 * sc.control.d)[0]
    assert 4.0 - margin <= peak <= 4.0 + margin
    assert sigmas[-1] == 1.0  # regrown after the passage
    # Safe: no two agents closer than the collision distance, nobody inside a wall.
    closest = min(metrics.min_distance(s)[0] for s in tr.s[::5])
    assert closest > sc.control.collision_distance
    walls = min(obstacle_distances(s, obstacles_at(sc.all_obstacles, 5 * k * sc.run.dt)).min()
                for k, s in enumerate(tr.s[::5]))
    assert walls > 0
    assert tr.s[-1, :, 0].min() > sc.passages[0].center[0] + sc.passages[0].length / 2  # all through
