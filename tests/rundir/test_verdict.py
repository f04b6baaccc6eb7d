"""The checks that turn a safe run into `degraded` (issue 29): never converged, missed
deadlines, an agent never readmitted; each on a summary as the launcher writes it."""

from formation_swarm.rundir.verdict import degraded_reasons, judge


def _summary(**kw) -> dict:
    s = {"status": "completed", "sim_time": 2.0, "remark2_bound": 0.8, "final_formation_error": 0.0124,
         "convergence_time": 0.525, "formation_error_band": 0.136,
         "faults": {"deadline_misses": 0, "unexpected_exits": {}, "restarted": [], "rejoins": 0}}
    for k, v in kw.items():
        if k in s["faults"]:
            s["faults"][k] = v
        else:
            s[k] = v
    return s


def test_a_clean_run_stays_completed():
    s = _summary()
    judge(s)
    assert s["status"] == "completed" and "degraded" not in s


def test_a_run_that_never_converged_is_degraded_once_it_lasted_remark_2s_bound():
    s = _summary(convergence_time=None, final_formation_error=4.97)
    judge(s)
    assert s["status"] == "degraded" and len(s["degraded"]) == 1
    assert s["degraded"][0].startswith("the formation never converged: final error 4.97 m")
    # Shorter than the bound, or starting in its shape (bound 0): not expected to converge.
    assert degraded_reasons(_summary(convergence_time=None, sim_time=0.5)) == []
    assert degraded_reasons(_summary(convergence_time=None, remark2_bound=0.0)) == []
    # max_speed clipped the law: Remark 2 does not bound it
    assert degraded_reasons(_summary(convergence_time=None, speed_limit={"max_speed": 3.0, "clipped": 3200})) == []


def test_missed_deadlines_are_degraded_in_lockstep_and_beyond_the_overload_rate_in_real_time():
    assert "missed 3 step deadline(s)" in degraded_reasons(_summary(deadline_misses=3))[0]
    rt = {"deadline_miss_rate": 0.36, "overload": {"slowdowns": [], "settled_miss_rate": None}}
    assert "36.0 % missed of the run's commands" in degraded_reasons(_summary(realtime=rt))[0]
    rt_ok = {"deadline_miss_rate": 0.05, "overload": {"slowdowns": [], "settled_miss_rate": None}}
    assert degraded_reasons(_summary(realtime=rt_ok)) == []
    # Slowed down until deadlines held: the rate since the last slowdown counts.
    slowed = {"deadline_miss_rate": 0.4, "overload": {"slowdowns": [{"t": 1.0}], "settled_miss_rate": 0.0}}
    assert degraded_reasons(_summary(realtime=slowed)) == []


def test_an_agent_lost_for_good_or_a_restart_that_never_rejoined_is_degraded():
    lost = degraded_reasons(_summary(unexpected_exits={"agent-3": -9}))
    assert lost == ["agent(s) died with no fault to kill them and were never readmitted: agent-3 (exit -9)"]
    assert degraded_reasons(_summary(restarted=["agent-3.r1"], rejoins=0)) == [
        "1 of 1 restarted agent process(es) never rejoined the swarm"]
    assert degraded_reasons(_summary(restarted=["agent-3.r1"], rejoins=1)) == []


def test_an_unsafe_run_stays_unsafe_and_lists_what_else_was_not_clean():
    s = _summary(status="unsafe", deadline_misses=5)
    judge(s)
    assert s["status"] == "unsafe" and len(s["degraded"]) == 1 and "deadline" in s["degraded"][0]
    s = _summary(status="failed", deadline_misses=5)
    judge(s)
    assert s["status"] == "failed" and "degraded" not in s
