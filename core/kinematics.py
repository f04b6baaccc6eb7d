"""Single-integrator kinematics (eq. 1) and what each agent can sense. Pure functions."""

from __future__ import annotations

import functools
import operator
from collections.abc import Sequence
from typing import NamedTuple

import numpy as np

from formation_swarm.core import geometry


def euler_step(s: np.ndarray, v: np.ndarray, dt: float) -> np.ndarray:
    """s(k+1) = s(k) + dt v(k), explicit Euler on eq. (1). s, v: (n, m)."""
    return s + dt * v


def clip_speed(v: np.ndarray, max_speed: float | None) -> tuple[np.ndarray, np.ndarray]:
    """A robot's actuator limit: each row of v (n, m) scaled down to the 2-norm
    `max_speed` (m/s) when it is faster, its direction kept. Returns the applied
    velocities and the rows that were clipped, (n,) bool. With no limit (None) v itself
    comes back, untouched, so that a run without a limit is bit-identical to one before
    limits existed."""
    if max_speed is None:
        return v, np.zeros(len(v), dtype=bool)
    speed = np.sqrt((v * v).sum(axis=1))
    over = speed > max_speed
    if not over.any():
        return v, over
    out = v.copy()
    out[over] *= (max_speed / speed[over])[:, None]
    return out, over


class ObstacleNow(NamedTuple):
    """One obstacle at the current time."""

    shape: str  # "circle", "sphere" or "polygon"
    convex: bool
    center: np.ndarray  # (m,)
    radius: float
    vertices: np.ndarray  # (k, 2) for a polygon
    velocity: np.ndarray  # (m,)
    enclosing_center: np.ndarray  # (m,): the circle a nonconvex obstacle is seen as
    enclosing_radius: float


def obstacles_at(obstacles, t: float) -> list[ObstacleNow]:
    """Every obstacle at time t; `obstacles` are `scenario.Obstacle`s (constant velocity).
    One that does not move is the same at every t: made once (the world asks every step)."""
    return [_obstacle_at(ob, t) if ob.moving else _standing(ob) for ob in obstacles]


def _obstacle_at(ob, t: float) -> ObstacleNow:
    center, vertices = ob.at(t)
    if ob.shape == "polygon":
        c, r = geometry.enclosing_circle(vertices)
    else:
        c, r = center, ob.radius
    return ObstacleNow(ob.shape, ob.convex, center, ob.radius, vertices, np.array(ob.velocity, float), c, r)


@functools.lru_cache(maxsize=256)
def _standing(ob) -> ObstacleNow:
    now = _obstacle_at(ob, 0.0)
    for part in (now.center, now.vertices, now.velocity, now.enclosing_center):
        part.flags.writeable = False  # shared by every step that asks
    return now


class Sensed(NamedTuple):
    """What one agent senses at one step, every position relative to the agent."""

    rel_neighbours: np.ndarray  # (k, m): s_j - s_i for j in N_i, sorted by id
    proximity: tuple[int, ...]  # indices (rows of s) of the agents within range d
    rel_proximity: np.ndarray  # (p, m)
    rel_obstacles: np.ndarray  # (q, m): o_ik - s_i, closest point of each convex obstacle in range
    # (mirrored through s_i when the agent is inside it: `repulsion_points`)
    rel_circles: np.ndarray  # (c, m): c_oj - s_i, centre of each nonconvex obstacle's circle in range
    circle_radii: np.ndarray  # (c,): r_oj
    circle_velocities: np.ndarray  # (c, m): v_oj (zero for stationary: µ_j = 0)
    passages: np.ndarray  # (p, 8): id, centre - s_i (2), unit axis (2), length, width, rotation


def passage_rows(passages) -> np.ndarray:
    """`scenario.Passage`s as rows [id, centre (2), unit axis (2), length, width, rotation]
    (`agreement.AUTO_ROTATION` for "auto")."""
    rows = []
    for k, ps in enumerate(passages):
        a = np.array(ps.axis, float)
        rows.append([k, *ps.center, *(a / np.linalg.norm(a)), ps.length, ps.width, ps.row_rotation])
    return np.array(rows, float).reshape(-1, 8)


def repulsion_points(s: np.ndarray, convex: list[ObstacleNow]) -> np.ndarray:
    """The point o_ik of each convex obstacle k that eq. (7)-(8) repel each agent i, a row
    of s (n, m), from: (n, k, m), each to the same bits as one agent and one obstacle at a
    time (the circles, and the polygons with the same number of vertices, a passage's two
    walls, go in one batch each: `geometry.closest_points_circles`, `closest_points_polygon`).

    Outside the obstacle: the closest point of its boundary (eq. 8). Inside it (the agent
    has crossed the boundary, e.g. by a step too large for the repulsion, see
    `core.stiffness`): that boundary point mirrored through p, p - (q - p). Eq. (8) pushes
    away from the point it is given; from the closest boundary point itself it would push
    an agent inside further in, towards the centre. From the mirror it pushes along the
    shortest way out, with the magnitude it has at the same distance outside (and, like
    eq. 8 everywhere, none deeper than d).
    """
    out = np.empty((len(s), len(convex), s.shape[1]))
    groups: dict[object, list[int]] = {}  # "round", or a polygon's number of vertices
    for k, ob in enumerate(convex):
        groups.setdefault(len(ob.vertices) if ob.shape == "polygon" else "round", []).append(k)
    for key, ks in groups.items():
        if key == "round":
            q, gap = geometry.closest_points_circles(s, np.array([convex[k].center for k in ks]),
                                                     np.array([convex[k].radius for k in ks]))
        else:
            q, gap = geometry.polygon_closest_and_signed(s, np.stack([convex[k].vertices for k in ks]))
        out[:, ks] = np.where((gap < 0)[..., None], 2.0 * s[:, None] - q, q)
    return out


NO_PASSAGES = np.zeros((0, 8))


def sense(s: np.ndarray, i: int, neighbours: np.ndarray, d: float,
          obstacles: Sequence[ObstacleNow] = (), sensing_range: float = np.inf,
          passages: np.ndarray = NO_PASSAGES) -> Sensed:
    """Agent i's sensing: relative positions of its out-neighbours, of every other agent
    within distance d (the proximity sensor that eq. (7)-(8) needs), and of the obstacles
    within `sensing_range`: the closest point of a convex one, the enclosing circle and
    velocity of a nonconvex one; and the passages (`passage_rows`) whose corridor is within
    range. Indices are rows of s."""
    rel = s - s[i]
    dist = np.sqrt((rel * rel).sum(axis=1))
    near = np.flatnonzero(dist <= d)
    near = near[near != i]
    return Sensed(rel[neighbours], tuple(int(j) for j in near), rel[near],
                  *sense_around(s[i:i + 1], obstacles, sensing_range, passages)[0])


class Gathered(NamedTuple):
    """The agent rows every agent senses, gathered for all agents at once (`gather`):
    agent r's out-neighbours are rows ends[r]:ends[r + 1] of `rel_neighbours`, and the
    agents within d of it are near[a:b] (rows of s), rel_near[a:b], with a, b =
    near_ends[r], near_ends[r + 1]."""

    rel_neighbours: np.ndarray  # (sum of |N_i|, m)
    ends: list[int]  # n + 1
    near: list[int]
    rel_near: np.ndarray  # (len(near), m)
    near_ends: list[int]  # n + 1


class NeighbourIndex(NamedTuple):
    """Which rows of s every agent senses, flat for `gather`: the pairs (rows[e], cols[e])
    of agent r are e in ends[r]:ends[r + 1]."""

    rows: np.ndarray  # (E,): the row of the agent that senses
    cols: np.ndarray  # (E,): the row it senses
    ends: list[int]  # n + 1


def neighbour_index(neighbours: list[np.ndarray]) -> NeighbourIndex:
    """From the rows of each agent's out-neighbours (`Scenario.neighbour_rows`)."""
    counts = [len(nb) for nb in neighbours]
    return NeighbourIndex(np.repeat(np.arange(len(neighbours)), counts),
                          np.concatenate([np.asarray(nb, dtype=np.intp) for nb in neighbours]),
                          [0, *np.cumsum(counts).tolist()])


def gather(s: np.ndarray, index: NeighbourIndex, d: float) -> Gathered:
    """The agent part of `sense` for every row of s at once: one (m, n, n) difference
    instead of n, and one gather of the rows every agent senses (`index`), by the same
    operations as `sense` (identical to the last bit). With `sense_around`, what the world
    sends every agent each step."""
    n = len(s)
    x = np.ascontiguousarray(s.T)
    near = geometry.coordinate_norms(x[:, None, :] - x[:, :, None]) <= d  # [i, j]: ||s_j - s_i|| <= d
    near.flat[:: n + 1] = False  # not itself
    rows, cols = np.nonzero(near)  # row-major: each agent's proximity ids in order
    rel_neighbours = s[index.cols] - s[index.rows]
    if not len(rows):  # no two agents within d: most steps of a formation
        return Gathered(rel_neighbours, index.ends, [], np.empty((0, s.shape[1])), [0] * (n + 1))
    return Gathered(rel_neighbours, index.ends, cols.tolist(), s[cols] - s[rows],
                    [0, *np.searchsorted(rows, np.arange(1, n + 1)).tolist()])


def sense_around(s: np.ndarray, obstacles: Sequence[ObstacleNow] = (), sensing_range: float = np.inf,
                 passages: np.ndarray = NO_PASSAGES) -> list[tuple[np.ndarray, ...]]:
    """The obstacle and passage part of `sense` (the last five fields of `Sensed`) for
    every row of s, all rows at once: the repulsion point of each convex obstacle within
    `sensing_range` (`repulsion_points`), the enclosing circle and velocity of each
    nonconvex one, the passages whose corridor is within range; each agent's rows in the
    order of `obstacles` and `passages`. An agent that senses none of a kind gets the
    same empty array as every other."""
    n, m = s.shape
    if not obstacles and not len(passages):  # one tuple of five empty arrays for all
        return [(np.zeros((0, m)), np.zeros((0, m)), np.zeros(0), np.zeros((0, m)), np.zeros((0, 8)))] * n
    nothing = [np.zeros((0, m))] * n
    points, circles, velocities, radii, rows = nothing, nothing, nothing, [np.zeros(0)] * n, [np.zeros((0, 8))] * n
    convex = [ob for ob in obstacles if ob.convex]
    other = [ob for ob in obstacles if not ob.convex]
    if convex:
        rel = repulsion_points(s, convex) - s[:, None]
        points = _seen(rel, np.sqrt(np.vecdot(rel, rel)) <= sensing_range)
    if other:
        rel = np.array([ob.enclosing_center for ob in other]) - s[:, None]
        r = np.array([ob.enclosing_radius for ob in other])
        seen = np.sqrt(np.vecdot(rel, rel)) - r <= sensing_range
        circles, radii = _seen(rel, seen), _seen(r, seen, shared=True)
        velocities = _seen(np.array([ob.velocity for ob in other]), seen, shared=True)
    if len(passages):
        rel = passages[:, 1:3] - s[:, None]
        along = np.vecdot(rel, passages[:, 3:5])
        across = np.vecdot(rel, np.stack([-passages[:, 4], passages[:, 3]], axis=1))
        gap_along = np.maximum(0.0, np.abs(along) - 0.5 * passages[:, 5])
        gap_across = np.maximum(0.0, np.abs(across) - 0.5 * passages[:, 6])
        out = np.empty((n, len(passages), 8))
        out[..., 0], out[..., 1:3], out[..., 3:] = passages[:, 0], rel, passages[:, 3:]
        rows = _seen(out, np.hypot(gap_along, gap_across) <= sensing_range)
    # An agent whose five arrays are the one before's gets the same tuple: the world's
    # encoder packs it once (`bus.wire.encode_sensings`).
    around: list[tuple[np.ndarray, ...]] = []
    last: tuple[np.ndarray, ...] | None = None
    for agent in zip(points, circles, radii, velocities, rows):
        last = last if last is not None and all(map(operator.is_, agent, last)) else agent
        around.append(last)
    return around


def _seen(values: np.ndarray, seen: np.ndarray, shared: bool = False) -> list[np.ndarray]:
    """Each agent's rows of values (n, q, ...), or of values (q, ...) the same for every
    agent when `shared`: those of the q it senses (seen (n, q))."""
    q = seen.shape[1]
    empty = np.zeros((0,) + values.shape[1 if shared else 2:])
    out = []
    for r, count in enumerate(seen.sum(axis=1).tolist()):
        row = values if shared else values[r]
        out.append(row if count == q else empty if count == 0 else row[seen[r]])
    return out


def obstacle_distances(s: np.ndarray, obstacles: list[ObstacleNow]) -> np.ndarray:
    """Signed distance of every agent to every obstacle's boundary, (n, o); negative inside."""
    out = np.empty((len(s), len(obstacles)))
    for k, ob in enumerate(obstacles):
        out[:, k] = geometry.signed_distances(s, ob.shape, ob.center, ob.radius, ob.vertices)
    return out


def obstacle_distance_rows(s: np.ndarray, obstacles, t: np.ndarray) -> np.ndarray:
    """`obstacle_distances` of many steps at once: s (rows, n, m) at times t (rows,), the
    `scenario.Obstacle`s as `obstacles_at` takes them; (rows, n, o). An obstacle moves
    without turning, so each row's agents are moved back by its shift instead."""
    rows, n, m = s.shape
    out = np.empty((rows, n, len(obstacles)))
    for k, ob in enumerate(obstacles):
        center, vertices = ob.at(0.0)
        back = s - (np.asarray(ob.velocity, float) * t[:, None])[:, None, :]
        out[:, :, k] = geometry.signed_distances(back.reshape(-1, m), ob.shape, center, ob.radius,
                                                 vertices).reshape(rows, n)
    return out
