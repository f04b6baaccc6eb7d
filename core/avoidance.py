"""Nonconvex-obstacle avoidance, Sec. 3.3 (eq. 11, u^o_i, eq. 12) and Sec. 3.4, as pure functions.

Conventions (as in laws.py): m is the dimension, 2 or 3; SI units (m, m/s, s); vectors
are shape (m,), q obstacles are shape (q, m). Each obstacle is the enclosing circle
(sphere in 3D) of centre c_oj and radius r_oj. Except for `ray_geometry`, which takes
absolute positions as the brief of Sec. 3.3 states them, every function works in the
agent's own frame: the agent is at the origin and senses `rel_centre = c_oj - s_i`.

Decisions where the paper is silent or ambiguous (each is repeated where it applies):

- Ray geometry. The ray starts at s_i along v_i. `rho` is *signed*: rho = (c_oj - s_i)·v̂_i,
  positive ahead; the paper's ρ_ij (a distance) is |rho|. The centre is *ahead* only when
  rho > 0 strictly, i.e. when the agent is closing on the centre; a centre abeam
  (rho = 0) or behind (rho < 0) is never a collision course. For a centre behind, the
  closest point of the ray is s_i itself, so d = ||c_oj - s_i||.
- v_i = 0: there is no ray. d = ||c_oj - s_i||, rho = 0, ahead = False: an agent at rest
  is not on a collision course (eq. 11 gives Ω_i = 0) and u^o_i = 0.
- u^o_i magnitude. The printed magnitude r_oj - d_ij + ε_1 is negative for
  r_oj + ε_1 < d_ij ≤ r_oj + ε (Ω_i is already 1 there, since ε_1 < ε). A negative
  "magnitude" would pull the agent towards the obstacle; we clip it at zero. Moving straight
  along a ray with d_ij > r_oj cannot enter the circle, so the clip is safe.
- u^o_i direction when the centre is on the ray (d_ij = 0, to a relative tolerance of
  1e-12): in 2D, v̂_i rotated by +90° (counter-clockwise: the agent swerves to its left and
  passes the obstacle on its right); in 3D, the basis axis least aligned with v̂_i (the
  first such axis on ties) made perpendicular to v̂_i.
- Eq. (12) and Algorithm 2 disagree on signs; we take the plus form (NOTES.md note 3).
- Sec. 3.4, front/back half: see `crossing_prediction`. Case 1 (front half, speed up) is
  "the agent reaches the crossing point P before the obstacle's centre does"; case 2 (back
  half, slow down) is "the obstacle's centre reaches P first" (ties: case 2).
- Sec. 3.4, "collision possible": the paper tests the distance only at the crossing time
  τ_ij. That misses collisions that happen before or after τ_ij when the speeds differ, so
  we also compute the closest approach of the two constant-velocity motions over t >= 0 and
  flag a threat when that miss distance is within r_oj + ε (a superset of the paper's test,
  since the closest approach over t >= 0 is never farther than the distance at τ_ij >= 0).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

# Below this relative size a perpendicular component is taken as zero (centre on the ray)
# and sin^2 of the angle between two paths is taken as zero (parallel paths).
_TOL = 1e-12


# --------------------------------------------------------------------------- checks


def _vector(name: str, x, m: int | None = None) -> np.ndarray:
    """x as a finite float vector of shape (m,), m in (2, 3); ValueError naming `name`."""
    a = np.asarray(x, dtype=float)
    if a.ndim != 1 or a.shape[0] not in (2, 3):
        raise ValueError(f"{name}: expected shape (2,) or (3,), got {a.shape}")
    if m is not None and a.shape[0] != m:
        raise ValueError(f"{name}: expected shape ({m},) to match the agent's dimension, got {a.shape}")
    if not np.isfinite(a).all():
        raise ValueError(f"{name}: must be finite, got {a}")
    return a


def _scalar(name: str, x, positive: bool = False) -> float:
    """x as a finite float, >= 0 (or > 0 when `positive`); ValueError naming `name`."""
    v = float(x)
    if not np.isfinite(v) or v < 0 or (positive and v == 0):
        raise ValueError(f"{name}: expected a finite {'positive' if positive else 'non-negative'} number, got {x!r}")
    return v


def _unit(v: np.ndarray) -> tuple[np.ndarray, float]:
    """(v/||v||, ||v||); (zeros, 0.0) for v = 0."""
    speed = float(np.linalg.norm(v))
    if speed == 0.0:
        return np.zeros_like(v), 0.0
    return v / speed, speed


def _default_perpendicular(v_hat: np.ndarray) -> np.ndarray:
    """A deterministic unit vector perpendicular to the unit vector v_hat, shape (m,).

    2D: v_hat rotated by +90° (counter-clockwise), (-v_y, v_x).
    3D: the basis axis e_k with the smallest |v_hat_k| (the first on ties), minus its
    component along v_hat, normalised; e.g. v_hat = (1, 0, 0) gives (0, 1, 0).
    """
    if v_hat.shape[0] == 2:
        return np.array([-v_hat[1], v_hat[0]])
    e = np.zeros_like(v_hat)
    e[int(np.argmin(np.abs(v_hat)))] = 1.0
    p = e - (e @ v_hat) * v_hat
    return p / np.linalg.norm(p)


# --------------------------------------------------------------------------- Sec. 3.3


class RayGeometry(NamedTuple):
    """Position of obstacle centres relative to the ray from s_i along v_i, eq. (11), Fig. 1.

    d_ij: distance of c_oj to the ray (m), the paper's d_ij; rho: signed along-track distance (m) from s_i to the
    foot of the perpendicular from c_oj on the line through s_i along v_i, positive ahead
    (the paper's ρ_ij is |rho|); ahead: rho > 0 and v_i != 0. Each is a float for one centre
    of shape (m,), or an array of shape (q,) for centres of shape (q, m).
    """

    d_ij: float | np.ndarray
    rho: float | np.ndarray
    ahead: bool | np.ndarray


def _ray(v_i: np.ndarray, rel: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(d, rho, ahead), each (q,), for rel = c_o - s_i of shape (q, m) and v_i of shape (m,)."""
    v_hat, speed = _unit(v_i)
    dist = np.sqrt((rel * rel).sum(axis=1))
    if speed == 0.0:
        return dist, np.zeros(rel.shape[0]), np.zeros(rel.shape[0], dtype=bool)
    rho = rel @ v_hat
    ahead = rho > 0
    perp = rel - rho[:, None] * v_hat[None, :]
    d = np.where(ahead, np.sqrt((perp * perp).sum(axis=1)), dist)
    return d, rho, ahead


def _centres(name: str, c, m: int) -> tuple[np.ndarray, bool]:
    """c as a finite (q, m) array, and whether it was given as one vector (m,)."""
    a = np.asarray(c, dtype=float)
    single = a.ndim == 1
    if single:
        a = a[None, :]
    if a.ndim != 2 or a.shape[1] != m:
        raise ValueError(f"{name}: expected shape ({m},) or (q, {m}) to match the agent's dimension, got {np.shape(c)}")
    if not np.isfinite(a).all():
        raise ValueError(f"{name}: must be finite")
    return a, single


def ray_geometry(s_i: np.ndarray, v_i: np.ndarray, c_o: np.ndarray) -> RayGeometry:
    """d_ij and ρ_ij of eq. (11) (Fig. 1) for the ray from s_i along v_i.

    s_i: (m,) agent position (m); v_i: (m,) agent velocity (m/s), only its direction is used;
    c_o: (m,) one centre or (q, m) centres (m). Only c_o - s_i matters.

    d_ij: the distance of c_oj to the ray. For a centre ahead (rho > 0) it is the distance
    to the line, ||(c_oj - s_i) - rho v̂_i||; for a centre abeam or behind (rho <= 0) the
    ray's closest point is s_i itself and d_ij = ||c_oj - s_i||.
    rho: (c_oj - s_i)·v̂_i, signed, positive ahead; |rho| is the paper's ρ_ij, the distance
    from s_i to the line through c_oj perpendicular to v_i.
    ahead: rho > 0, i.e. the agent is closing on the centre. A centre abeam or behind is
    never on a collision course.
    v_i = 0: no ray; d = ||c_oj - s_i||, rho = 0, ahead = False.
    """
    s_i = _vector("s_i", s_i)
    v_i = _vector("v_i", v_i, s_i.shape[0])
    rel, single = _centres("c_o", c_o, s_i.shape[0])
    d, rho, ahead = _ray(v_i, rel - s_i[None, :])
    if single:
        return RayGeometry(float(d[0]), float(rho[0]), bool(ahead[0]))
    return RayGeometry(d, rho, ahead)


class CollisionCourse(NamedTuple):
    """Ω_i of eq. (11) and the obstacle j that sets it (-1 when Ω_i = 0)."""

    omega_flag: bool
    j: int


def collision_course(v_i: np.ndarray, rel_centres: np.ndarray, radii: np.ndarray,
                     eps: float, lookahead: float) -> CollisionCourse:
    """Ω_i, eq. (11): 1 when ∃j: d_ij <= r_oj + ε and ρ_ij <= d, with c_oj ahead; the
    paper's d here is `lookahead` (not the repulsion distance d of eq. 7).

    v_i: (m,) the agent's current velocity (m/s); rel_centres: (q, m) c_oj - s_i (m);
    radii: (q,) r_oj (m); eps: ε (m), >= 0; lookahead: the look-ahead distance (m), > 0
    (the paper asks it > r_max; not enforced). Both inequalities are inclusive. "Ahead" is rho > 0 (see
    `ray_geometry`): centres abeam or behind, and every centre when v_i = 0, never count.
    When several obstacles trigger, j is the nearest along-track (smallest rho; the lowest
    index on ties). q = 0 gives (False, -1).
    """
    v_i = _vector("v_i", v_i)
    m = v_i.shape[0]
    if np.size(rel_centres) == 0:
        return CollisionCourse(False, -1)
    rel, _ = _centres("rel_centres", rel_centres, m)
    r = np.atleast_1d(np.asarray(radii, dtype=float))
    if r.shape[0] != rel.shape[0]:
        raise ValueError(f"radii: expected shape ({rel.shape[0]},), one per centre, got {np.shape(radii)}")
    if not (np.isfinite(r).all() and (r >= 0).all()):
        raise ValueError(f"radii: expected finite non-negative radii, got {r}")
    eps = _scalar("eps", eps)
    lookahead = _scalar("lookahead", lookahead, positive=True)
    dist, rho, ahead = _ray(v_i, rel)
    hit = ahead & (dist <= r + eps) & (rho <= lookahead)
    if not hit.any():
        return CollisionCourse(False, -1)
    idx = np.flatnonzero(hit)
    return CollisionCourse(True, int(idx[np.argmin(rho[idx])]))


def u_o(v_i: np.ndarray, rel_centre: np.ndarray, r_o: float, eps1: float) -> np.ndarray:
    """u^o_i of Sec. 3.3 (Fig. 1), the evasive offset used in eq. (12); shape (m,), metres.

    v_i: (m,) the agent's current velocity (m/s); rel_centre: (m,) c_oj - s_i (m) of the
    obstacle j that set Ω_i; r_o: r_oj (m); eps1: ε_1 (m), 0 <= ε_1 < ε.

    Direction: perpendicular to v_i, from c_oj towards the ray, i.e. the unit vector along
    the component of (s_i - c_oj) perpendicular to v_i (away from the centre). When that
    component vanishes (centre on the line, d_ij = 0) the deterministic default is v̂_i
    rotated by +90° in 2D, and in 3D the basis axis least aligned with v̂_i made
    perpendicular to it (e.g. v_i along x gives +y).
    Magnitude: max(0, r_oj - d_ij + ε_1), with d_ij the distance of c_oj to the line through
    s_i along v_i (equal to the ray distance for a centre ahead, the only case in which
    Ω_i = 1). The clip at 0 keeps u^o_i from pointing towards the obstacle when
    r_oj + ε_1 < d_ij <= r_oj + ε.
    v_i = 0: no direction, returns zeros.
    """
    v_i = _vector("v_i", v_i)
    w = _vector("rel_centre", rel_centre, v_i.shape[0])
    r_o = _scalar("r_o", r_o)
    eps1 = _scalar("eps1", eps1)
    v_hat, speed = _unit(v_i)
    if speed == 0.0:
        return np.zeros_like(v_i)
    away = -(w - (w @ v_hat) * v_hat)  # component of s_i - c_oj perpendicular to v_i
    d_ij = float(np.linalg.norm(away))
    if d_ij <= _TOL * max(1.0, float(np.linalg.norm(w))):
        direction = _default_perpendicular(v_hat)
    else:
        direction = away / d_ij
    return max(0.0, r_o - d_ij + eps1) * direction


def evasive_velocity(F_s: np.ndarray, Delta_ii: float, u_o: np.ndarray,
                     alpha: float, beta: float) -> np.ndarray:
    """v_i = α(F_s,i + Δ_ii u^o_i) + β sign(F_s,i + Δ_ii u^o_i), eq. (12), per coordinate.

    F_s: (m,) F_s,i of eq. (4) (m), computed with the agent's own sensing weights;
    Delta_ii: Δ_ii = Σ_j A_ij, the out-degree of i (unitless); u_o: (m,) u^o_i (m);
    alpha (1/s), beta (m/s). Returns (m,) m/s. The plus signs of eq. (12), not Algorithm 2's
    minus signs (NOTES.md note 3). For u^o = 0 this is eq. (6).
    """
    F_s = np.asarray(F_s, dtype=float)
    u_o = np.asarray(u_o, dtype=float)
    if F_s.ndim != 1 or u_o.shape != F_s.shape:
        raise ValueError(f"u_o: expected the shape of F_s {F_s.shape}, got {u_o.shape}")
    G = F_s + float(Delta_ii) * u_o
    return alpha * G + beta * np.sign(G)


# --------------------------------------------------------------------------- Sec. 3.4


class ClosestApproach(NamedTuple):
    """Closest approach over t >= 0 of two constant-velocity motions (s, m)."""

    t: float
    distance: float


def closest_approach(rel_centre: np.ndarray, v_o: np.ndarray, v_i: np.ndarray) -> ClosestApproach:
    """When (t >= 0, s) and how close (m) the obstacle centre and the agent come, Sec. 3.4.

    rel_centre: (m,) c_oj - s_i now (m); v_o, v_i: (m,) obstacle and agent velocities (m/s).
    With s_i(t) - c_oj(t) = -rel_centre + (v_i - v_o) t, the minimum over t >= 0 is at
    t = max(0, rel_centre·(v_i - v_o) / ||v_i - v_o||^2) (t = 0 when v_i = v_o, or when the
    two are already separating).
    """
    w = _vector("rel_centre", rel_centre)
    v_o = _vector("v_o", v_o, w.shape[0])
    v_i = _vector("v_i", v_i, w.shape[0])
    v_r = v_i - v_o
    vv = float(v_r @ v_r)
    t = max(0.0, float(w @ v_r) / vv) if vv > 0 else 0.0
    return ClosestApproach(t, float(np.linalg.norm(v_r * t - w)))


class CrossingPrediction(NamedTuple):
    """Sec. 3.4's prediction for one moving obstacle j and agent i; see `crossing_prediction`.

    crossing: the paths are not parallel (and neither velocity is zero), so P exists.
    tau: τ_ij (s), the time from now at which the obstacle's centre reaches the agent's
        path, i.e. the point P; nan when not crossing. May be <= 0 (already crossed).
    t_agent: the time (s) at which the agent reaches P; nan when not crossing.
    gap: ||s_i(τ) - c_oj(τ)|| (m), the paper's distance at the crossing time; nan when not
        crossing.
    t_closest, miss: closest approach over t >= 0 (s, m), defined for every input.
    possible: a collision is possible, miss <= r_oj + ε.
    case: 1 (front half: speed up along v_i), 2 (back half: slow down), 0 (no threat, or a
        threat that Sec. 3.4 does not cover: parallel paths, v_i = 0 or v_o = 0).
    """

    crossing: bool
    tau: float
    t_agent: float
    gap: float
    t_closest: float
    miss: float
    possible: bool
    case: int


def crossing_prediction(rel_centre: np.ndarray, v_o: np.ndarray, v_i: np.ndarray,
                        r_o: float, eps: float) -> CrossingPrediction:
    """Sec. 3.4: where the paths of a constant-velocity obstacle and agent cross, and which case holds.

    rel_centre: (m,) c_oj - s_i now (m); v_o: (m,) obstacle velocity (m/s); v_i: (m,) the
    agent's velocity (m/s): at detection, v_i(τ_i); to decide when case 1 may stop ("until
    setting u^o_i to zero no collision is possible") pass the velocity the agent would have
    with u^o_i = 0. r_o: r_oj (m); eps: ε (m).

    Paths: s_i(t) = s_i + v_i t and c_oj(t) = c_oj + v_o t. P is where they cross: in 2D the
    intersection of the two lines, in 3D the points of closest approach of the two lines
    (they coincide in 2D), P ≈ s_i + v_i t_agent ≈ c_oj + v_o τ_ij. Parallel (sin^2 of the
    angle <= 1e-12), v_i = 0 or v_o = 0: no crossing.

    Front/back half. At the moment t_agent the agent reaches P, the obstacle's centre is at
    P - v_o (τ_ij - t_agent), so the vector from the centre to the agent is
    v_o (τ_ij - t_agent): its component along v_o is positive exactly when
    t_agent < τ_ij. So "the agent hits the front (leading) half" ⇔ the agent reaches P
    before the obstacle's centre does: case 1, and speeding up along v_i takes it across
    the obstacle's path before the obstacle arrives ("avoids collision easier if it
    increases its speed"). Otherwise (t_agent >= τ_ij; ties go here, since slowing down
    can always be taken further, to a stop, while speed is bounded) the obstacle's centre
    passes P first and the agent would run into its back half: case 2, slow down and let
    it pass. This holds for any crossing angle, also when the paper's distance at τ_ij is
    measured along v_i (perpendicular paths), where the sign at τ_ij itself is degenerate.

    Threat: possible = miss <= r_oj + ε with the closest approach over t >= 0; the paper's
    test gap <= r_oj + ε implies it when τ_ij >= 0. A crossing in the past (both have
    passed P and are separating) gives miss = the current distance, so no threat unless
    they are already that close. case is 0 unless possible and crossing.
    """
    w = _vector("rel_centre", rel_centre)
    v_o = _vector("v_o", v_o, w.shape[0])
    v_i = _vector("v_i", v_i, w.shape[0])
    r_o = _scalar("r_o", r_o)
    eps = _scalar("eps", eps)
    ca = closest_approach(w, v_o, v_i)
    possible = ca.distance <= r_o + eps
    aa, oo, ao = float(v_i @ v_i), float(v_o @ v_o), float(v_i @ v_o)
    det = aa * oo - ao * ao  # ||v_i||^2 ||v_o||^2 sin^2(angle)
    nan = float("nan")
    if aa == 0.0 or oo == 0.0 or det <= _TOL * aa * oo:
        return CrossingPrediction(False, nan, nan, nan, ca.t, ca.distance, possible, 0)
    # minimise ||v_i t_a - (w + v_o t_o)||^2 over (t_a, t_o): the normal equations
    aw, ow = float(v_i @ w), float(v_o @ w)
    t_agent = (aw * oo - ao * ow) / det
    tau = (ao * aw - aa * ow) / det
    gap = float(np.linalg.norm((v_i - v_o) * tau - w))
    case = (1 if t_agent < tau else 2) if possible else 0
    return CrossingPrediction(True, tau, t_agent, gap, ca.t, ca.distance, possible, case)


def u_o_moving(v_i: np.ndarray, case: int, distance: float, r_o: float, eps: float) -> np.ndarray:
    """u^o_i for a moving obstacle, Sec. 3.4; shape (m,), metres, used in eq. (12).

    v_i: (m,) v_i(τ_i), the agent's velocity when the threat was detected (m/s); case: 1, 2
    or 0 from `crossing_prediction`; distance: the predicted agent-obstacle distance (m),
    the paper's ||s_i(τ_i + τ_ij) - c_oj(τ_i + τ_ij)|| is `CrossingPrediction.gap`; pass
    `CrossingPrediction.miss` (never larger when τ_ij >= 0) for the robust variant. r_o: r_oj
    (m); eps: ε (m).

    Magnitude max(0, r_oj + ε - distance); direction +v̂_i (case 1, speed up) or -v̂_i
    (case 2, slow down). case 0 or v_i = 0 gives zeros.
    """
    v_i = _vector("v_i", v_i)
    if case not in (0, 1, 2):
        raise ValueError(f"case: expected 0, 1 or 2, got {case!r}")
    distance = _scalar("distance", distance)
    r_o = _scalar("r_o", r_o)
    eps = _scalar("eps", eps)
    v_hat, speed = _unit(v_i)
    if case == 0 or speed == 0.0:
        return np.zeros_like(v_i)
    sign = 1.0 if case == 1 else -1.0
    return sign * max(0.0, r_o + eps - distance) * v_hat


def threat_passed(rel_centre: np.ndarray, v_o: np.ndarray, v_i: np.ndarray) -> bool:
    """Sec. 3.4's end of case 2: "the distance between obstacle j and agent i starts to increase".

    rel_centre: (m,) c_oj - s_i (m); v_o, v_i: (m,) obstacle and agent velocities now (m/s).
    d/dt ||c_oj - s_i||^2 = 2 (c_oj - s_i)·(v_o - v_i); True when it is > 0 (strictly: at the
    instant of closest approach, and for a constant distance, the threat has not passed).
    """
    w = _vector("rel_centre", rel_centre)
    v_o = _vector("v_o", v_o, w.shape[0])
    v_i = _vector("v_i", v_i, w.shape[0])
    return bool(w @ (v_o - v_i) > 0)


def crossing_ahead(rel_centre: np.ndarray, v_o: np.ndarray, course: np.ndarray, band: float,
                   behind: float = 0.0) -> bool:
    """Sec. 3.4, the end of an evasion from a moving circle: whether its centre can still
    cross the agent's held course line ahead of the agent, or within `behind` of it.

    rel_centre: (m,) c_oj - s_i (m); v_o: (m,) the obstacle's velocity (m/s); course: (m,)
    the course held since τ_i (only its direction ĥ is used); band: r_oj + ε (m); behind
    (m, >= 0): how far back along the course the agent returns when it stops evading.
    Eq. (12) holds the agent at its formation position plus u^o_i, so released it falls
    back by u^o_i·ĥ (case 1, it sped up): `command` passes max(0, u^o_i·ĥ). Ending the
    hold when the crossing is only behind the agent itself let the formation pull a
    case-1 agent back into the obstacle still crossing its course.

    Let â be the direction of v_o's component across ĥ, of speed w > 0. The centre's
    distance across the line, y(t) = (c_oj - s_i)·â + w t, grows; it is within `band` of
    the line for t in [t_in, t_out], t_in = (-band - y(0))/w, t_out = (band - y(0))/w. A
    crossing ahead is possible while t_out > 0 (it has not crossed the line entirely) and
    its along-course position x(t) = (c_oj - s_i + v_o t)·ĥ exceeds -band at some t in
    [max(0, t_in), t_out] (x is linear: at one end), widened by `behind`. So a circle
    that crosses the line far behind the agent ends the hold. The agent's own motion along ĥ is not counted:
    it only moves a crossing further behind, so this keeps the hold at least as long.
    An obstacle with no motion across the line (w = 0) never crosses it: False.
    """
    w = _vector("rel_centre", rel_centre)
    v_o = _vector("v_o", v_o, w.shape[0])
    h, speed = _unit(_vector("course", course, w.shape[0]))
    if speed == 0.0:
        return False
    across = v_o - (v_o @ h) * h
    a_hat, w_speed = _unit(across)
    if w_speed <= _TOL * max(1.0, float(np.linalg.norm(v_o))):
        return False
    y0 = float(w @ a_hat)
    t_out = (band - y0) / w_speed
    if t_out <= 0.0:
        return False
    t_in = max(0.0, (-band - y0) / w_speed)
    x_in, x_out = float((w + v_o * t_in) @ h), float((w + v_o * t_out) @ h)
    return max(x_in, x_out) > -(band + max(0.0, float(behind)))
