"""core.stiffness: how far into eq. (8)'s band one explicit Euler step overshoots."""

import numpy as np
import pytest

from formation_swarm.core import laws
from formation_swarm.core.stiffness import repulsion_magnitude, repulsion_slope, repulsion_stiffness


def test_the_issue_numbers_by_hand():
    # d = 0.2 m, dt = 1 ms, α = 1: |g'(d)| = 2/d^6 = 31250 m^-6, times dt: 31.25
    st = repulsion_stiffness(1.0, 0.2, 1e-3)
    assert st.edge == pytest.approx(31.25)
    assert st.overshoot == st.unstable == 0.2  # the whole band
    # 1 cm in: (1/0.19^2 - 1/0.2^2)/0.19^3 = 393.76 m^-5, one step of 1 ms: 0.39 m
    assert st.kick == pytest.approx(0.39376, abs=1e-5)


def test_magnitude_is_eq8s_and_slope_its_derivative():
    d, r = 0.5, 0.3
    assert repulsion_magnitude(r, d) == pytest.approx(np.linalg.norm(laws.f_a(np.array([[r, 0.0]]), d)))
    h = 1e-7
    numeric = (repulsion_magnitude(r - h, d) - repulsion_magnitude(r + h, d)) / (2 * h)
    assert repulsion_slope(r, d) == pytest.approx(numeric, rel=1e-6)


def test_the_overshoot_distance_is_where_dt_alpha_slope_is_one():
    st = repulsion_stiffness(2.0, 0.5, 1e-3)
    assert 0 < st.unstable < st.overshoot < 0.5
    assert 1e-3 * 2.0 * repulsion_slope(st.overshoot, 0.5) == pytest.approx(1.0)
    assert 1e-3 * 2.0 * repulsion_slope(st.unstable, 0.5) == pytest.approx(2.0)
    # a smaller step overshoots only closer in
    assert repulsion_stiffness(2.0, 0.5, 1e-4).overshoot < st.overshoot


def test_bad_arguments_are_named():
    with pytest.raises(ValueError, match="dt"):
        repulsion_stiffness(1.0, 0.5, 0.0)
