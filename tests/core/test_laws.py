from dataclasses import replace

import numpy as np

from formation_swarm.core import laws, trajectory
from formation_swarm.core.controller import AgentParams, build_model
from formation_swarm.core.reference import run_reference
from formation_swarm.scenario import load
from tests.conftest import SCENARIOS
from tests.core.percepts import command_at as command


def test_u_sign_takes_follower_to_leader_plus_offset_not_its_mirror():
    # One follower sensing a static leader at the origin with offset δ = (1, -2).
    delta = np.array([1.0, -2.0])
    u = laws.u(np.ones(1), delta, np.zeros((1, 2)))
    x = np.array([0.3, 0.4])
    for _ in range(20000):
        F = laws.F_s(np.ones(1), (np.zeros(2) - x)[None, :], u)
        x = x + 1e-3 * laws.finite_time(F, 1.0, 3.0)
    assert np.abs(x - delta).max() < 0.01  # x_1 + δ
    assert np.abs(x + delta).max() > 1.0  # not the mirror x_1 - δ of the printed eq. (5)


def test_u_is_divided_by_sigma_eq9():
    u1 = laws.u(np.ones(2), np.array([2.0, 0.0]), np.array([[0.0, 0.0], [1.0, 1.0]]))
    u4 = laws.u(np.ones(2), np.array([2.0, 0.0]), np.array([[0.0, 0.0], [1.0, 1.0]]), sigma=4.0)
    np.testing.assert_array_equal(u1, [3.0, -1.0])
    np.testing.assert_array_equal(u4, u1 / 4.0)


def test_F_s_is_zero_exactly_at_the_desired_shape():
    s_i, s_j = np.array([3.0, 1.0]), np.array([[1.0, 1.0], [3.0, 4.0]])
    delta_i, delta_j = np.array([2.0, 0.0]), np.array([[0.0, 0.0], [2.0, 3.0]])
    u = laws.u(np.ones(2), delta_i, delta_j)
    np.testing.assert_allclose(laws.F_s(np.ones(2), s_j - s_i, u), 0.0, atol=1e-15)


def test_sign_is_applied_per_coordinate_in_3d():
    v = laws.finite_time(np.array([2.0, -0.5, 0.0]), alpha=1.5, beta=3.0)
    np.testing.assert_array_equal(v, [2 * 1.5 + 3.0, -0.5 * 1.5 - 3.0, 0.0])


def test_eq8_hand_computed_value_and_cutoff():
    d = 0.5
    # r = 0.25 on +x: f = (x_i - x_j)/r^4 (1/r^2 - 1/d^2) = -0.25/0.25^4 * (16 - 4) = -768
    np.testing.assert_allclose(laws.f_a(np.array([[0.25, 0.0]]), d), [-768.0, 0.0])
    # the same neighbour in 3D, along -z
    np.testing.assert_allclose(laws.f_a(np.array([[0.0, 0.0, -0.25]]), d), [0.0, 0.0, 768.0])
    # at and beyond d the repulsion is zero; two neighbours add up
    assert not laws.f_a(np.array([[0.5, 0.0], [0.0, 0.7]]), d).any()
    both = laws.f_a(np.array([[0.25, 0.0], [-0.25, 0.0]]), d)
    np.testing.assert_allclose(both, [0.0, 0.0], atol=1e-12)


def test_f_o_repels_from_the_closest_obstacle_point_like_f_a():
    rel = np.array([[0.1, 0.2]])
    np.testing.assert_array_equal(laws.f_o(rel, 0.5), laws.f_a(rel, 0.5))
    assert (laws.f_o(rel, 0.5) < 0).all()  # away from the point


def test_eq6_ignores_repulsion_and_eq7_adds_it():
    p = AgentParams(id=2, law=laws.eq6, law_params={"alpha": 1.0, "beta": 3.0, "eps": 0.05, "eps1": 0.02,
                                                    "lookahead": 1.0}, d=0.5, dt=0.01, offset=np.zeros(2),
                    neighbours=(1,), senses_me=(), comm=(), rounds=1, retry_steps=1)
    rel, near = np.array([[1.0, 0.0]]), np.array([[0.2, 0.0]])
    six = command(build_model(p, {1: np.zeros(2)}), 0.0, rel, near, np.zeros((0, 2)))
    seven = command(build_model(replace(p, law=laws.eq7), {1: np.zeros(2)}), 0.0, rel, near, np.zeros((0, 2)))
    np.testing.assert_array_equal(six.v, [1.0 + 3.0, 0.0])
    assert seven.f_a[0] < 0 and seven.v[0] < 0  # the near agent at +x wins over F_s
    np.testing.assert_array_equal(seven.v, laws.finite_time(seven.F_s + seven.f_a, 1.0, 3.0))


def test_closed_loop_is_translation_invariant(tmp_path):
    sc = load(SCENARIOS / "paper-fig4.toml")
    shift = np.array([12.5, -7.25])
    text = (SCENARIOS / "paper-fig4.toml").read_text()
    for a in sc.agents:
        old = f"start = [{a.start[0]}, {a.start[1]}]"
        assert old in text
        text = text.replace(old, f"start = [{a.start[0] + shift[0]}, {a.start[1] + shift[1]}]")
    (tmp_path / "shifted.toml").write_text(text)
    moved = load(tmp_path / "shifted.toml")
    a, b = run_reference(sc, steps=1500), run_reference(moved, steps=1500)
    np.testing.assert_allclose(b.s - shift, a.s, atol=1e-9)


def test_leader_commands_f_t_and_no_repulsion():
    sc = load(SCENARIOS / "paper-fig4.toml")
    model = build_model(sc.agent_params(sc.leader.id), {})
    near = np.array([[0.1, 0.0]])
    terms = command(model, 0.5, np.zeros((0, 2)), near, np.zeros((0, 2)))
    np.testing.assert_array_equal(terms.v, [1.0, np.cos(0.5)])
    assert not terms.f_a.any()


def test_waypoint_legs_at_constant_speed_then_stop():
    t_end, vel = trajectory.waypoint_legs(np.zeros(2), np.array([[3.0, 4.0], [3.0, 0.0]]), 2.0)
    np.testing.assert_allclose(t_end, [2.5, 4.5])
    np.testing.assert_allclose(trajectory.waypoint_velocity(1.0, t_end, vel), [1.2, 1.6])
    np.testing.assert_allclose(trajectory.waypoint_velocity(3.0, t_end, vel), [0.0, -2.0])
    np.testing.assert_array_equal(trajectory.waypoint_velocity(9.0, t_end, vel), [0.0, 0.0])
