"""`[control] max_speed` in the in-process reference: applied as the world applies it, and
absent by default so that the paper's runs are unchanged."""

from dataclasses import replace

import numpy as np

from formation_swarm.core.reference import run_reference
from formation_swarm.scenario import load
from tests.conftest import SCENARIOS

FIG4 = load(SCENARIOS / "paper-fig4.toml")


def _with_limit(sc, max_speed):
    return replace(sc, control=replace(sc.control, max_speed=max_speed))


def test_a_limit_never_reached_changes_nothing_to_the_last_bit():
    free = run_reference(FIG4, steps=800)
    assert np.array_equal(run_reference(_with_limit(FIG4, 1e6), steps=800).s, free.s)


def test_a_limit_bounds_every_agents_displacement_per_step():
    limit = 3.0
    tr = run_reference(_with_limit(FIG4, limit), steps=800)
    speed = np.linalg.norm(np.diff(tr.s, axis=0), axis=2) / FIG4.run.dt
    assert speed.max() <= limit * (1 + 1e-9)
    free = run_reference(FIG4, steps=800)
    assert (np.linalg.norm(np.diff(free.s, axis=0), axis=2) / FIG4.run.dt).max() > limit  # it did clip
