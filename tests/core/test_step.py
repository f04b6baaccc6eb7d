"""`core.step`: one agent's step is a pure transition, and the messages of Algorithm 1 and 2
only change an agent through it."""

import numpy as np

from formation_swarm.core import step as agent_step
from formation_swarm.scenario import load
from tests.conftest import SCENARIOS


def _percept(k, rel_neighbours, neighbours, m=2, passages=None):
    none = np.zeros((0, m))
    return agent_step.Percept(k, k * 0.001, neighbours, rel_neighbours, none, none, none, np.zeros(0), none,
                              np.zeros((0, 8)) if passages is None else passages)


def _fig4_agent(i):
    sc = load(SCENARIOS / "paper-fig4.toml")
    p = sc.agent_params(i)
    offsets = {a.id: np.array(a.offset, float) for a in sc.agents}
    return sc, p, agent_step.initial_state(p, offsets)


def test_step_leaves_its_inputs_alone_and_gives_the_same_output_twice():
    sc, p, s0 = _fig4_agent(2)
    x = _percept(0, np.array([[-0.6, 0.45], [0.7, 1.65]]), p.neighbours)
    s1, o1 = agent_step.step(p, s0, x)
    s2, o2 = agent_step.step(p, s0, x)
    assert s0.last_step == -1 and not s0.v_est.any()  # the old state is unchanged
    np.testing.assert_array_equal(o1.terms.v, o2.terms.v)
    np.testing.assert_array_equal(s1.v_est, s2.v_est)
    assert s1.last_step == 0 and s1.v_est.any()


def test_a_muted_neighbour_drops_out_of_eq4_and_eq5_until_followed_again():
    sc, p, s0 = _fig4_agent(2)
    x = _percept(0, np.array([[-0.6, 0.45], [0.7, 1.65]]), p.neighbours)
    muted = agent_step.follow(p, s0, 3, True)
    assert muted.muted == {3} and muted.model.A_i.tolist() == [1.0, 0.0]
    alone = agent_step.step(p, agent_step.initial_state(p, {1: sc.agent_params(1).offset}, unknown={3}),
                            _percept(0, np.array([[-0.6, 0.45]]), (1,)))[1]
    # A_23 = 0: the same F_s as an agent that does not know agent 3 at all.
    np.testing.assert_allclose(agent_step.step(p, muted, x)[1].terms.F_s, alone.terms.F_s)
    back = agent_step.follow(p, muted, 3, False)
    np.testing.assert_array_equal(agent_step.step(p, back, x)[1].terms.v, agent_step.step(p, s0, x)[1].terms.v)


def test_an_agreed_scaling_divides_the_offsets_from_the_next_step():
    sc, p, s0 = _fig4_agent(2)
    s1 = agent_step.agree(p, agent_step.joined(s0, 5), (4.0, 0.0))
    assert s1.last_instance == 5 and s1.agreed == (4.0, 0.0)
    np.testing.assert_allclose(s1.model.u_i, s0.model.u_i / 4.0)  # eq. (9)
    assert agent_step.agree(p, s1, (4.0, 0.0)) is s1


def test_a_passage_ahead_asks_for_an_agreement():
    sc = load(SCENARIOS / "paper-fig6.toml")
    p = sc.agent_params(2)
    s0 = agent_step.initial_state(p, {a.id: np.array(a.offset, float) for a in sc.agents})
    # One passage 1 m ahead along x, 4 m long, 1 m wide.
    passage = np.array([[0, 1.0, 0.0, 1.0, 0.0, 4.0, 1.0, 0.0]])
    rel = np.zeros((len(p.neighbours), 2))
    _, out = agent_step.step(p, s0, _percept(0, rel, p.neighbours, passages=passage))
    assert out.start_agreement and out.proposal[0] > 1.0
