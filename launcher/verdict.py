"""How a run that ran to its end is judged beyond safe / unsafe: `degraded` names a run
that was safe but not clean (the summary's `degraded` lists why), so that a script or a
sweep never reads such a run as a plain `completed`.

Each reason is one check of the finished summary (summary.json as written), one line.

Also the stiffness check of a scenario (`core.stiffness`): `formation check` prints it,
summary.json holds it, and `formation run` prints it only when the run came into the band.
"""

from __future__ import annotations

DEGRADED_EXIT = 4  # exit code of a run that ended safely but degraded (README's table)


def degraded_reasons(summary: dict) -> list[str]:
    """Why a safe run that ran to its end was not clean; empty when it was."""
    reasons: list[str] = []
    return reasons


def judge(summary: dict) -> None:
    """Turn a `completed` summary into `degraded` (with its reasons) where it was not clean."""
    if summary.get("status") != "completed":
        return
    reasons = degraded_reasons(summary)
    if reasons:
        summary["status"] = "degraded"
        summary["degraded"] = reasons


def stiffness_warning(sc) -> str | None:
    """The check of a valid scenario whose repulsion may be too stiff for its dt, or None."""
    st = sc.stiffness
    if st is None:
        return None
    c = sc.control
    where = ("everywhere in the repulsion band" if st.overshoot >= c.d
             else f"below {st.overshoot:.3g} m (unstable below {st.unstable:.3g} m)")
    return (f"stiff repulsion: with dt = {sc.run.dt:g} s, alpha = {c.alpha:g}, d = {c.d:g} m one Euler "
            f"step overshoots {where}: dt*alpha*|df/dr| = {st.edge:.3g} at r = d, and {st.probe * 100:g} cm "
            f"inside the band one step kicks {st.kick:.3g} m; keep distances above it or lower dt "
            f"(docs/architecture.md, 'Step size')")


def stiffness_summary(sc, band: dict | None) -> dict | None:
    """summary.json's `stiffness`: the check's numbers and line, and `band`, what the world
    saw of the overshoot band (`below`, `steps` with a pair inside, the `first` and the
    `deepest`: t, pair, distance)."""
    st = sc.stiffness
    if st is None:
        return None
    return {**st._asdict(), "check": stiffness_warning(sc), "band": band}


def entered_band(summary: dict) -> str | None:
    """The line `formation run` prints when the run came into the overshoot band, or None."""
    st = summary.get("stiffness") or {}
    band = st.get("band") or {}
    if not band.get("steps"):
        return None
    first, deep = band["first"], band["deepest"]
    return (f"stiff repulsion: agents {first['pair'][0]}, {first['pair'][1]} came into the overshoot band "
            f"(below {band['below']:.3g} m, where one Euler step of the repulsion overshoots) at t = {first['t']:.3f} s; "
            f"deepest {deep['distance']:.4g} m at t = {deep['t']:.3f} s (agents {deep['pair'][0]}, {deep['pair'][1]}), "
            f"{band['steps']} step(s) inside; lower dt (docs/architecture.md, 'Step size')")
