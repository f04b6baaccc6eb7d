"""How a run that ran to its end is judged beyond safe / unsafe: `degraded` names a run
that was safe but not clean (the summary's `degraded` lists why), so that a script or a
sweep never reads such a run as a plain `completed`.

Each reason is one check of the finished summary (summary.json as written), one line.
"""

from __future__ import annotations

DEGRADED_EXIT = 4  # exit code of a run that ended safely but degraded (README's table)


def degraded_reasons(summary: dict) -> list[str]:
    """Why a safe run that ran to its end was not clean; empty when it was."""
    reasons: list[str] = []
    failed = (summary.get("faults") or {}).get("law_failures") or {}
    if failed:  # docs/laws.md: each stopped in place from the step its law failed
        reasons.append(f"the control law failed in agent(s) {', '.join(sorted(failed, key=int))}, "
                       f"which stopped in place: {next(iter(failed.values()))}")
    a = summary.get("agreement") or {}
    worst = a.get("longest")
    if worst and worst["steps"] > a["bound_steps"]:  # Algorithm 1 left agents behind (issue 30)
        reasons.append(f"agents held different (sigma, theta) for {worst['steps']} steps from t = {worst['t']:.3f} s "
                       f"(agents {worst['agents']} behind), longer than the bound of {a['bound_steps']} steps")
    return reasons


def judge(summary: dict) -> None:
    """Turn a `completed` summary into `degraded` (with its reasons) where it was not clean."""
    if summary.get("status") != "completed":
        return
    reasons = degraded_reasons(summary)
    if reasons:
        summary["status"] = "degraded"
        summary["degraded"] = reasons
