"""How a run that ran to its end is judged beyond safe / unsafe: `degraded` names a run
that was safe but not clean (the summary's `degraded` lists why), so that a script or a
sweep never reads such a run as a plain `completed`.

Each reason is one check of the finished summary (summary.json as written), one line.

Also the stiffness check of a scenario (`core.stiffness`): `formation check` prints it,
summary.json holds it, and `formation run` prints it only when the run came into the band.
"""

from __future__ import annotations

from formation_swarm.rundir.summary import Status
from formation_swarm.scenario.modes import OVERLOAD_MISS_RATE


def _never_converged(s: dict) -> str | None:
    """The formation started out of its shape and its error was outside its band at the end,
    in a run at least as long as Remark 2's bound on the convergence time: a shorter run is
    not expected to have converged, and one that starts in its shape (bound 0) and is then
    moved out of it by obstacles or faults is judged by the other checks. A run whose
    velocities `max_speed` clipped is not under Remark 2 (its sign term was cut)."""
    bound, t = s.get("remark2_bound"), s.get("sim_time") or 0.0
    if s.get("final_formation_error") is None or s.get("convergence_time") is not None:
        return None
    if (s.get("speed_limit") or {}).get("clipped"):
        return None
    if bound is None or bound <= 0 or t < bound:
        return None
    return (f"the formation never converged: final error {s['final_formation_error']:.4g} m, outside the band "
            f"{s.get('formation_error_band') or 0:.4g} m after {t:g} s (Remark 2 bounds convergence by {bound:.4g} s)")


def _missed_deadlines(s: dict) -> str | None:
    """Lockstep: an agent missed the step deadline. Real time: more misses than the overload
    rate (world/overload.py), over the whole run, or since the last slowdown when
    `--on-overload slow` slowed the run down (a slower simulation is still a correct one)."""
    misses = (s.get("faults") or {}).get("deadline_misses", 0)
    if misses:
        return f"agents missed {misses} step deadline(s) (stopped in place until they answered)"
    rt = s.get("realtime") or {}
    ov = rt.get("overload") or {}
    settled = ov.get("settled_miss_rate") if ov.get("slowdowns") else None
    rate = settled if settled is not None else rt.get("deadline_miss_rate")
    if rate is not None and rate > OVERLOAD_MISS_RATE:
        when = "since the last slowdown" if settled is not None else "of the run's commands"
        return (f"real-time deadlines: {100 * rate:.1f} % missed {when}, above the overload rate "
                f"{100 * OVERLOAD_MISS_RATE:g} %")
    return None


def _not_readmitted(s: dict) -> str | None:
    """An agent died with no fault to kill it, or a restarted agent never rejoined."""
    f = s.get("faults") or {}
    lost = f.get("unexpected_exits") or {}
    if lost:
        return "agent(s) died with no fault to kill them and were never readmitted: " + ", ".join(
            f"{role} (exit {code})" for role, code in sorted(lost.items()))
    restarted, rejoins = len(f.get("restarted") or []), f.get("rejoins", 0)
    if rejoins < restarted:
        return f"{restarted - rejoins} of {restarted} restarted agent process(es) never rejoined the swarm"
    return None


def _forged_pair(s: dict) -> str | None:
    """Agents applied an agreement the scenario cannot give (issue 29, attack 4)."""
    forged = [p for p in s.get("agreed_pairs") or [] if not p["legitimate"]]
    if not forged:
        return None
    return "agents held a (sigma, theta) no passage implies: " + "; ".join(
        f"({p['sigma']:g}, {p['theta']:g}) by agent(s) {p['agents']} from step {p['first_step']}"
        + (f", the value of agent(s) {p['origin']}" if p.get("origin") else "") for p in forged)


def _law_failed(s: dict) -> str | None:
    """A control law failed (docs/laws.md): each such agent stopped in place from then."""
    failed = (s.get("faults") or {}).get("law_failures") or {}
    if not failed:
        return None
    return (f"the control law failed in agent(s) {', '.join(sorted(failed, key=int))}, "
            f"which stopped in place: {next(iter(failed.values()))}")


def _left_behind(s: dict) -> str | None:
    """Algorithm 1 left agents on another (sigma, theta) for longer than its bound (issue 30)."""
    a = s.get("agreement") or {}
    worst = a.get("longest")
    if not worst or a.get("tolerate", 0):  # F >= 1: a split is a value waiting for F + 1 holders
        return None
    if worst["to"] is None and worst.get("after_faults_seconds", 1.0) == 0.0:
        return (f"the run ended with agents on different (sigma, theta): agents {worst['agents']} behind since "
                f"t = {worst['t']:.3f} s, under a fault that lasted to the end")
    seconds = worst.get("after_faults_seconds", worst["steps"] * a["bound_seconds"] / max(a["bound_steps"], 1))
    if seconds <= a["bound_seconds"] * (1 + 1e-9):
        return None
    return (f"agents held different (sigma, theta) for {worst['steps']} steps from t = {worst['t']:.3f} s "
            f"(agents {worst['agents']} behind; {seconds:.3f} s after the faults ended), longer than the bound "
            f"of {a['bound_seconds']:.3f} s")


def degraded_reasons(summary: dict) -> list[str]:
    """Why a safe run that ran to its end was not clean; empty when it was."""
    checks = (_law_failed, _never_converged, _missed_deadlines, _not_readmitted, _forged_pair, _left_behind)
    return [r for r in (check(summary) for check in checks) if r]


def judge(summary: dict) -> None:
    """Turn a `completed` summary into `degraded` (with its reasons) where it was not clean.
    An `unsafe` one keeps its status and lists them too: a forged pair that shrank the
    formation into a collision is still named."""
    if summary.get("status") not in (Status.COMPLETED, Status.UNSAFE):
        return
    reasons = degraded_reasons(summary)
    if reasons:
        if summary["status"] == Status.COMPLETED:
            summary["status"] = Status.DEGRADED.value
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
