"""Run metrics against values computed by hand."""

import numpy as np
import pytest

from formation_swarm.core import metrics
from formation_swarm.scenario import load
from tests.conftest import SCENARIOS


def test_remark2_bound_on_fig3_by_hand():
    # f_max = max(|1 + 0|, |0 + 1 * 1|) = 1, beta = 3: beta - f_max = 2. The largest
    # |x_i(0) - x_1(0) - delta_i| per coordinate: agent 2, x: 0.6 - 0 - (-1.0) = 1.6,
    # (agent 4: -0.6 - 1.0 = -1.6). So t <= 1.6 / 2 = 0.8 s (the delta reading,
    # docs/glossary.md; the literal u_xi reading would give 3.6 / 2 = 1.8 s).
    sc = load(SCENARIOS / "paper-fig3.toml")
    bound = metrics.remark2_bound(sc.start, sc.delta, sc.index(sc.leader.id), sc.control.beta, 1.0)
    assert bound == pytest.approx(0.8, rel=1e-12)


def test_remark2_bound_maximises_over_agents_and_coordinates():
    start = np.array([[1.0, 1.0], [2.0, 1.5], [1.0, -2.0]])  # the leader is row 0
    delta = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, -1.0]])
    # errors: row 1 (0, 0.5), row 2 (0, -2): max 2; beta - f_max = 4 - 1.5
    assert metrics.remark2_bound(start, delta, 0, 4.0, 1.5) == pytest.approx(2.0 / 2.5)
