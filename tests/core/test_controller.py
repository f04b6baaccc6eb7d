"""`core.controller.command`, the shipped law with Algorithm 2 and Sec. 3.4 in it: the
hold of u^o_i and of the course, the sin φ division, the smoothed velocity Ω_i is taken
on and Δ_ii of eq. (12). Hand-computed single steps, then closed loops through `command`
and `velocity_estimate` as `core.step` runs them."""

import numpy as np
import pytest

from formation_swarm.core import avoidance, laws
from formation_swarm.core.controller import AgentParams, build_model, velocity_estimate
from tests.core.percepts import command_at as command

R, EPS, EPS1 = 0.25, 0.125, 0.02
ALPHA, BETA, DT = 1.0, 1.0, 1e-3


def params(neighbours=(1,), offset=(0.0, 0.0), law="eq6", beta=BETA) -> AgentParams:
    law_params = {"alpha": ALPHA, "beta": beta, "eps": EPS, "eps1": EPS1, "lookahead": 1.0}
    return AgentParams(id=9, law=getattr(laws, law), law_params=law_params, law_name=law, d=0.5,
                       dt=DT, offset=np.array(offset, float), neighbours=tuple(neighbours), senses_me=(),
                       comm=(), rounds=1, retry_steps=1)


def model(neighbours=(1,), offsets=None, **kw):
    p = params(neighbours, **kw)
    offsets = offsets or {j: np.zeros(2) for j in neighbours}
    return build_model(p, offsets)


NONE = np.zeros((0, 2))


def step(m, rel_neighbours, circles, radii, velocities, v_est, hold=None):
    return command(m, 0.0, np.asarray(rel_neighbours, float), NONE, NONE, np.asarray(circles, float),
                   np.asarray(radii, float), np.asarray(velocities, float), np.asarray(v_est, float), hold)


# --------------------------------------------------------------------------- single steps


def test_omega_is_taken_on_the_smoothed_velocity_not_on_the_command():
    m = model()
    # The neighbour (the target) is straight ahead along +x: the command points along +x,
    # at a circle 0.5 ahead; the smoothed velocity points along +y, away from it.
    circle = [[0.5, 0.0]]
    t = step(m, [[1.0, 0.0]], circle, [R], [[0.0, 0.0]], v_est=[0.0, 1.0])
    assert not t.omega
    # and the other way round: the command points along +y, the course at the circle
    t = step(m, [[0.0, 1.0]], circle, [R], [[0.0, 0.0]], v_est=[1.0, 0.0])
    assert t.omega
    np.testing.assert_allclose(t.u_o, [0.0, R + EPS1])  # centre on the ray: the +90° side


def test_eq12_weights_u_o_by_the_out_degree_delta_ii():
    # Two neighbours, both at +x 0.3: F_s = (0.6, 0); the circle on the course, u^o = (0, r + ε_1)
    m = model(neighbours=(1, 2))
    t = step(m, [[0.3, 0.0], [0.3, 0.0]], [[0.5, 0.0]], [R], [[0.0, 0.0]], v_est=[1.0, 0.0])
    assert t.omega
    G = np.array([0.6, 0.0]) + 2.0 * np.array([0.0, R + EPS1])  # Δ_ii = 2
    np.testing.assert_allclose(t.v, ALPHA * G + BETA * np.sign(G))


def test_a_held_u_o_is_kept_while_a_smaller_one_is_computed_now():
    m = model()
    # The agent has already moved sideways: its course now passes 0.2 from the centre, so
    # eq. (11) still flags it but u^o now would be r - 0.2 + ε_1 = 0.07; held: 0.27.
    held = np.array([[0.0, 0.27], [1.0, 0.0]])
    t = step(m, [[1.0, 0.0]], [[0.6, -0.2]], [R], [[0.0, 0.0]], v_est=[1.0, 0.0], hold=held)
    assert t.omega
    np.testing.assert_array_equal(t.u_o, held[0])
    np.testing.assert_array_equal(t.hold, held)
    # Beside the circle (abeam: eq. 11 alone says 0), the held course still passes within
    # r + ε of the centre, which is not yet behind: Ω_i stays 1 with the held u^o.
    t = step(m, [[1.0, 0.0]], [[0.0, -0.3]], [R], [[0.0, 0.0]], v_est=[1.0, 0.0], hold=held)
    assert t.omega
    np.testing.assert_array_equal(t.u_o, held[0])
    # without the hold, abeam is no collision course
    assert not step(m, [[1.0, 0.0]], [[0.0, -0.3]], [R], [[0.0, 0.0]], v_est=[1.0, 0.0]).omega


def test_moving_u_o_is_divided_by_sin_phi():
    # Agent at 1 m/s along +x, obstacle at 1 m/s along +y, timed to meet at P = (0.6, 0):
    # the relative motion is (1, -1), φ = 45°, sin φ = 1/√2. The closest approach is 0: miss = 0.
    m = model()
    c, v_o = np.array([0.6, -0.6]), np.array([0.0, 1.0])
    pred = avoidance.crossing_prediction(c, v_o, np.array([1.0, 0.0]), R, EPS)
    assert pred.case == 2 and pred.miss == pytest.approx(0.0, abs=1e-12)
    t = step(m, [[1.0, 0.0]], [c], [R], [v_o], v_est=[1.0, 0.0])
    assert t.omega
    np.testing.assert_allclose(t.u_o, [-(R + EPS) * np.sqrt(2), 0.0])  # (r + ε - 0) / sin 45°, slow down


def test_moving_hold_ends_when_the_circle_can_only_cross_behind_the_agent():
    m = model()
    held = np.array([[0.5, 0.0], [1.0, 0.0]])  # case 1: speeding up along +x
    # The circle is still below the course line (it has not crossed it), but 2 m behind:
    # no crossing ahead is possible any more (issue 9, bug 2).
    t = step(m, [[1.0, 0.0]], [[-2.0, -0.5]], [R], [[0.0, 1.0]], v_est=[1.0, 0.0], hold=held)
    assert not t.omega
    # just beside the agent, it can still cross the line within r + ε of it: held
    t = step(m, [[1.0, 0.0]], [[-0.2, -0.5]], [R], [[0.0, 1.0]], v_est=[1.0, 0.0], hold=held)
    assert t.omega
    np.testing.assert_array_equal(t.u_o, held[0])
    # ahead, moving towards the line: held; having crossed it entirely: not
    assert step(m, [[1.0, 0.0]], [[1.5, -0.5]], [R], [[0.0, 1.0]], v_est=[1.0, 0.0], hold=held).omega
    assert not step(m, [[1.0, 0.0]], [[1.5, 0.4]], [R], [[0.0, 1.0]], v_est=[1.0, 0.0], hold=held).omega


def test_crossing_ahead_by_hand():
    band = R + EPS
    h = np.array([2.0, 0.0])
    # moving obliquely forward along the course: behind now, but within the band ahead of -band later
    assert avoidance.crossing_ahead(np.array([-0.5, -0.5]), np.array([1.0, 1.0]), h, band)
    # the same backwards: behind and moving further behind
    assert not avoidance.crossing_ahead(np.array([-0.5, -0.5]), np.array([-1.0, 1.0]), h, band)
    # parallel to the course: never crosses it
    assert not avoidance.crossing_ahead(np.array([1.0, -0.5]), np.array([1.0, 0.0]), h, band)


# --------------------------------------------------------------------------- closed loops


def _loop(circle, v_o, steps, leader_v=(1.0, 0.0), evade=True, beta=BETA):
    """A follower with offset (0, -1) below a leader moving at leader_v along y = 1; a
    circle starting at `circle` moving at v_o. Runs `command` and `velocity_estimate`
    as `core.step` does; returns the closest distance to the centre and whether it evaded."""
    leader_v = np.array(leader_v, float)
    m = model(offsets={1: np.array([0.0, 1.0])}, offset=(0.0, 0.0), beta=beta)
    s, lead, c = np.zeros(2), np.array([0.0, 1.0]), np.array(circle, float)
    v_est, hold, evaded, dmin = leader_v.copy(), None, False, np.inf
    for _ in range(steps):
        circles = (c - s)[None, :] if evade else np.zeros((0, 2))
        t = command(m, 0.0, (lead - s)[None, :], NONE, NONE, circles, np.array([R]),
                    np.asarray(v_o, float)[None, :], v_est, hold)
        evaded |= t.omega
        hold = t.hold
        v_est = velocity_estimate(v_est, t.v, DT)
        s, lead, c = s + DT * t.v, lead + DT * leader_v, c + DT * np.asarray(v_o, float)
        dmin = min(dmin, float(np.linalg.norm(s - c)))
    return dmin, evaded, s


@pytest.mark.parametrize("cy", [-0.1, 0.0, 0.1])
def test_the_shipped_law_takes_a_follower_around_a_stationary_circle(cy):
    assert _loop([2.0, cy], [0.0, 0.0], 4000, evade=False)[0] < R  # its path goes through
    dmin, evaded, s = _loop([2.0, cy], [0.0, 0.0], 4000)
    assert evaded and dmin > R and s[0] > 3.0


@pytest.mark.parametrize("oy", [-2.9, -3.0, -3.1])
def test_the_shipped_law_lets_a_crossing_moving_circle_pass(oy):
    # perpendicular paths at equal speeds, timed so that the centre reaches P = (3, 0) at t ≈ 3 s
    assert _loop([3.0, oy], [0.0, 1.0], 6000, evade=False)[0] < R
    dmin, evaded, _ = _loop([3.0, oy], [0.0, 1.0], 6000)
    assert evaded and dmin > R


def test_without_beta_the_same_evasion_enters_the_circle():
    # Eq. (12) with β = 0 is α(F_s + Δ_ii u^o): the agent approaches its shifted target
    # only exponentially (and lags the leader by |f|/α), so it reaches the circle before
    # it is out of the way. The scheme's safety rests on β (docs/obstacles-and-agreement.md).
    assert _loop([2.0, 0.0], [0.0, 0.0], 4000)[0] > R
    dmin, evaded, _ = _loop([2.0, 0.0], [0.0, 0.0], 4000, beta=0.0)
    assert evaded and dmin < R
