import numpy as np

from formation_swarm.core import geometry, laws, metrics
from formation_swarm.core.kinematics import (
    NO_PASSAGES,
    clip_speed,
    euler_step,
    gather,
    neighbour_index,
    obstacles_at,
    passage_rows,
    sense,
    sense_around,
)
from formation_swarm.scenario.model import Obstacle, Passage


def test_euler_step_is_s_plus_dt_v():
    s = np.array([[0.0, 1.0], [2.0, 3.0]])
    v = np.array([[1.0, -1.0], [0.5, 0.0]])
    np.testing.assert_array_equal(euler_step(s, v, 0.1), s + 0.1 * v)


def test_sense_gives_relative_positions_of_neighbours_and_agents_within_d():
    s = np.array([[0.0, 0.0], [1.0, 0.0], [0.3, 0.0], [0.0, -0.4], [5.0, 5.0]])
    seen = sense(s, 0, np.array([1, 4]), d=0.5)
    np.testing.assert_array_equal(seen.rel_neighbours, [[1.0, 0.0], [5.0, 5.0]])
    assert seen.proximity == (2, 3)  # never the agent itself, never the far ones
    np.testing.assert_array_equal(seen.rel_proximity, [[0.3, 0.0], [0.0, -0.4]])
    assert seen.rel_obstacles.shape == (0, 2)


def test_formation_error_is_zero_at_the_desired_shape_and_sums_edge_norms():
    delta = np.array([[0.0, 0.0], [1.0, 1.0], [-1.0, 1.0]])
    s = delta + np.array([4.0, -2.0])
    edges = np.array([[1, 0], [2, 0], [1, 2]])
    assert metrics.formation_error(s, delta, edges) == 0.0
    s2 = s.copy()
    s2[1] += [0.3, 0.4]  # agent 1 off by 0.5: two edges touch it
    assert np.isclose(metrics.formation_error(s2, delta, edges), 1.0)


def test_min_distance_names_the_pair():
    s = np.array([[0.0, 0.0], [3.0, 0.0], [3.0, 0.5]])
    assert metrics.min_distance(s) == (0.5, 1, 2)


def test_convergence_time_is_the_last_entry_into_the_band():
    t = np.arange(6) * 0.1
    err = np.array([5.0, 0.01, 2.0, 0.01, 0.02, 0.0])
    assert metrics.convergence_time(t, err, band=0.05) == 0.30000000000000004
    assert metrics.convergence_time(t, np.array([5.0] * 6), band=0.05) is None


def test_gather_and_sense_around_equal_sense_for_every_agent_to_the_last_bit():
    rng = np.random.default_rng(5)
    circle = Obstacle(shape="circle", convex=True, center=(0.3, 0.0), radius=0.2, velocity=(0.1, 0.0))
    polygon = Obstacle(shape="polygon", convex=False, velocity=(0.0, 0.0), vertices=((-1.0, -1.0), (-0.5, -1.0), (-0.5, -0.5), (-0.8, -0.8), (-1.0, -0.5)))
    square = Obstacle(shape="polygon", convex=True, velocity=(0.0, 0.0), vertices=((-0.2, 0.4), (0.2, 0.4), (0.2, 0.8), (-0.2, 0.8)))
    ball = Obstacle(shape="sphere", convex=True, center=(0.0, 0.0, 0.3), radius=0.3, velocity=(0.0, 0.0, 0.0))
    passages = passage_rows([Passage(center=(0.5, 0.5), axis=(1.0, 1.0), length=1.0, width=0.6)])
    worlds = {2: [((), NO_PASSAGES), (obstacles_at([circle, polygon, square], 0.4), passages)],
              3: [((), NO_PASSAGES), (obstacles_at([ball], 0.0), NO_PASSAGES)]}
    mirrored = 0
    for n, m in ((5, 2), (50, 2), (7, 3)):
        for obstacles, rows in worlds[m]:
            for s in rng.normal(size=(10, n, m)) * 0.6:
                # 0 to 3 neighbours each (a leader senses none), any order of rows
                nb = [np.sort(rng.choice(n, rng.integers(0, 4), replace=False)) for _ in range(n)]
                g = gather(s, neighbour_index(nb), 0.5)
                for i, around in enumerate(sense_around(s, obstacles, 0.8, rows)):
                    want = sense(s, i, nb[i], 0.5, obstacles, 0.8, rows)
                    # inside a convex obstacle the repulsion point is mirrored (away from the centre)
                    mirrored += sum(geometry.signed_distance(s[i], ob.shape, ob.center, ob.radius, ob.vertices) < 0
                                    for ob in obstacles if ob.convex)
                    a, b = g.near_ends[i], g.near_ends[i + 1]
                    assert tuple(g.near[a:b]) == want.proximity
                    got = (g.rel_neighbours[g.ends[i]:g.ends[i + 1]], g.rel_near[a:b], *around)
                    for x, y in zip(got, (want.rel_neighbours, *want[2:])):
                        assert x.shape == y.shape
                        np.testing.assert_array_equal(x, y)
    assert mirrored > 20  # agents inside the circle, the square and the ball were among them


def _one_at_a_time(p, obstacles, sensing_range, passages):
    """What an agent at p senses of obstacles and passages, one obstacle at a time from
    geometry's functions for one point (the definition `sense_around` batches)."""
    m = len(p)
    points, circles, radii, velocities, seen = [], [], [], [], []
    for ob in obstacles:
        if ob.convex:
            if ob.shape == "polygon":
                q = geometry.closest_point_polygon(p, ob.vertices)
            else:
                q = geometry.closest_point_circle(p, ob.center, ob.radius)
            if geometry.signed_distance(p, ob.shape, ob.center, ob.radius, ob.vertices) < 0:
                q = 2.0 * p - q
            if np.sqrt((q - p) @ (q - p)) <= sensing_range:
                points.append(q - p)
        elif np.sqrt((ob.enclosing_center - p) @ (ob.enclosing_center - p)) - ob.enclosing_radius <= sensing_range:
            circles.append(ob.enclosing_center - p)
            radii.append(ob.enclosing_radius)
            velocities.append(ob.velocity)
    for row in passages:
        rel = row[1:3] - p
        along = max(0.0, abs(float(rel @ row[3:5])) - 0.5 * row[5])
        across = max(0.0, abs(float(rel @ np.array([-row[4], row[3]]))) - 0.5 * row[6])
        if np.hypot(along, across) <= sensing_range:
            seen.append([row[0], *rel, *row[3:]])
    return (np.array(points, float).reshape(-1, m), np.array(circles, float).reshape(-1, m), np.array(radii, float),
            np.array(velocities, float).reshape(-1, m), np.array(seen, float).reshape(-1, 8))


def test_sense_around_equals_one_agent_and_one_obstacle_at_a_time_to_the_last_bit():
    rng = np.random.default_rng(8)
    wall = ((0.5, -1.0), (1.5, -1.0), (1.5, -0.8), (0.5, -0.8))
    obstacles = {
        2: [Obstacle(shape="circle", convex=True, center=(0.3, 0.0), radius=0.2, velocity=(0.1, 0.0)),
            Obstacle(shape="polygon", convex=True, velocity=(0.0, 0.0), vertices=wall),
            Obstacle(shape="circle", convex=False, center=(-0.4, 0.6), radius=0.3, velocity=(0.0, -0.2)),
            Obstacle(shape="circle", convex=True, center=(-0.6, -0.3), radius=0.25, velocity=(0.0, 0.0)),
            Obstacle(shape="polygon", convex=True, velocity=(0.0, 0.0),
                     vertices=tuple((x, y + 1.9) for x, y in wall)),  # a passage's other wall: batched with the first
            Obstacle(shape="polygon", convex=True, velocity=(0.05, 0.0),
                     vertices=((-1.2, 0.9), (-0.9, 0.9), (-1.05, 1.2))),  # three vertices: a batch of its own
            Obstacle(shape="polygon", convex=False, velocity=(0.0, 0.0),
                     vertices=((-1.0, -1.0), (-0.5, -1.0), (-0.5, -0.5), (-0.8, -0.8), (-1.0, -0.5)))],
        3: [Obstacle(shape="sphere", convex=True, center=(0.0, 0.0, 0.3), radius=0.3, velocity=(0.0, 0.0, 0.0)),
            Obstacle(shape="sphere", convex=True, center=(0.5, -0.2, 0.0), radius=0.2, velocity=(0.0, 0.1, 0.0)),
            Obstacle(shape="sphere", convex=False, center=(-0.5, 0.2, 0.1), radius=0.3, velocity=(0.0, 0.0, 0.0))]}
    passages = {2: passage_rows([Passage(center=(0.5, 0.5), axis=(1.0, 1.0), length=1.0, width=0.6),
                                 Passage(center=(-0.5, 0.0), axis=(0.0, 1.0), length=0.8, width=0.4)]),
                3: NO_PASSAGES}
    kinds = {"mirrored": 0, "at a centre": 0, "partly seen": 0}
    for n, m in ((1, 2), (5, 2), (50, 2), (7, 3)):
        obs = obstacles_at(obstacles[m], 0.7)
        for s in rng.normal(size=(10, n, m)) * 0.7:
            s[0] = obs[0].center  # exactly at a circle's (sphere's) centre: its point along +x
            for i, got in enumerate(sense_around(s, obs, 0.8, passages[m])):
                want = _one_at_a_time(s[i], obs, 0.8, passages[m])
                for x, y in zip(got, want):
                    assert x.shape == y.shape
                    np.testing.assert_array_equal(x, y)
                inside = [geometry.signed_distance(s[i], o.shape, o.center, o.radius, o.vertices) < 0 for o in obs if o.convex]
                kinds["mirrored"] += sum(inside)
                kinds["at a centre"] += i == 0
                kinds["partly seen"] += 0 < len(got[0]) < sum(o.convex for o in obs)
    assert kinds["mirrored"] > 20 and kinds["partly seen"] > 100 and kinds["at a centre"] == 40


def test_batched_metrics_equal_the_per_step_ones_to_the_last_bit():
    rng = np.random.default_rng(6)
    for n, m in ((5, 2), (50, 2), (7, 3)):
        S = rng.normal(size=(40, n, m)) * 0.6
        S[3, 1] = S[3, 0]  # a collision: distance 0
        delta = rng.normal(size=(n, m))
        edges = np.array([[i, (i + 1) % n] for i in range(n)] + [[i, (i + 3) % n] for i in range(n)])
        value, a, b = metrics.min_distances(S)
        errors = metrics.formation_errors(S, delta, edges)
        seen = rng.normal(size=(len(edges), 2, m))  # each edge's offsets as its agent sees them (eq. 9-10)
        scaled = metrics.formation_errors(S, seen, edges)
        for k, s in enumerate(S):
            assert (value[k], a[k], b[k]) == metrics.min_distance(s)
            assert errors[k] == metrics.formation_error(s, delta, edges)
            assert scaled[k] == metrics.formation_error(s, seen, edges)


def test_clip_speed_scales_fast_rows_down_to_the_limit_keeping_their_direction():
    v = np.array([[3.0, 4.0], [0.3, 0.4], [0.0, 0.0], [-6.0, 8.0]])
    out, over = clip_speed(v, 1.0)
    assert over.tolist() == [True, False, False, True]
    np.testing.assert_allclose(out[[0, 3]], [[0.6, 0.8], [-0.6, 0.8]], rtol=1e-15)
    assert (out[[1, 2]] == v[[1, 2]]).all()
    assert (np.linalg.norm(out, axis=1) <= 1.0 * (1 + 1e-15)).all()


def test_clip_speed_without_a_limit_returns_the_very_same_array():
    v = np.array([[1e9, -1e9]])
    out, over = clip_speed(v, None)
    assert out is v and not over.any()


class _Ob:
    """A stationary obstacle with the interface `obstacles_at` reads (`scenario.Obstacle`)."""

    def __init__(self, shape, center=(), radius=0.0, vertices=()):
        self.shape, self.convex, self.radius = shape, True, radius
        self.center, self.vertices, self.velocity, self.moving = center, vertices, (0.0, 0.0), False

    def at(self, t):
        return np.array(self.center, float), np.array(self.vertices, float).reshape(-1, 2)


def test_repulsion_inside_a_convex_circle_pushes_out_along_the_shortest_way():
    # Agent 1 cm inside a circle of radius 0.1 centred at the origin, on the +x side: the
    # shortest way out is +x. Eq. (8) on the closest boundary point itself would push it
    # towards the centre (issue 9, bug 4).
    obs = obstacles_at([_Ob("circle", center=(0.0, 0.0), radius=0.1)], 0.0)
    s = np.array([[0.09, 0.0]])
    seen = sense(s, 0, np.array([], dtype=int), d=0.5, obstacles=obs)
    f = laws.f_o(seen.rel_obstacles, 0.5)
    assert f[0] > 90_000 and abs(f[1]) < 1e-9
    # the same magnitude as 1 cm outside, mirrored
    out = sense(np.array([[0.11, 0.0]]), 0, np.array([], dtype=int), d=0.5, obstacles=obs)
    np.testing.assert_allclose(f, laws.f_o(out.rel_obstacles, 0.5))


def test_repulsion_inside_a_convex_polygon_pushes_out_through_the_nearest_edge():
    # A wall 0.2 thick (y in [0, 0.2]); the agent is 0.05 in from its lower edge: out is -y.
    wall = _Ob("polygon", vertices=((0.0, 0.0), (2.0, 0.0), (2.0, 0.2), (0.0, 0.2)))
    obs = obstacles_at([wall], 0.0)
    seen = sense(np.array([[1.0, 0.05]]), 0, np.array([], dtype=int), d=0.5, obstacles=obs)
    f = laws.f_o(seen.rel_obstacles, 0.5)
    assert f[1] < 0 and abs(f[0]) < 1e-9
