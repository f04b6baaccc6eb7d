"""`core.noise`: the sensing noise is reproducible from (seed, agent, step), laid out in the
documented draw order, the same whether the world draws it for all agents at once or the
reference for one, and absent (no draw, no copy, no change) when every level is zero."""

from __future__ import annotations

import numpy as np
import pytest

from formation_swarm.core import noise, step as agent_step
from formation_swarm.core.kinematics import (
    gather,
    neighbour_index,
    obstacles_at,
    passage_rows,
    sense,
    sense_around,
)
from formation_swarm.core.reference import run_reference
from formation_swarm.scenario import load
from formation_swarm.scenario.model import SensingNoise
from formation_swarm.scenario.paths import with_fields
from tests.conftest import SCENARIOS


@pytest.fixture(scope="module")
def fig6():
    return load(SCENARIOS / "paper-fig6.toml")  # half a second: its leader's path is checked


def _percept_parts(sc, s, r):
    """Agent row r's parts as the reference senses them, everything in range."""
    seen = sense(s, r, sc.neighbour_rows[r], 10.0)
    around = sense_around(s, obstacles_at(sc.all_obstacles, 0.0), np.inf, passage_rows(sc.passages))
    return seen.rel_neighbours, seen.rel_proximity, around[r]


def test_the_draws_are_reproducible_and_depend_on_seed_agent_and_step():
    z = noise.generator(6, 3, 100).standard_normal(8)
    np.testing.assert_array_equal(z, noise.generator(6, 3, 100).standard_normal(8))
    for other in ((7, 3, 100), (6, 4, 100), (6, 3, 101)):
        assert not np.array_equal(z, noise.generator(*other).standard_normal(8)), other


def test_the_errors_follow_the_documented_draw_order(fig6):
    sc = fig6
    s = sc.start + np.array([2.0, 0.0])
    nb, near, around = _percept_parts(sc, s, 2)  # agent 3: one neighbour, every other agent near, the passage
    points, circles, radii, velocities, rows = around
    assert len(nb) == 1 and len(near) == 4 and len(points) == 2 and len(rows) == 1
    levels = SensingNoise(position=0.01, obstacle=0.02, passage=0.03)
    got_nb, got_near, got = noise.perturb(levels, sc.run.seed, 3, 17, nb, near, around)
    z = noise.generator(sc.run.seed, 3, 17).standard_normal(nb.size + near.size + points.size + 4 * len(rows))
    np.testing.assert_array_equal(got_nb, nb + 0.01 * z[:2].reshape(1, 2))
    np.testing.assert_array_equal(got_near, near + 0.01 * z[2:10].reshape(4, 2))
    np.testing.assert_array_equal(got[0], points + 0.02 * z[10:14].reshape(2, 2))
    assert got[1] is circles and got[2] is radii and got[3] is velocities  # none in fig6; radii, velocities exact
    row, e = got[4][0], 0.03 * z[14:18]
    np.testing.assert_array_equal(row[1:3], rows[0, 1:3] + e[0:2])  # the centre
    assert row[6] == rows[0, 6] + e[2]  # the width
    angle = np.arctan2(row[4], row[3]) - np.arctan2(rows[0, 4], rows[0, 3])  # the axis, turned
    assert angle == pytest.approx(e[3], abs=1e-15) and np.hypot(row[3], row[4]) == pytest.approx(1.0, abs=1e-15)
    assert (row[0], row[5], row[7]) == (rows[0, 0], rows[0, 5], rows[0, 7])  # id, length, rotation: exact
    assert rows[0, 6] == sc.passages[0].width  # the inputs are left alone


def test_one_quantitys_errors_do_not_depend_on_the_others_levels(fig6):
    sc = fig6
    nb, near, around = _percept_parts(sc, sc.start + np.array([2.0, 0.0]), 2)
    alone = noise.perturb(SensingNoise(position=0.01), 0, 3, 5, nb, near, around)
    with_passage = noise.perturb(SensingNoise(position=0.01, passage=0.5), 0, 3, 5, nb, near, around)
    np.testing.assert_array_equal(alone[0], with_passage[0])
    np.testing.assert_array_equal(alone[1], with_passage[1])
    assert alone[2] is around  # no obstacle or passage level: the very tuple the world shares
    assert not np.array_equal(with_passage[2][4], around[4])


@pytest.mark.parametrize("name", ["paper-fig6", "paper-fig8"])
def test_the_world_and_the_reference_draw_the_same_errors(name):
    """The world perturbs all agents at once (`perturb_gathered` on `gather`, `sense_around`),
    the reference one at a time (`perturb` on `sense`): the same bits."""
    sc = load(SCENARIOS / f"{name}.toml")
    levels = SensingNoise(position=0.005, obstacle=0.004, passage=0.01)
    s = sc.start + np.array([2.5, 0.0])
    obstacles = obstacles_at(sc.all_obstacles, 0.0)
    around = sense_around(s, obstacles, np.inf, passage_rows(sc.passages))
    g = gather(s, neighbour_index(sc.neighbour_rows), 10.0)
    assert any(len(a[0]) or len(a[1]) for a in around)
    world, world_around = noise.perturb_gathered(levels, sc.run.seed, sc.ids, 42, g, around)
    for r, i in enumerate(sc.ids):  # as core/reference.py senses agent by agent
        seen = sense(s, r, sc.neighbour_rows[r], 10.0)
        nb, near, alone = noise.perturb(levels, sc.run.seed, i, 42, seen.rel_neighbours, seen.rel_proximity,
                                        around[r])
        assert world.rel_neighbours[world.ends[r]:world.ends[r + 1]].tobytes() == nb.tobytes()
        assert world.rel_near[world.near_ends[r]:world.near_ends[r + 1]].tobytes() == near.tobytes()
        for a, b in zip(world_around[r], alone):
            assert a.tobytes() == b.tobytes()
        assert not np.array_equal(nb, seen.rel_neighbours) or not len(nb)
    assert world.near == g.near and world.ends == g.ends  # who is sensed is decided from the truth


def test_with_every_level_zero_nothing_is_drawn_or_copied(fig6):
    sc = fig6
    nb, near, around = _percept_parts(sc, sc.start + np.array([2.0, 0.0]), 2)
    out = noise.perturb(SensingNoise(), 6, 3, 0, nb, near, around)
    assert out[0] is nb and out[1] is near and out[2] is around
    assert not noise.is_on(SensingNoise()) and noise.is_on(SensingNoise(obstacle=1e-9))


def test_the_reference_never_calls_the_noise_when_it_is_off(monkeypatch, fig6):
    def refuse(*_args):
        raise AssertionError("noise drawn with every level zero")

    monkeypatch.setattr(noise, "perturb", refuse)
    monkeypatch.setattr(noise, "perturb_gathered", refuse)
    sc = with_fields(fig6, [("scenario.duration", 0.05)])
    run_reference(sc)
    noisy = with_fields(sc, [("sensing.noise.position", 0.001)])
    with pytest.raises(AssertionError, match="noise drawn"):
        run_reference(noisy)


def test_two_agents_sensing_the_same_passage_propose_different_sigmas_with_passage_noise(fig6):
    sc = fig6
    s = sc.start + np.array([2.0, 0.0])  # agents 3 and 4 (x = 3) sense the corridor (x from 4)
    rows = passage_rows(sc.passages)
    around = sense_around(s, obstacles_at(sc.all_obstacles, 0.0), sc.sensing_range, rows)
    offsets = {a.id: np.array(a.offset, float) for a in sc.agents}

    def proposal(i, levels):
        p, r = sc.agent_params(i), sc.index(i)
        seen = sense(s, r, sc.neighbour_rows[r], sc.control.d)
        nb, near, mine = noise.perturb(levels, sc.run.seed, i, 0, seen.rel_neighbours, seen.rel_proximity, around[r])
        assert len(mine[4]) == 1, f"agent {i} does not sense the passage"
        _, out = agent_step.step(p, agent_step.initial_state(p, offsets),
                                 agent_step.Percept(0, 0.0, p.neighbours, nb, near, *mine))
        return out.proposal

    exact = [proposal(i, SensingNoise()) for i in (3, 4)]
    assert exact[0] == exact[1] == (pytest.approx(4.0), 0.0)  # the width is made for sigma = 4
    noisy = [proposal(i, SensingNoise(passage=0.01)) for i in (3, 4)]
    assert noisy[0][0] != noisy[1][0] and all(p[0] != exact[0][0] for p in noisy)
    # A 1 cm error on a 0.707 m free width moves sigma by about 1.4 %: noise, not another passage.
    assert all(abs(p[0] - 4.0) < 0.3 for p in noisy) and all(p[1] == 0.0 for p in noisy)
