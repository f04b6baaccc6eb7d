"""How stiff the repulsion of eq. (7)-(8) is for explicit Euler (eq. 1): pure functions.

One term of eq. (8) has magnitude g(r) = (1/r^2 - 1/d^2) / r^3 (m^-5) at distance r <= d:
it grows like 1/r^5. Its slope |g'(r)| = 5/r^6 - 3/(r^4 d^2) falls monotonically on
(0, d] and is 2/d^6 at r = d. Explicit Euler moves an agent by dt·α·g(r) per step from
the repulsion; linearised about any point where the repulsion balances the other terms,
a step multiplies the distance error by 1 - dt·α·|g'(r)|. So below the distance where
dt·α·|g'(r)| = 1 one step overshoots (the sign of the error flips each step), and below
the one where it is 2 the overshoot grows (unstable). The integrator is the paper's
single integrator stepped with a fixed dt; nothing here changes it, it only tells.
"""

from __future__ import annotations

from typing import NamedTuple


def repulsion_magnitude(r: float, d: float) -> float:
    """g(r) = (1/r^2 - 1/d^2) / r^3, the magnitude of one term of eq. (8) at 0 < r <= d (m^-5)."""
    return (1.0 / r**2 - 1.0 / d**2) / r**3


def repulsion_slope(r: float, d: float) -> float:
    """|dg/dr| = 5/r^6 - 3/(r^4 d^2) at 0 < r <= d (m^-6): how fast eq. (8) grows inwards."""
    return 5.0 / r**6 - 3.0 / (r**4 * d**2)


class Stiffness(NamedTuple):
    """For one (dt, α, d): the distances (m) below which one Euler step overshoots
    (dt·α·|g'| >= 1) and is unstable (>= 2), each d when it already holds at r = d;
    dt·α·|g'(d)| at the band's edge; and the displacement (m) one step of the repulsion
    alone gives an agent `probe` m inside the band."""

    overshoot: float
    unstable: float
    edge: float
    kick: float
    probe: float


def _below(alpha: float, d: float, dt: float, level: float) -> float:
    """The r in (0, d] with dt·α·|g'(r)| = level (d if it is >= level already at d)."""
    if dt * alpha * repulsion_slope(d, d) >= level:
        return d
    lo, hi = 0.0, d  # |g'| falls on (0, d]: bisection
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if mid == 0.0 or dt * alpha * repulsion_slope(mid, d) >= level:
            lo = mid
        else:
            hi = mid
    return lo


def repulsion_stiffness(alpha: float, d: float, dt: float, probe: float = 0.01) -> Stiffness:
    """`Stiffness` of eq. (7)-(8) under explicit Euler with step dt, gain α, distance d.

    E.g. d = 0.2 m, dt = 1 ms, α = 1: dt·α·|g'(d)| = 31.25, so a step overshoots
    everywhere in the band, and an agent 1 cm inside it is kicked 0.39 m in one step.
    """
    for name, x in (("alpha", alpha), ("d", d), ("dt", dt)):
        if not x > 0:
            raise ValueError(f"{name}: must be positive, got {x}")
    if not 0 < probe < d:
        raise ValueError(f"probe: must be in (0, d = {d}), got {probe}")
    return Stiffness(
        overshoot=_below(alpha, d, dt, 1.0),
        unstable=_below(alpha, d, dt, 2.0),
        edge=dt * alpha * repulsion_slope(d, d),
        kick=dt * alpha * repulsion_magnitude(d - probe, d),
        probe=probe,
    )
