"""Algorithm 1 from what the agents sense (issue 35), as pure functions: the bounds that need
no map, the extent across a passage and the rotation that helps, max-consensus on noisy
proposals, and the trimmed max that tolerates a lying neighbour."""

import math

import numpy as np
import pytest

from formation_swarm.core import agreement
from formation_swarm.core.agreement import AUTO_ROTATION, Rule, algorithm1, trimmed_round
from formation_swarm.scenario import load
from tests.conftest import SCENARIOS

LINE = np.array([[0.0, -2.0], [0.0, -1.0], [0.0, 0.0], [0.0, 1.0], [0.0, 2.0]])  # across the direction of travel


def _row(width, rotation, along=3.0, axis=(1.0, 0.0)):
    return np.array([[0, along * axis[0], along * axis[1], *axis, 2.0, width, rotation]])


def test_sigma_max_is_where_the_shrunk_offsets_would_collide():
    offsets = np.array([[0.0, 0.0], [1.0, 1.0], [-1.0, 1.0]])  # closest pair sqrt 2 apart
    assert agreement.sigma_limit(offsets, 0.05) == pytest.approx(np.sqrt(2) / 0.05)
    sc = load(SCENARIOS / "paper-fig6.toml")
    assert sc.sigma_max == pytest.approx(np.sqrt(2) / sc.control.collision_distance)
    assert sc.agent_params(3).rule.sigma_max == sc.sigma_max


@pytest.mark.parametrize("value, why", [((0.99, 0.0), "outside 1"), ((50.0, 0.0), "outside 1"),
                                        ((2.0, 3.2), "outside -pi"), ((math.nan, 0.0), "not finite"),
                                        ((2.0, math.inf), "not finite")])
def test_values_outside_the_bounds_say_why(value, why):
    assert why in agreement.admissible(value, 40.0)


def test_values_inside_the_bounds_are_any_sensed_number():
    for value in [(1.0, 0.0), (3.99998, 0.0), (40.0, -math.pi), (1.0 + 1e-12, 0.1234567)]:
        assert agreement.admissible(value, 40.0) is None


def test_the_paper_circle_ignores_the_rotation_and_across_takes_it():
    """Issue 35, item 4: a 5-agent line across travel, a corridor 1.5 m wide, θ = π/2. The
    circle (the paper's D = 2 max ||δ|| = 4 m) asks for 4 / (1.5 - 2d) whatever θ; the extent
    across the axis of the line turned by π/2 is zero, so no contraction at all."""
    d = 0.2
    D = agreement.enclosing_diameter(LINE)
    (sigma, theta), _ = agreement.passage_proposal(_row(1.5, np.pi / 2), D, d, {})
    assert (sigma, theta) == (pytest.approx(4.0 / 1.1), np.pi / 2)  # 3.64
    across = Rule(extent="across")
    (sigma, theta), _ = agreement.passage_proposal(_row(1.5, np.pi / 2), D, d, {}, across, LINE)
    assert sigma == 1.0 and theta == np.pi / 2
    (sigma, _), _ = agreement.passage_proposal(_row(1.5, 0.0), D, d, {}, across, LINE)
    assert sigma == pytest.approx(4.0 / 1.1)  # unturned, the line is 4 m across


def test_auto_rotation_lines_the_formation_up_with_the_sensed_axis():
    D = agreement.enclosing_diameter(LINE)
    for axis in [(1.0, 0.0), (np.cos(0.3), np.sin(0.3))]:
        (sigma, theta), _ = agreement.passage_proposal(_row(1.5, AUTO_ROTATION, axis=axis), D, 0.2, {}, Rule(), LINE)
        turned = agreement.rotate(LINE, theta)
        normal = np.array([-axis[1], axis[0]])
        assert np.abs(turned @ normal).max() < 1e-9  # lined up with the axis: no width across
        assert sigma == 1.0 and abs(theta) <= np.pi / 2
    # Deterministic: the same inputs choose the same θ (agents sensing alike agree).
    assert agreement.auto_rotation(LINE, np.array([1.0, 0.0])) == agreement.auto_rotation(LINE.copy(), np.array([1.0, 0.0]))


def test_noisy_proposals_agree_on_the_largest_and_noise_alone_starts_nothing():
    """Issue 35, item 1: proposals that differ by noise (σ = 4 sensed as 3.99998, 4.00003, ...)
    are all admissible; after L_G rounds every agent holds the largest. A proposal within
    the noise margin of the pair held asks for no new instance."""
    rng = np.random.default_rng(5)
    path = {i: tuple(j for j in (i - 1, i + 1) if 1 <= j <= 6) for i in range(1, 7)}
    values = {i: (4.0 * (1 + 1e-5 * rng.standard_normal()), 0.0) for i in range(1, 7)}
    final = algorithm1(values, path, 5)[-1]
    largest = max(values.values())
    assert all(v == largest for v in final.values())
    rule = Rule(noise=0.01)
    margin = rule.margin(4.0, 2 * np.sqrt(2), 0.7071)
    assert margin[0] > 0
    assert not agreement.should_start((4.0 + 0.5 * margin[0], 0.0), (4.0, 0.0), 1, 250, True, margin)
    assert agreement.should_start((4.0 + 2 * margin[0], 0.0), (4.0, 0.0), 1, 250, True, margin)
    assert agreement.should_start((4.0, 0.0), (1.0, 0.0), 1, 250, False, margin)


def test_with_f_1_a_lone_value_above_ones_own_is_discarded_and_named():
    own, liar, honest = (1.0, 0.0), (30.0, np.pi / 2), (4.0, 0.0)
    assert trimmed_round(own, {7: liar, 2: honest}, 0) == (liar, ())  # the paper's max takes it
    assert trimmed_round(own, {7: liar, 2: honest}, 1) == (own, (2, 7))
    assert trimmed_round(own, {7: liar, 2: honest, 3: honest}, 1) == (honest, (7,))
    # Its own sensing vouches for a value within its noise margin.
    assert trimmed_round((3.9999, 0.0), {2: honest, 7: liar}, 1, (3.9999, 0.0), (0.001, 0.0)) == (honest, (7,))


def _hexagon():
    """Leader 1 in the middle of followers 2-7 on a ring; each follower talks to the leader
    and its two ring neighbours (three communication neighbours)."""
    ring = [2, 3, 4, 5, 6, 7]
    nb = {1: tuple(ring)}
    for k, i in enumerate(ring):
        nb[i] = tuple(sorted({1, ring[k - 1], ring[(k + 1) % 6]}))
    return nb


def test_with_f_1_no_honest_agent_holds_a_liars_value_whatever_it_sends():
    """Validity of the trimmed max on a hexagon whose followers each have three
    communication neighbours: liar 4 sends, every round, any value; no honest agent ever
    holds a σ above the largest honest proposal or a θ no honest agent proposed, and the
    honest agents that sense the passage (2 and 3) still bring everyone to their σ."""
    nb = _hexagon()
    honest = {i: (1.0, 0.0) for i in nb}
    honest[2], honest[3] = (4.0, 0.0), (4.0, 0.0)
    for lie in [(40.0, np.pi / 2), (4.0, np.pi / 2), (3.9, -1.0), (1.0, 0.0)]:
        held = dict(honest)
        for _ in range(6):
            held[4] = lie
            held = {i: trimmed_round(held[i], {j: held[j] for j in nb[i]}, 1)[0] if i != 4 else lie for i in nb}
            for i, v in held.items():
                if i != 4:
                    assert v in set(honest.values()), (lie, i, v)
        assert all(held[i] == (4.0, 0.0) for i in nb if i != 4), (lie, held)
