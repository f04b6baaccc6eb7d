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
    forged = [p for p in summary.get("agreed_pairs") or [] if not p["legitimate"]]
    if forged:  # agents applied an agreement the scenario cannot give (issue 29, attack 4)
        reasons.append("agents held a (sigma, theta) no passage implies: " + "; ".join(
            f"({p['sigma']:g}, {p['theta']:g}) by agent(s) {p['agents']} from step {p['first_step']}" for p in forged))
    return reasons


def judge(summary: dict) -> None:
    """Turn a `completed` summary into `degraded` (with its reasons) where it was not clean."""
    if summary.get("status") != "completed":
        return
    reasons = degraded_reasons(summary)
    if reasons:
        summary["status"] = "degraded"
        summary["degraded"] = reasons
