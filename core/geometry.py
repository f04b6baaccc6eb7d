"""Obstacle geometry: closest points (the o_ik of eq. 7-8), signed distances, enclosing
circles (Sec. 3.3), passages as pairs of walls (Sec. 3.2). Pure functions of numpy arrays.

A circle (2D) or sphere (3D) is (center (m,), radius). A polygon is its vertices (k, 2),
counter-clockwise. Distances are signed: negative inside the obstacle.
"""

from __future__ import annotations

import numpy as np


def coordinate_norms(diff: np.ndarray) -> np.ndarray:
    """||v|| of vectors stored coordinate-major, diff[c, ...] = v[c]: summed coordinate by
    coordinate in the order numpy sums a row's squares, so `np.sqrt((v * v).sum(axis=-1))`
    of the same vectors to the last bit. (m, ...) arrays are several times faster than
    (..., m) ones, whose last axis is too short for numpy's loops."""
    sq = diff * diff
    d2 = sq[0]
    for c in range(1, len(sq)):
        d2 = d2 + sq[c]
    return np.sqrt(d2)


def closest_point_circle(p: np.ndarray, center: np.ndarray, radius: float) -> np.ndarray:
    """The point of a circle's (sphere's) boundary closest to p. At p = center, any boundary
    point is closest: we take the one along +x."""
    diff = p - center
    r = float(np.sqrt(diff @ diff))
    if r == 0.0:
        e = np.zeros_like(p)
        e[0] = 1.0
        return center + radius * e
    return center + radius * diff / r


def closest_points_circles(points: np.ndarray, centers: np.ndarray, radii: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """`closest_point_circle` and `signed_distance` of every row of points (N, m) to every
    circle (sphere) of `centers` (c, m), `radii` (c,), each to the same bits as alone
    (`np.vecdot` is `@` row by row): (N, c, m), (N, c)."""
    diff = points[:, None] - centers
    r = np.sqrt(np.vecdot(diff, diff))
    q = centers + radii[:, None] * diff / np.where(r == 0.0, 1.0, r)[..., None]
    if not r.all():  # at the centre every boundary point is closest: the one along +x
        e = np.zeros(points.shape[1])
        e[0] = 1.0
        q = np.where((r == 0.0)[..., None], centers + radii[:, None] * e, q)
    return q, r - radii


def closest_point_segment(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    ab = b - a
    length2 = float(ab @ ab)
    if length2 == 0.0:
        return a.copy()
    t = min(1.0, max(0.0, float((p - a) @ ab) / length2))
    return a + t * ab


def _following(vertices: np.ndarray) -> np.ndarray:
    """Each vertex's successor, the last one's the first, for vertices (..., k, 2):
    `np.roll(vertices, -1, axis=-2)` at a sixth of its cost for a few vertices (the world
    asks every step)."""
    return np.concatenate((vertices[..., 1:, :], vertices[..., :1, :]), axis=-2)


def _against(points: np.ndarray, vertices: np.ndarray) -> np.ndarray:
    """points (N, c) shaped (N, 1, ..., c) to broadcast against vertices (..., k, c)."""
    return points.reshape((len(points),) + (1,) * (vertices.ndim - 1) + points.shape[1:])


def closest_point_polygon(p: np.ndarray, vertices: np.ndarray) -> np.ndarray:
    """The point of a polygon's boundary closest to p (inside or outside); the first edge
    wins a tie."""
    return closest_points_polygon(p[None], vertices)[0][0]


def closest_points_polygon(points: np.ndarray, vertices: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """`closest_point_polygon` of every row of points (N, 2) at once, each to the same bits
    as alone, and its squared distance: (N, 2), (N,). Vertices (W, k, 2) are W polygons
    of k vertices each, at once: (N, W, 2), (N, W)."""
    a, b = vertices, _following(vertices)
    ab = b - a
    length2 = (ab * ab).sum(axis=-1)
    p = _against(points, vertices)  # (N, 1, 2) against the k edges
    t = np.minimum(np.maximum(((p - a) * ab).sum(axis=-1) / np.where(length2 > 0, length2, 1.0), 0.0), 1.0)
    q = a + t[..., None] * ab
    d2 = ((q - p) ** 2).sum(axis=-1)
    # Each (point, polygon)'s closest edge, picked from the flattened pairs (np.take_along_axis costs 4 times more).
    k, shape = d2.shape[-1], d2.shape[:-1]
    pairs, edge = np.arange(d2.size // k), np.argmin(d2, axis=-1).ravel()
    return q.reshape(-1, k, 2)[pairs, edge].reshape(shape + (2,)), d2.reshape(-1, k)[pairs, edge].reshape(shape)


def inside_polygon(p: np.ndarray, vertices: np.ndarray) -> bool:
    """Even-odd rule; points on the boundary count as inside."""
    d2 = closest_points_polygon(p[None], vertices)[1][0]
    return bool(d2 <= 1e-24 or crossings_odd(p[None], vertices)[0])


def crossings_odd(points: np.ndarray, vertices: np.ndarray) -> np.ndarray:
    """Of each row of points (N, 2): does a ray towards +x cross the polygon an odd number
    of times (inside, by the even-odd rule)? (N,) booleans; (N, W) for W polygons."""
    x, y = _against(points[:, 0], vertices), _against(points[:, 1], vertices)
    a, b = vertices, _following(vertices)
    crosses = (a[..., 1] > y) != (b[..., 1] > y)
    with np.errstate(divide="ignore", invalid="ignore"):
        x_cross = a[..., 0] + (y - a[..., 1]) * (b[..., 0] - a[..., 0]) / (b[..., 1] - a[..., 1])
    return (crosses & (x < x_cross)).sum(axis=-1) % 2 == 1


def _segments_cross(a, b, c, d) -> bool:
    def orient(p, q, r):
        return np.sign((q[0] - p[0]) * (r[1] - p[1]) - (q[1] - p[1]) * (r[0] - p[0]))
    return orient(a, b, c) * orient(a, b, d) < 0 and orient(c, d, a) * orient(c, d, b) < 0


def segment_polygon_distance(a: np.ndarray, b: np.ndarray, vertices: np.ndarray) -> float:
    """Distance between the segment ab and a polygon; 0 if they touch or overlap."""
    if inside_polygon(a, vertices) or inside_polygon(b, vertices):
        return 0.0
    edges = list(zip(vertices, np.roll(vertices, -1, axis=0)))
    if any(_segments_cross(a, b, c, d) for c, d in edges):
        return 0.0
    gaps = [np.linalg.norm(v - closest_point_segment(v, a, b)) for v in vertices]
    gaps += [np.linalg.norm(p - closest_point_polygon(p, vertices)) for p in (a, b)]
    return float(min(gaps))


def signed_area(vertices: np.ndarray) -> float:
    """Positive for counter-clockwise vertices."""
    x, y = vertices[:, 0], vertices[:, 1]
    return 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))


def is_convex(vertices: np.ndarray) -> bool:
    """True for a counter-clockwise polygon whose every turn is a left turn (or straight)."""
    k = len(vertices)
    for e in range(k):
        a, b, c = vertices[e], vertices[(e + 1) % k], vertices[(e + 2) % k]
        cross = (b[0] - a[0]) * (c[1] - b[1]) - (b[1] - a[1]) * (c[0] - b[0])
        if cross < -1e-12:
            return False
    return True


def enclosing_circle(vertices: np.ndarray) -> tuple[np.ndarray, float]:
    """A circle around a polygon (Sec. 3.3's imaginary circle): centred on the vertices'
    mean, through the farthest vertex. Not the smallest such circle, but it encloses."""
    center = vertices.mean(axis=0)
    return center, float(np.sqrt(((vertices - center) ** 2).sum(axis=1)).max())


def signed_distance(p: np.ndarray, shape: str, center: np.ndarray | None, radius: float,
                    vertices: np.ndarray) -> float:
    """Distance from p to an obstacle's boundary, negative inside (`center` is a circle's:
    a polygon's may be None)."""
    if shape == "polygon":
        return float(signed_distances(p[None], shape, center, radius, vertices)[0])
    assert center is not None
    diff = p - center  # a circle alone: a third of the cost of the batch of one
    return float(np.sqrt(diff @ diff)) - radius


def signed_distances(points: np.ndarray, shape: str, center: np.ndarray | None, radius: float,
                     vertices: np.ndarray) -> np.ndarray:
    """`signed_distance` of every row of points (N, m) at once, (N,)."""
    if shape != "polygon":
        assert center is not None
        return coordinate_norms((points - center).T) - radius
    return polygon_closest_and_signed(points, vertices)[1]


def polygon_closest_and_signed(points: np.ndarray, vertices: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """`closest_points_polygon` of every row of points (N, 2) and its signed distance (N,),
    negative inside: for eq. (8), which needs both. Several polygons at once as there."""
    q, d2 = closest_points_polygon(points, vertices)
    d = np.sqrt(d2)
    return q, np.where((d > 1e-12) & crossings_odd(points, vertices), -d, d)


def passage_walls(center: np.ndarray, axis: np.ndarray, length: float, width: float,
                  thickness: float) -> list[np.ndarray]:
    """The two walls of a straight corridor as counter-clockwise rectangles: along `axis`
    (unit), `length` long, `width` apart (free width), each `thickness` thick."""
    a = axis / np.linalg.norm(axis)
    n = np.array([-a[1], a[0]])
    half = 0.5 * length * a
    walls = []
    for side in (+1.0, -1.0):
        inner = center + side * 0.5 * width * n
        outer = center + side * (0.5 * width + thickness) * n
        quad = np.array([inner - half, inner + half, outer + half, outer - half])
        if signed_area(quad) < 0:
            quad = quad[::-1]
        walls.append(quad)
    return walls
