import numpy as np
import pytest

from formation_swarm.core import geometry
from formation_swarm.core.kinematics import (
    obstacle_distance_rows,
    obstacle_distances,
    obstacles_at,
    passage_rows,
    sense,
)
from formation_swarm.scenario import Passage

SQUARE = np.array([[0.0, 0.0], [2.0, 0.0], [2.0, 2.0], [0.0, 2.0]])


def test_closest_point_circle_and_sphere():
    np.testing.assert_allclose(geometry.closest_point_circle(np.array([3.0, 4.0]), np.zeros(2), 1.0), [0.6, 0.8])
    np.testing.assert_allclose(geometry.closest_point_circle(np.array([0.0, 0.0, -2.0]), np.zeros(3), 0.5), [0, 0, -0.5])
    # from inside, still the boundary point on the ray from the centre
    np.testing.assert_allclose(geometry.closest_point_circle(np.array([0.1, 0.0]), np.zeros(2), 1.0), [1.0, 0.0])


@pytest.mark.parametrize("p, q", [
    ([1.0, -3.0], [1.0, 0.0]),    # below the bottom edge
    ([5.0, 5.0], [2.0, 2.0]),     # nearest to a corner
    ([-1.0, 1.5], [0.0, 1.5]),    # left of the left edge
    ([1.5, 1.0], [2.0, 1.0]),     # inside: the nearest edge is the right one (0.5 away)
])
def test_closest_point_polygon(p, q):
    np.testing.assert_allclose(geometry.closest_point_polygon(np.array(p), SQUARE), q)


def test_inside_and_signed_distance():
    assert geometry.inside_polygon(np.array([1.0, 1.0]), SQUARE)
    assert geometry.inside_polygon(np.array([2.0, 1.0]), SQUARE)  # on the boundary
    assert not geometry.inside_polygon(np.array([2.5, 1.0]), SQUARE)
    assert geometry.signed_distance(np.array([1.0, 1.5]), "polygon", None, 0.0, SQUARE) == pytest.approx(-0.5)
    assert geometry.signed_distance(np.array([3.0, 4.0]), "circle", np.zeros(2), 1.0, None) == pytest.approx(4.0)


U_SHAPE = np.array([[2.8, 0.8], [3.2, 0.8], [3.2, 1.2], [3.1, 1.2], [3.1, 0.9], [2.9, 0.9], [2.9, 1.2], [2.8, 1.2]])


def test_signed_distances_of_many_points_are_each_points_own():
    """The batch (the recorder's and the report's obstacle distances) against a point's
    closest boundary point and the even-odd rule, one point at a time: inside the U's
    arms, in its notch, outside, on the boundary and on a vertex."""
    rng = np.random.default_rng(3)
    points = np.vstack([np.array([3.0, 1.0]) + rng.normal(scale=0.3, size=(2000, 2)), U_SHAPE,
                        [[3.0, 0.8], [2.85, 1.0], [3.0, 1.05], [3.15, 1.1]]])
    got = geometry.signed_distances(points, "polygon", None, 0.0, U_SHAPE)
    for p, d in zip(points, got):
        q = geometry.closest_point_polygon(p, U_SHAPE)
        gap = np.linalg.norm(q - p)
        assert abs(d) == pytest.approx(gap, rel=1e-14, abs=1e-15)
        assert (d < 0) == (gap > 1e-12 and geometry.inside_polygon(p, U_SHAPE))
    assert (got < 0).sum() > 50 and (got > 0).sum() > 1000  # both sides were tried
    assert got[2000:2008].tolist() == [0.0] * 8  # the vertices themselves
    centre = np.array([1.0, -2.0, 0.5])
    balls = rng.normal(size=(500, 3))
    np.testing.assert_allclose(geometry.signed_distances(balls, "sphere", centre, 0.5, None),
                               [geometry.signed_distance(p, "sphere", centre, 0.5, None) for p in balls], rtol=1e-14)


def test_obstacle_distance_rows_follow_a_moving_obstacle():
    """Many steps at once equal each step's own `obstacle_distances` at that step's time,
    for an obstacle that moves and one that does not."""
    from formation_swarm.scenario import Obstacle
    obstacles = [Obstacle(shape="polygon", convex=False, vertices=tuple(map(tuple, U_SHAPE)), velocity=(-0.5, 0.25)),
                 Obstacle(shape="circle", convex=True, velocity=(0.0, 0.0), center=(1.0, 1.0), radius=0.3)]
    rng = np.random.default_rng(4)
    s = np.array([2.5, 1.0]) + rng.normal(scale=0.6, size=(300, 4, 2))
    t = np.arange(300) * 0.01
    rows = obstacle_distance_rows(s, obstacles, t)
    each = np.array([obstacle_distances(p, obstacles_at(obstacles, tk)) for p, tk in zip(s, t)])
    np.testing.assert_allclose(rows, each, rtol=1e-12, atol=1e-14)
    assert (np.sign(rows) == np.sign(each)).all() and (rows[:, :, 0] < 0).any()


def test_convexity_orientation_and_enclosing_circle():
    assert geometry.signed_area(SQUARE) == 4.0 and geometry.signed_area(SQUARE[::-1]) == -4.0
    assert geometry.is_convex(SQUARE)
    notch = np.array([[0.0, 0.0], [2.0, 0.0], [1.0, 0.5], [2.0, 2.0], [0.0, 2.0]])
    assert not geometry.is_convex(notch)
    c, r = geometry.enclosing_circle(SQUARE)
    np.testing.assert_allclose(c, [1.0, 1.0])
    assert r == pytest.approx(np.sqrt(2))
    assert all(np.linalg.norm(v - c) <= r + 1e-12 for v in notch)


def test_passage_walls_leave_the_free_width_between_them():
    walls = geometry.passage_walls(np.array([5.0, 0.0]), np.array([1.0, 0.0]), 2.0, 1.0, 0.2)
    ys = sorted((w[:, 1].min(), w[:, 1].max()) for w in walls)
    np.testing.assert_allclose(ys, [(-0.7, -0.5), (0.5, 0.7)])
    assert all(geometry.signed_area(w) > 0 for w in walls)
    assert all(w[:, 0].min() == 4.0 and w[:, 0].max() == 6.0 for w in walls)


def test_sense_reports_obstacles_in_range_only():
    class Ob:  # the fields sense() reads from scenario.Obstacle
        def __init__(self, shape, convex, center=(), radius=0.0, vertices=(), velocity=(0.0, 0.0)):
            self.shape, self.convex, self.center, self.radius = shape, convex, center, radius
            self.vertices, self.velocity, self.moving = vertices, velocity, any(velocity)

        def at(self, t):
            shift = np.array(self.velocity) * t
            return np.array(self.center or (0.0, 0.0)) + shift, np.array(self.vertices).reshape(-1, 2) + shift

    obs = obstacles_at([Ob("circle", True, (1.0, 0.0), 0.25), Ob("circle", False, (0.0, 1.0), 0.25, velocity=(1.0, 0.0)),
                        Ob("circle", True, (9.0, 0.0), 0.25)], t=0.0)
    s = np.zeros((1, 2))
    seen = sense(s, 0, np.array([], int), 0.5, obs, sensing_range=1.5)
    np.testing.assert_allclose(seen.rel_obstacles, [[0.75, 0.0]])  # the far convex one is out of range
    np.testing.assert_allclose(seen.rel_circles, [[0.0, 1.0]])
    np.testing.assert_allclose(seen.circle_radii, [0.25])
    np.testing.assert_allclose(seen.circle_velocities, [[1.0, 0.0]])
    np.testing.assert_allclose(obstacle_distances(s, obs), [[0.75, 0.75, 8.75]])


def test_sense_reports_a_passage_once_its_corridor_is_in_range():
    rows = passage_rows([Passage(center=(5.0, 0.0), axis=(2.0, 0.0), length=2.0, width=1.0)])
    np.testing.assert_allclose(rows, [[0, 5.0, 0.0, 1.0, 0.0, 2.0, 1.0, 0.0]])
    far = sense(np.array([[2.4, 0.0]]), 0, np.array([], int), 0.5, (), 1.5, rows)
    near = sense(np.array([[2.5, 0.0]]), 0, np.array([], int), 0.5, (), 1.5, rows)
    assert far.passages.shape == (0, 8)
    np.testing.assert_allclose(near.passages, [[0, 2.5, 0.0, 1.0, 0.0, 2.0, 1.0, 0.0]])


def test_segment_polygon_distance():
    a, b = np.array([-1.0, 3.0]), np.array([3.0, 3.0])
    assert geometry.segment_polygon_distance(a, b, SQUARE) == pytest.approx(1.0)
    assert geometry.segment_polygon_distance(np.array([-1.0, 1.0]), np.array([3.0, 1.0]), SQUARE) == 0.0
    assert geometry.segment_polygon_distance(np.array([3.0, -1.0]), np.array([5.0, 1.0]), SQUARE) == pytest.approx(np.sqrt(2))


def test_sense_gives_the_closest_point_of_a_sphere_in_3d():
    from formation_swarm.scenario import Obstacle

    obs = obstacles_at([Obstacle(shape="sphere", convex=True, velocity=(0.0, 0.0, 0.0), center=(0.0, 0.0, 2.0), radius=0.5)], 0.0)
    seen = sense(np.zeros((1, 3)), 0, np.array([], int), 0.5, obs, sensing_range=2.0)
    np.testing.assert_allclose(seen.rel_obstacles, [[0.0, 0.0, 1.5]])
