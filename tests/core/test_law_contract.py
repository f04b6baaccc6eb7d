"""The contract of a law as `core.controller.command` keeps it (docs/laws.md): what x and c
hold, and a law that fails raises LawFailure with a one-line reason."""

import numpy as np
import pytest

from formation_swarm.core.agreement import rotate
from formation_swarm.core.controller import AgentParams, LawFailure, Percept, build_model, command


def _params(law, neighbours=(1, 3, 4)):
    return AgentParams(id=2, law=law, law_params={"k": 2.0}, law_name="probe", d=0.5, dt=0.01,
                       offset=np.array([1.0, -1.0]), neighbours=neighbours, senses_me=(), comm=(), rounds=1,
                       retry_steps=1)


def _percept(ids, rel):
    none = np.zeros((0, 2))
    return Percept(7, 0.07, ids, rel, none, none, none, np.zeros(0), none, np.zeros((0, 8)))


OFFSETS = {1: np.array([0.0, 0.0]), 3: np.array([1.0, 1.0]), 4: np.array([-1.0, 2.0])}
REL = np.array([[-0.5, 0.5], [0.25, 1.5], [-1.0, 2.0]])


def test_a_muted_or_unsensed_neighbour_is_absent_and_offsets_are_scaled_and_turned():
    seen = []

    def probe(x, c):
        seen.append((x, c))
        return np.zeros(c.dim)

    sigma, theta = 2.0, 0.5
    model = build_model(_params(probe), OFFSETS, sigma, theta, muted=frozenset({3}))
    command(model, _percept((1, 3), REL[:2]), np.zeros(2), None)  # 4 not sensed now, 3 muted
    x, c = seen[0]
    assert x.neighbours == (1,)
    np.testing.assert_array_equal(x.rel_neighbours, REL[:1])
    np.testing.assert_allclose(c.offset, rotate(np.array([1.0, -1.0]), theta) / sigma)
    np.testing.assert_allclose(c.neighbour_offsets, rotate(OFFSETS[1][None, :], theta) / sigma)
    assert (c.id, c.dim, c.dt, c.t, c.d, c.params["k"]) == (2, 2, 0.01, 0.07, 0.5, 2.0)


@pytest.mark.parametrize("law, reason", [
    (lambda x, c: 1.0 / 0.0, r"^law probe raised ZeroDivisionError: float division by zero$"),
    (lambda x, c: np.array([np.nan, 0.0]), r"^law probe returned a velocity that is not finite"),
    (lambda x, c: np.zeros(3), r"^law probe returned shape \(3,\), expected \(2,\)$"),
    (lambda x, c: "fast", r"^law probe returned str, not a velocity"),
])
def test_a_failing_law_raises_law_failure_with_one_line(law, reason):
    model = build_model(_params(law), OFFSETS)
    with pytest.raises(LawFailure, match=reason) as got:
        command(model, _percept((1, 3, 4), REL), np.zeros(2), None)
    assert "\n" not in str(got.value)
