"""Sec. 3.3 (eq. 11, u^o_i, eq. 12) and Sec. 3.4 of the paper: hand-computed cases and closed loops."""

import numpy as np
import pytest

from formation_swarm.core import avoidance as av, laws

R, EPS, EPS1 = 0.25, 0.125, 0.02  # r_o, ε, ε_1 (m); 0.25 + 0.125 = 0.375 exactly in binary


# --------------------------------------------------------------------------- ray geometry


def test_ray_geometry_centre_ahead_beside_behind():
    s, v = np.array([1.0, 1.0]), np.array([2.0, 0.0])  # v̂ = (1, 0)
    # ahead: c - s = (3, 1): rho = 3, d = |1| = 1
    assert av.ray_geometry(s, v, [4.0, 2.0]) == (1.0, 3.0, True)
    # abeam: c - s = (0, 2): rho = 0, d = 2, not ahead (the agent is not closing on it)
    assert av.ray_geometry(s, v, [1.0, 3.0]) == (2.0, 0.0, False)
    # behind: c - s = (-3, 4): rho = -3; the ray's closest point is s itself, d = 5
    assert av.ray_geometry(s, v, [-2.0, 5.0]) == (5.0, -3.0, False)


def test_ray_geometry_oblique_batched_and_3d():
    # v̂ = (0.6, 0.8); c - s = (5, 0): rho = 3, perp = (5, 0) - 3 (0.6, 0.8) = (3.2, -2.4), d = 4
    g = av.ray_geometry(np.zeros(2), [3.0, 4.0], [[5.0, 0.0], [-5.0, 0.0]])
    np.testing.assert_allclose(g.d_ij, [4.0, 5.0])  # the second is behind: d = ||(-5, 0)||
    np.testing.assert_allclose(g.rho, [3.0, -3.0])
    np.testing.assert_array_equal(g.ahead, [True, False])
    # 3D: v̂ = z, c = (3, 4, 12): rho = 12, d = sqrt(9 + 16) = 5
    d, rho, ahead = av.ray_geometry(np.zeros(3), [0.0, 0.0, 2.0], [3.0, 4.0, 12.0])
    assert (d, rho, ahead) == (5.0, 12.0, True)


def test_ray_geometry_without_velocity_has_no_ray():
    # v = 0: d is the distance to the centre, rho = 0, never ahead
    assert av.ray_geometry(np.zeros(2), np.zeros(2), [3.0, 4.0]) == (5.0, 0.0, False)


def test_ray_geometry_rejects_mismatched_dimensions():
    with pytest.raises(ValueError, match="c_o"):
        av.ray_geometry(np.zeros(2), [1.0, 0.0], [1.0, 2.0, 3.0])
    with pytest.raises(ValueError, match="v_i"):
        av.ray_geometry(np.zeros(2), [1.0, 0.0, 0.0], [1.0, 2.0])


# --------------------------------------------------------------------------- eq. (11)


def test_omega_is_inclusive_at_d_equal_r_plus_eps():
    v = np.array([1.0, 0.0])
    # centre (0.5, 0.375): d = 0.375 = r + ε exactly, rho = 0.5 <= d = 1
    assert av.collision_course(v, [[0.5, 0.375]], [R], EPS, 1.0) == (True, 0)
    assert av.collision_course(v, [[0.5, 0.375 + 1e-9]], [R], EPS, 1.0) == (False, -1)


def test_omega_is_inclusive_at_rho_equal_d():
    v = np.array([2.0, 0.0])
    assert av.collision_course(v, [[1.0, 0.0]], [R], EPS, 1.0) == (True, 0)  # rho = 1 = d
    assert av.collision_course(v, [[1.0 + 1e-9, 0.0]], [R], EPS, 1.0) == (False, -1)


def test_omega_ignores_centres_behind_and_agents_at_rest():
    # centre behind at distance 0.1 < r: the agent is inside the inflated circle but leaving
    assert av.collision_course([1.0, 0.0], [[-0.1, 0.0]], [R], EPS, 1.0) == (False, -1)
    assert av.collision_course([0.0, 0.0], [[0.3, 0.0]], [R], EPS, 1.0) == (False, -1)
    assert av.collision_course([1.0, 0.0], np.zeros((0, 2)), np.zeros(0), EPS, 1.0) == (False, -1)


def test_omega_picks_the_nearest_triggering_obstacle_along_track():
    rel = [[3.0, 0.1],   # d = 0.1, rho = 3: triggers
           [2.0, 0.2],   # d = 0.2, rho = 2: triggers, nearest along-track
           [1.0, 2.0],   # d = 2 > 0.375: does not trigger, although nearest
           [5.0, 0.0]]   # rho = 5 > d = 4: does not trigger
    assert av.collision_course([1.0, 0.0], rel, [R] * 4, EPS, 4.0) == (True, 1)


def test_omega_rejects_inputs_that_would_broadcast_silently():
    with pytest.raises(ValueError, match="radii"):
        av.collision_course([1.0, 0.0], [[1.0, 0.0], [2.0, 0.0]], [R], EPS, 1.0)
    with pytest.raises(ValueError, match="radii"):
        av.collision_course([1.0, 0.0], [[1.0, 0.0]], [-R], EPS, 1.0)
    with pytest.raises(ValueError, match="rel_centres"):
        av.collision_course([1.0, 0.0], [[1.0, 0.0, 0.0]], [R], EPS, 1.0)
    with pytest.raises(ValueError, match="^lookahead:"):
        av.collision_course([1.0, 0.0], [[1.0, 0.0]], [R], EPS, 0.0)


# --------------------------------------------------------------------------- u^o_i


def test_u_o_is_perpendicular_with_magnitude_r_minus_d_plus_eps1_away_from_centre():
    v, rel = np.array([2.0, 0.0]), np.array([3.0, -0.1])
    # centre 0.1 below the ray: direction +y, magnitude 0.25 - 0.1 + 0.02 = 0.17
    u = av.u_o(v, rel, R, EPS1)
    np.testing.assert_allclose(u, [0.0, 0.17], atol=1e-15)
    # oblique: v̂ = (0.6, 0.8), c = (5, 0): perp = (3.2, -2.4), d = 4, away = (-0.8, 0.6);
    # r = 4.5, ε_1 = 0.25: magnitude 0.75, u = (-0.6, 0.45); u·v = -1.8 + 1.8 = 0
    u = av.u_o([3.0, 4.0], [5.0, 0.0], 4.5, 0.25)
    np.testing.assert_allclose(u, [-0.6, 0.45], atol=1e-12)
    assert abs(u @ [3.0, 4.0]) < 1e-12
    assert u @ [3.2, -2.4] < 0  # away from the centre's perpendicular offset from the ray


def test_u_o_on_the_ray_swerves_to_v_rotated_plus_90_degrees():
    # d = 0: magnitude r + ε_1 = 0.27 along R(+90°) v̂
    np.testing.assert_allclose(av.u_o([1.0, 0.0], [2.0, 0.0], R, EPS1), [0.0, 0.27])
    np.testing.assert_allclose(av.u_o([0.0, -3.0], [0.0, -2.0], R, EPS1), [0.27, 0.0], atol=1e-15)


def test_u_o_is_clipped_at_zero_and_zero_without_velocity():
    # d = 0.29 in (r + ε_1, r + ε]: Ω = 1 but r - d + ε_1 = -0.02 would point at the centre
    assert av.collision_course([1.0, 0.0], [[1.0, 0.29]], [R], EPS, 2.0).omega_flag
    np.testing.assert_array_equal(av.u_o([1.0, 0.0], [1.0, 0.29], R, EPS1), [0.0, 0.0])
    np.testing.assert_array_equal(av.u_o([0.0, 0.0], [1.0, 0.0], R, EPS1), [0.0, 0.0])


def test_u_o_in_3d():
    # centre 0.1 above the x axis: away is -z, magnitude 0.17
    np.testing.assert_allclose(av.u_o([1.0, 0.0, 0.0], [2.0, 0.0, 0.1], R, EPS1), [0.0, 0.0, -0.17], atol=1e-15)
    # v̂ = z, c = (3, 4, 10): perp = (3, 4, 0), d = 5, away = (-0.6, -0.8, 0); r = 5.5, ε_1 = 0.5 → 1
    np.testing.assert_allclose(av.u_o([0.0, 0.0, 1.0], [3.0, 4.0, 10.0], 5.5, 0.5), [-0.6, -0.8, 0.0])
    # on the ray: the basis axis least aligned with v̂, made perpendicular
    np.testing.assert_allclose(av.u_o([1.0, 0.0, 0.0], [2.0, 0.0, 0.0], R, EPS1), [0.0, 0.27, 0.0])
    np.testing.assert_allclose(av.u_o([0.0, 0.0, 3.0], [0.0, 0.0, 5.0], R, EPS1), [0.27, 0.0, 0.0])
    np.testing.assert_allclose(av.u_o([1.0, 1.0, 0.0], [2.0, 2.0, 0.0], R, EPS1), [0.0, 0.0, 0.27])
    u = av.u_o([1.0, 2.0, 2.0], [1.0, 2.0, 2.0], R, EPS1)  # least aligned: x; x - (1/3) v̂ ⊥ v
    assert abs(u @ [1.0, 2.0, 2.0]) < 1e-15 and np.isclose(np.linalg.norm(u), 0.27) and u[0] > 0


# --------------------------------------------------------------------------- eq. (12)


def test_eq12_has_plus_signs_per_coordinate():
    # G = F_s + Δ u = (1, -2) + 2 (0.25, 0.5) = (1.5, -1); α = 2, β = 3: (3 + 3, -2 - 3)
    v = av.evasive_velocity(np.array([1.0, -2.0]), 2.0, np.array([0.25, 0.5]), 2.0, 3.0)
    np.testing.assert_array_equal(v, [6.0, -5.0])
    # u^o can flip a coordinate's sign: G_x = 0.1 - 0.3 = -0.2 → -0.2 - 1; G_y = 0 → 0
    v = av.evasive_velocity(np.array([0.1, 0.0]), 1.0, np.array([-0.3, 0.0]), 1.0, 1.0)
    np.testing.assert_allclose(v, [-1.2, 0.0])
    # u^o = 0 is eq. (6)
    F = np.array([0.3, -0.7])
    np.testing.assert_array_equal(av.evasive_velocity(F, 3.0, np.zeros(2), 1.5, 2.0), laws.finite_time(F, 1.5, 2.0))
    with pytest.raises(ValueError, match="u_o"):
        av.evasive_velocity(F, 1.0, np.zeros(1), 1.0, 1.0)


# --------------------------------------------------------------------------- Sec. 3.4


def test_perpendicular_crossing_agent_first_is_case_1_speed_up():
    # agent at 0 along +x at 1 m/s; obstacle at (3, -3.25) along +y at 1 m/s; P = (3, 0)
    # t_agent = 3, τ = 3.25; at τ the agent is at (3.25, 0), the centre at P: gap = 0.25
    # closest approach: s - c = (-3, 3.25) + (1, -1) t, t* = (3 + 3.25)/2 = 3.125,
    # s - c = (0.125, 0.125), miss = 0.125 √2 ≈ 0.177 <= 0.375
    p = av.crossing_prediction([3.0, -3.25], [0.0, 1.0], [1.0, 0.0], R, EPS)
    assert p.crossing and p.possible and p.case == 1
    np.testing.assert_allclose([p.tau, p.t_agent, p.gap, p.t_closest, p.miss],
                               [3.25, 3.0, 0.25, 3.125, 0.125 * np.sqrt(2)])
    # u^o: (0.375 - 0.25) along +v̂ with the paper's gap
    np.testing.assert_allclose(av.u_o_moving([1.0, 0.0], p.case, p.gap, R, EPS), [0.125, 0.0])
    np.testing.assert_allclose(av.u_o_moving([2.0, 0.0], p.case, p.miss, R, EPS), [0.375 - p.miss, 0.0])


def test_perpendicular_crossing_obstacle_first_is_case_2_slow_down():
    # obstacle at (3, -2.75): τ = 2.75 < t_agent = 3; at τ the agent is at (2.75, 0): gap = 0.25
    p = av.crossing_prediction([3.0, -2.75], [0.0, 1.0], [1.0, 0.0], R, EPS)
    assert p.crossing and p.possible and p.case == 2
    np.testing.assert_allclose([p.tau, p.t_agent, p.gap], [2.75, 3.0, 0.25])
    np.testing.assert_allclose(av.u_o_moving([1.0, 0.0], p.case, p.gap, R, EPS), [-0.125, 0.0])


def test_closest_approach_catches_what_the_distance_at_tau_misses():
    # obstacle at (3, -3.5): τ = 3.5, gap = 0.5 > 0.375, but t* = (3 + 3.5)/2 = 3.25,
    # s - c = (0.25, 0.25), miss = 0.25 √2 ≈ 0.354 <= 0.375
    p = av.crossing_prediction([3.0, -3.5], [0.0, 1.0], [1.0, 0.0], R, EPS)
    assert p.gap == 0.5 and np.isclose(p.miss, 0.25 * np.sqrt(2))
    assert p.possible and p.case == 1


def test_parallel_paths_have_no_crossing():
    # same direction, 1 m aside: s - c = (0, -1) + (-1, 0) t, closest at t = 0, miss = 1
    p = av.crossing_prediction([0.0, 1.0], [2.0, 0.0], [1.0, 0.0], R, EPS)
    assert not p.crossing and np.isnan(p.tau) and np.isnan(p.gap)
    assert (p.t_closest, p.miss, p.possible, p.case) == (0.0, 1.0, False, 0)
    # head-on on the same line: a threat (miss 0 at t = 5/2) that Sec. 3.4 does not cover
    p = av.crossing_prediction([5.0, 0.0], [-1.0, 0.0], [1.0, 0.0], R, EPS)
    assert not p.crossing and p.possible and p.case == 0 and (p.t_closest, p.miss) == (2.5, 0.0)
    np.testing.assert_array_equal(av.u_o_moving([1.0, 0.0], p.case, p.miss, R, EPS), [0.0, 0.0])
    # a stationary obstacle has no path: Sec. 3.3 applies (µ_j = 0)
    assert not av.crossing_prediction([1.0, 0.0], [0.0, 0.0], [1.0, 0.0], R, EPS).crossing


def test_crossing_in_the_past_is_no_threat():
    # the obstacle crossed the agent's path 1 s ago: centre (3, 1) moving +y, τ = -1;
    # s - c = (-3, -1) + (1, -1) t, t* = (3 - 1)/2 = 1, s - c = (-2, -2), miss = 2√2
    p = av.crossing_prediction([3.0, 1.0], [0.0, 1.0], [1.0, 0.0], R, EPS)
    assert p.tau == -1.0 and np.isclose(p.miss, 2 * np.sqrt(2)) and not p.possible and p.case == 0
    # both passed P = (-2, 0): t_agent = -2, τ = -1, separating: t* = 0, miss = √5
    p = av.crossing_prediction([-2.0, 1.0], [0.0, 1.0], [1.0, 0.0], R, EPS)
    assert (p.t_agent, p.tau, p.t_closest) == (-2.0, -1.0, 0.0) and np.isclose(p.miss, np.sqrt(5))
    assert not p.possible and p.case == 0


def test_crossing_in_3d_uses_the_closest_points_of_skew_paths():
    # as the case-1 example, with the obstacle 0.1 above the agent's plane:
    # t_agent = 3, τ = 3.25; gap = ||(1, -1, 0) 3.25 - (3, -3.25, 0.1)|| = ||(0.25, 0, -0.1)||
    p = av.crossing_prediction([3.0, -3.25, 0.1], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0], R, EPS)
    np.testing.assert_allclose([p.t_agent, p.tau, p.gap], [3.0, 3.25, np.sqrt(0.0725)])
    assert p.case == 1
    np.testing.assert_allclose(av.u_o_moving([0.0, 0.0, 2.0], 2, 0.3, R, EPS), [0.0, 0.0, -0.075])


def test_front_half_is_the_agent_reaching_p_first_for_any_crossing_angle():
    rng = np.random.default_rng(7)
    for _ in range(200):
        w, v_o, v_i = rng.normal(size=(3, 2))
        p = av.crossing_prediction(w, v_o, v_i, 100.0, 0.0)  # huge radius: always a threat
        P_agent, P_obst = v_i * p.t_agent, w + v_o * p.tau
        np.testing.assert_allclose(P_agent, P_obst, atol=1e-8)  # one crossing point
        # at t_agent the vector from the centre to the agent has a positive v_o-component
        # exactly in case 1: the agent is in front of the obstacle
        ahead_of_obstacle = (P_agent - (w + v_o * p.t_agent)) @ v_o > 0
        assert p.case == (1 if ahead_of_obstacle else 2)


def test_threat_passed_when_the_distance_starts_to_increase():
    # d/dt ||c - s||^2 = 2 (c - s)·(v_o - v_i)
    assert av.threat_passed([1.0, 0.0], [1.0, 0.0], [0.0, 0.0])       # obstacle moving away
    assert not av.threat_passed([1.0, 0.0], [-1.0, 0.0], [0.0, 0.0])  # approaching
    assert not av.threat_passed([1.0, 0.0], [0.0, 1.0], [0.0, 0.0])   # at closest approach: 0
    assert av.threat_passed([1.0, 0.0, 0.0], [0.0, 0.0, 0.0], [-1.0, 0.0, 0.0])
    with pytest.raises(ValueError, match="v_i"):
        av.threat_passed([1.0, 0.0], [0.0, 1.0], [0.0, 0.0, 0.0])
    with pytest.raises(ValueError, match="case"):
        av.u_o_moving([1.0, 0.0], 3, 0.1, R, EPS)


# --------------------------------------------------------------------------- closed loops

ALPHA, BETA, DELTA, DT = 1.0, 0.5, 1.0, 1e-3
F0 = np.array([0.5, 0.0])  # constant F_s: the commanded velocity α F0 + β sign(F0) = (1, 0) m/s


@pytest.mark.parametrize("cy", [-0.05, 0.0, 0.1, 0.2])
def test_agent_on_collision_course_never_enters_a_stationary_circle(cy):
    c, r, eps, eps1, d = np.array([2.0, cy]), 0.25, 0.05, 0.02, 1.0
    s = np.zeros(2)
    v = laws.finite_time(F0, ALPHA, BETA)
    assert abs(cy) < r  # without evasion the straight path y = 0 goes through the circle
    evading, closest = 0, np.inf
    for _ in range(4000):
        omega, j = av.collision_course(v, (c - s)[None, :], [r], eps, d)
        if omega:
            evading += 1
            v = av.evasive_velocity(F0, DELTA, av.u_o(v, c - s, r, eps1), ALPHA, BETA)
        else:
            v = laws.finite_time(F0, ALPHA, BETA)
        s = s + DT * v  # explicit Euler, s' = v
        closest = min(closest, float(np.linalg.norm(s - c)))
    assert evading > 0 and closest > r
    assert s[0] > c[0] + 1.0  # it got past
    if cy == 0.0:
        assert s[1] > 0  # the deterministic side: v̂ rotated by +90°


@pytest.mark.parametrize("oy, case", [(-3.1, 1), (-3.0, 2), (-2.9, 2)])
def test_agent_avoids_a_crossing_moving_circle(oy, case):
    # obstacle of radius 0.25 on a path perpendicular to the agent's, timed to collide:
    # it reaches P = (3, 0) at τ = -oy s, the agent at t = 3 s
    r, eps, v_o = 0.25, 0.05, np.array([0.0, 1.0])
    v_nominal = laws.finite_time(F0, ALPHA, BETA)

    def closest(avoid: bool) -> tuple[float, set]:
        s, c, v = np.zeros(2), np.array([3.0, oy]), v_nominal
        active, seen, dmin = 0, set(), np.inf
        for _ in range(6000):
            # predictions use the velocity the agent would have with u^o = 0 (Sec. 3.4)
            p = av.crossing_prediction(c - s, v_o, v_nominal, r, eps)
            if active == 2 and av.threat_passed(c - s, v_o, v):
                active = 0  # case 2 ends when the distance starts to increase
            elif p.possible and p.case:
                active = p.case if active != 2 else 2
            elif active == 1:
                active = 0  # case 1 ends when with u^o = 0 no collision is possible
            if avoid and active:
                seen.add(active)
                miss = p.miss if p.possible else r + eps
                v = av.evasive_velocity(F0, DELTA, av.u_o_moving(v_nominal, active, miss, r, eps), ALPHA, BETA)
            else:
                v = v_nominal
            s, c = s + DT * v, c + DT * v_o
            dmin = min(dmin, float(np.linalg.norm(s - c)))
        return dmin, seen

    assert closest(avoid=False)[0] < r
    dmin, seen = closest(avoid=True)
    assert dmin > r and seen == {case}
