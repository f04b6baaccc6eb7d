"""The fault schedule in steps, and what a sensing cut does to the law."""

import numpy as np

from formation_swarm.core.controller import build_model
from formation_swarm.core.faultschedule import NEVER, FaultSchedule, sensed, window
from formation_swarm.scenario import Fault, load
from tests.conftest import SCENARIOS
from tests.core.percepts import command_at as command

IDS = (1, 2, 3, 4, 5)


def test_window_rounds_to_steps_and_a_kill_without_restart_never_ends():
    assert window(Fault("loss", at=2.0, duration=1.5, probability=0.5), 0.001) == (2000, 3500)
    assert window(Fault("kill", at=3.0, agent=2), 0.001) == (3000, NEVER)


def test_transitions_and_active():
    s = FaultSchedule([Fault("drop-link", at=0.002, duration=0.003, link=(2, 3))], 0.001, IDS)
    assert [t.phase for k in range(10) for t in s.transitions(k)] == ["start", "end"]
    assert [k for k in range(10) if s.active(k)] == [2, 3, 4]


def test_sensing_cut_of_a_link_both_ways_or_one():
    both = FaultSchedule([Fault("drop-link", at=0.0, duration=1.0, link=(2, 3), layer="sensing")], 0.1, IDS)
    assert both.sensing_cut(0) == {(2, 3), (3, 2)} and both.sensing_cut(10) == frozenset()
    one = FaultSchedule([Fault("drop-link", at=0.0, duration=1.0, link=(2, 3), directed=True)], 0.1, IDS)
    assert one.sensing_cut(3) == {(2, 3)}
    comm = FaultSchedule([Fault("drop-link", at=0.0, duration=1.0, link=(2, 3), layer="comm")], 0.1, IDS)
    assert comm.sensing_cut(3) == frozenset()


def test_partition_cuts_every_pair_across():
    s = FaultSchedule([Fault("partition", at=0.0, duration=1.0, agents=(4, 5))], 0.1, IDS)
    cut = s.sensing_cut(0)
    assert (4, 1) in cut and (1, 4) in cut and (4, 5) not in cut and (2, 3) not in cut
    assert sensed(2, (1, 3), cut) == (1, 3) and sensed(4, (1, 5), cut) == (5,)


def test_killed_inside_the_window():
    s = FaultSchedule([Fault("kill", at=0.5, duration=0.2, agent=3, restart=True)], 0.1, IDS)
    assert [k for k in range(10) if 3 in s.killed(k)] == [5, 6]


def test_command_with_every_neighbour_sensed_is_the_unmasked_command_bit_for_bit():
    sc = load(SCENARIOS / "paper-fig4.toml")
    offsets = {a.id: np.array(a.offset, float) for a in sc.agents}
    m = build_model(sc.agent_params(2), offsets)
    rel, prox = np.array([[-0.6, 0.45], [0.7, 1.65]]), np.array([[0.1, 0.2]])
    a = command(m, 0.3, rel, prox, np.zeros((0, 2)))
    b = command(m, 0.3, rel, prox, np.zeros((0, 2)), sensed=(1, 3))
    assert all(np.array_equal(x, y) for x, y in zip(a[:5], b[:5]))


def test_a_cut_link_is_A_ij_zero_in_eq4_and_eq5_and_repulsion_still_acts():
    sc = load(SCENARIOS / "paper-fig4.toml")
    offsets = {a.id: np.array(a.offset, float) for a in sc.agents}
    m = build_model(sc.agent_params(2), offsets)  # agent 2 senses 1 and 3
    rel1, prox = np.array([[-0.6, 0.45]]), np.array([[0.1, 0.2]])
    got = command(m, 0.0, rel1, prox, np.zeros((0, 2)), sensed=(1,))
    # eq. (4)-(5) with N_2 = {1}: F_s = (s_1 - s_2) + (δ_2 - δ_1)
    np.testing.assert_allclose(got.F_s, rel1[0] + (np.array(sc.agent(2).offset) - sc.agent(1).offset))
    assert np.linalg.norm(got.f_a) > 0
