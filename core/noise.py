"""Sensor noise (`[sensing] noise`): Gaussian errors on what one agent senses. Pure functions.

The world (`world/node.py: publish_sensing`, all agents at once: `perturb_gathered`) and
the in-process reference (`core/reference.py`, one agent at a time: `perturb`) add the
same errors to the same bits, so a lockstep run reproduces the reference with noise on.

The generator of agent i at step k is `generator(seed, i, k)`: PCG64 from
`SeedSequence(seed mod 2**64, spawn_key=(NOISE_KEY, i, k))`, a fresh one for every (agent,
step), so an agent's errors depend on nothing but the scenario seed, its id and the step
(not on which other agents are alive, nor on how many steps the world has sent before).

Draw order: one call `standard_normal(N)`, laid out as the percept's parts in this order,
each row-major:

1. `rel_neighbours` (k, m): position noise;
2. `rel_proximity` (p, m): position noise;
3. `rel_obstacles` (q, m), the closest points of convex obstacles: obstacle noise;
4. `rel_circles` (c, m), the centres of nonconvex obstacles' circles: obstacle noise;
5. `passages` (r, 8), four numbers a row: the centre's x and y (m), the width (m), the
   axis's angle (rad, the unit axis turned by it): passage noise;

N = (k + p) m + (q + c) m + 4 r. Every part is drawn whenever any level is above zero, and
only the parts whose level is above zero are changed: the errors of one quantity are the
same whatever the levels of the others (a sweep over one level keeps the others' draws).
What an agent senses (which neighbours, which agents within d, which obstacles and
passages in range, the ids of the agents in proximity) is decided from the true
positions; the noise is on the measurement only. Circle radii, obstacle velocities, a
passage's length and its prescribed rotation are exact.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

from formation_swarm.core.kinematics import Gathered

NOISE_KEY = 0x4E  # the first spawn key of every noise generator ("N"), apart from other uses of the seed
PASSAGE_DRAWS = 4  # per passage row: centre x, centre y, width, axis angle


class Levels(Protocol):
    """The standard deviations (`scenario.SensingNoise` has these fields)."""

    @property
    def position(self) -> float:  # m, relative positions of sensed neighbours and of agents in proximity
        ...

    @property
    def obstacle(self) -> float:  # m, closest points of convex obstacles, centres of nonconvex obstacles' circles
        ...

    @property
    def passage(self) -> float:  # m for a passage's centre and width, rad for its axis
        ...


def is_on(levels: Levels) -> bool:
    """Whether any level is above zero (with none, nothing is drawn and nothing changes)."""
    return levels.position > 0.0 or levels.obstacle > 0.0 or levels.passage > 0.0


def generator(seed: int, agent: int, step: int) -> np.random.Generator:
    """The generator of agent `agent`'s sensing noise at step `step` (see the module docstring)."""
    return np.random.default_rng(np.random.SeedSequence(int(seed) % 2**64, spawn_key=(NOISE_KEY, int(agent), int(step))))


def perturb(levels: Levels, seed: int, agent: int, step: int, rel_neighbours: np.ndarray,
            rel_proximity: np.ndarray, around: tuple[np.ndarray, ...]) -> tuple[np.ndarray, np.ndarray, tuple]:
    """One agent's percept parts with its noise of step `step` added, in the module's draw
    order: `rel_neighbours` (k, m), `rel_proximity` (p, m) and `around`, the five arrays of
    `kinematics.sense_around` (closest points (q, m), circle centres (c, m), radii (c,),
    velocities (c, m), passage rows (r, 8)). New arrays; the inputs are not changed. A part
    with a level of zero comes back as the same object; with every level zero, or nothing
    sensed, so does everything (and nothing is drawn)."""
    points, circles, radii, velocities, rows = around
    m = rel_neighbours.shape[1]
    sizes = (rel_neighbours.size, rel_proximity.size, points.size, circles.size, PASSAGE_DRAWS * len(rows))
    total = sum(sizes)
    if not total or not is_on(levels):
        return rel_neighbours, rel_proximity, around
    z = generator(seed, agent, step).standard_normal(total)
    a = sizes[0]
    b = a + sizes[1]
    c = b + sizes[2]
    e = c + sizes[3]
    z_nb, z_near, z_points, z_circles, z_rows = z[:a], z[a:b], z[b:c], z[c:e], z[e:]
    if levels.position > 0.0:
        rel_neighbours = rel_neighbours + levels.position * z_nb.reshape(-1, m)
        rel_proximity = rel_proximity + levels.position * z_near.reshape(-1, m)
    if levels.obstacle > 0.0 and (len(points) or len(circles)):
        points = points + levels.obstacle * z_points.reshape(-1, m) if len(points) else points
        circles = circles + levels.obstacle * z_circles.reshape(-1, m) if len(circles) else circles
        around = (points, circles, radii, velocities, rows)
    if levels.passage > 0.0 and len(rows):
        around = (*around[:4], passage_rows_with(rows, levels.passage * z_rows.reshape(-1, PASSAGE_DRAWS)))
    return rel_neighbours, rel_proximity, around


def passage_rows_with(rows: np.ndarray, errors: np.ndarray) -> np.ndarray:
    """Passage rows [id, centre - s_i (2), unit axis (2), length, width, rotation] (r, 8)
    with `errors` (r, 4) added: to the centre's x and y, to the width, and to the axis's
    angle (the unit axis turned by it, so it stays a unit vector)."""
    out = rows.copy()
    out[:, 1:3] += errors[:, 0:2]
    out[:, 6] += errors[:, 2]
    c, s = np.cos(errors[:, 3]), np.sin(errors[:, 3])
    ax, ay = rows[:, 3], rows[:, 4]
    out[:, 3], out[:, 4] = c * ax - s * ay, s * ax + c * ay
    return out


def perturb_gathered(levels: Levels, seed: int, ids: tuple[int, ...] | list[int], step: int, g: Gathered,
                     around: list[tuple[np.ndarray, ...]]) -> tuple[Gathered, list[tuple[np.ndarray, ...]]]:
    """`perturb` for every agent of one step at once, as the world sends them: `g` from
    `kinematics.gather`, `around` from `kinematics.sense_around`, row r being agent
    `ids[r]`. Each agent's rows get exactly the errors `perturb` gives them alone."""
    neighbours, near, out = [], [], []
    for r, agent in enumerate(ids):
        nb, prox, seen = perturb(levels, seed, agent, step, g.rel_neighbours[g.ends[r]:g.ends[r + 1]],
                                 g.rel_near[g.near_ends[r]:g.near_ends[r + 1]], around[r])
        neighbours.append(nb)
        near.append(prox)
        out.append(seen)  # unchanged: the very tuple sense_around shared (the encoder packs it once)
    m = g.rel_neighbours.shape[1]
    rel_neighbours = np.concatenate(neighbours) if neighbours else g.rel_neighbours
    rel_near = np.concatenate(near) if near else g.rel_near
    return g._replace(rel_neighbours=rel_neighbours.reshape(-1, m), rel_near=rel_near.reshape(-1, m)), out
