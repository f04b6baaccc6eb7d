"""Real-time mode: the same scenario run in lockstep and on the wall clock.

The run uses Fig. 3's set-up (law 6) at 50 Hz (dt = 0.02 s) for 2 s. Law (7)'s repulsion
grows as 1/r^5 (eq. 8 is in m^-5), and explicit Euler with a 20 ms step is unstable there
even in lockstep; Fig. 4 needs its 1 ms step, a rate Python processes do not hold in real
time. The comparison with lockstep is made with the command ages the run measured, so it
holds however loaded the machine is (docs/architecture.md, real-time mode).
"""

import json

import numpy as np
import pytest

from formation_swarm.bus import wire
from formation_swarm.recording.read import read_scalars, read_trajectories
from formation_swarm.rundir.summary import DEGRADED_EXIT, UNSAFE_EXIT
from formation_swarm.scenario import load
from formation_swarm.scenario.modes import RunOptions, at_rate
from formation_swarm.world.realtime import FRESH, LATE, MISSING, Latest
from tests.conftest import SCENARIOS, run_scenario, variant


def _load_only(run_dir) -> bool:
    """A degraded real-time run is fine here only for missed deadlines (a loaded machine)."""
    s = json.loads((run_dir / "summary.json").read_text())
    return all(r.startswith("real-time deadlines") for r in s.get("degraded", []))

RATE = 50.0  # Hz; a deadline of 20 ms against command latencies of 1-3 ms


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    folder = tmp_path_factory.mktemp("realtime")
    # Lockstep at dt = 0.02 from the file; real time at --rate 50 from the file's duration.
    lock_file = variant(SCENARIOS / "paper-fig3.toml", folder / "lock.toml", dt="0.02", duration="2.0")
    rt_file = variant(SCENARIOS / "paper-fig3.toml", folder / "rt.toml", duration="2.0")
    lock_dir, rt_dir = folder / "lockstep", folder / "realtime"
    out = run_scenario(lock_file, lock_dir)
    assert out.returncode == 0, out.stderr
    out = run_scenario(rt_file, rt_dir, "--mode", "realtime", "--rate", f"{RATE:g}")
    assert out.returncode in (0, UNSAFE_EXIT, DEGRADED_EXIT), out.stderr  # law (6) has no repulsion: a collision may be seen
    assert _load_only(rt_dir)
    return lock_dir, rt_dir, out


def test_realtime_summary_counts_every_command(runs):
    _, rt_dir, out = runs
    s = json.loads((rt_dir / "summary.json").read_text())
    assert s["status"] in ("completed", "unsafe", "degraded") and s["mode"] == "realtime" and s["steps"] == 100
    assert not s["diverged"] and all(u.startswith("collision") for u in s["unsafe"])
    rt = s["realtime"]
    assert rt["rate_hz"] == RATE and rt["commands"] == 5 * 100
    assert rt["fresh"] + rt["late"] + rt["missing"] == rt["commands"]
    assert rt["deadline_misses"] == rt["late"] + rt["missing"]
    assert rt["deadline_miss_rate"] == pytest.approx(rt["deadline_misses"] / rt["commands"])
    for name in ("command_latency_ms", "step_jitter_ms", "sensing_age_steps"):
        d = rt[name]
        assert d["median"] <= d["p99"] <= d["max"]
    assert "real time at 50 Hz: deadline misses" in out.stderr


def test_realtime_records_each_commands_status_and_sensing_age(runs):
    _, rt_dir, _ = runs
    s = json.loads((rt_dir / "summary.json").read_text())["realtime"]
    cols = read_scalars(rt_dir / "recording.rrd", "world/realtime")
    status = np.concatenate([cols[f"/world/realtime/agent_{i}/status"][1].ravel() for i in range(1, 6)])
    age = np.concatenate([cols[f"/world/realtime/agent_{i}/sensing_age"][1].ravel() for i in range(1, 6)])
    assert status.size == 500 and set(np.unique(status)) <= {FRESH, LATE, MISSING}
    assert (status == FRESH).sum() == s["fresh"] and (status != FRESH).sum() == s["deadline_misses"]
    assert (age[status == FRESH] == 0).all() and (age[status == LATE] >= 1).all()


def _lockstep_commands(sc, s_rt):
    """The lockstep law at every recorded state of the real-time run: what each agent
    computes from the sensing of s_rt(j), by the pure step the lockstep run uses."""
    from formation_swarm.core import step as agent_step
    from formation_swarm.core.kinematics import sense

    out = {}
    for r, i in enumerate(sc.ids):
        p = sc.agent_params(i)
        state = agent_step.initial_state(p, {a.id: np.array(a.offset, float) for a in sc.agents})
        v = []
        for j, s in enumerate(s_rt):
            seen = sense(s, r, sc.neighbour_rows[r], sc.control.d)
            _, o = agent_step.step(p, state, agent_step.Percept(
                j, j * sc.run.dt, p.neighbours, seen.rel_neighbours, seen.rel_proximity, seen.rel_obstacles,
                seen.rel_circles, seen.circle_radii, seen.circle_velocities, seen.passages))
            v.append(o.terms.v)  # law (6) without obstacles: the state does not change the command
        out[i] = np.array(v)
    return out


def _on_segment(m, a, b, tol):
    """Whether m lies on the segment ab (to tol)."""
    ab = b - a
    lam = 0.0 if not ab.any() else float(np.clip((m - a) @ ab / (ab @ ab), 0.0, 1.0))
    return float(np.linalg.norm(m - (a + lam * ab))) <= tol


def test_realtime_is_lockstep_with_the_measured_command_ages(runs):
    """Each real-time step applies the lockstep law, computed on the real-time states, of
    the step each command answers (its measured sensing age); a command that arrives
    during a step applies from its arrival, so the step's mean velocity lies between the
    command held before and the ones that arrived. This holds whatever the deadline-miss
    rate: on a loaded machine the ages grow, and the check uses them."""
    _, rt_dir, _ = runs
    sc = load(rt_dir / "scenario.toml")
    rt = read_trajectories(rt_dir)
    dt, K = sc.run.dt, sc.run.steps
    assert rt.s.shape[0] == K + 1
    want = _lockstep_commands(sc, rt.s)
    law = read_scalars(rt_dir / "recording.rrd", "agents")
    cols = read_scalars(rt_dir / "recording.rrd", "world/realtime")
    checked = {FRESH: 0, LATE: 0, MISSING: 0}
    for r, i in enumerate(sc.ids):
        steps, v = law[f"/agents/{i}/law/v"]
        # every command the agent sent is the lockstep law at the state it answered
        np.testing.assert_allclose(v, want[i][steps], rtol=0, atol=1e-12)
        sent = dict(zip(steps.tolist(), v))
        _, status = cols[f"/world/realtime/agent_{i}/status"]
        _, age = cols[f"/world/realtime/agent_{i}/sensing_age"]
        status, age = status[:, 0].astype(int), age[:, 0].astype(int)
        assert len(status) == K
        held_before = -1
        for k in range(1, K + 1):
            mean = (rt.s[k, r] - rt.s[k - 1, r]) / dt
            held = -1 if status[k - 1] == MISSING else (k - 1) - age[k - 1]
            before = np.zeros(sc.run.dim) if held_before < 0 else sent[held_before]
            arrived = [sent[j] for j in range(held_before + 1, held + 1) if j in sent]
            tol = 1e-9 / dt
            if not arrived:
                assert np.linalg.norm(mean - before) <= tol, (i, k)
            elif len(arrived) == 1:
                assert _on_segment(mean, before, arrived[0], tol), (i, k)
            else:  # several arrivals in one step: within their bounding box
                pts = np.array([before, *arrived])
                assert (mean >= pts.min(axis=0) - tol).all() and (mean <= pts.max(axis=0) + tol).all(), (i, k)
            checked[int(status[k - 1])] += 1
            held_before = held
    assert sum(checked.values()) == K * sc.n
    assert checked[FRESH] > 0


def test_realtime_trajectories_differ_from_lockstep_by_the_measured_misses(runs):
    """The real-time run is not lockstep: it differs from it, and the difference is there
    from the first step a command arrived late into its step (no deadline skip)."""
    lock_dir, rt_dir, _ = runs
    lock, rt = read_trajectories(lock_dir), read_trajectories(rt_dir)
    np.testing.assert_allclose(rt.t, lock.t, rtol=0, atol=1e-12)
    assert np.array_equal(rt.s[0], lock.s[0])
    assert np.abs(rt.s - lock.s).max() > 0  # commands apply from their arrival, not from the tick


def test_the_clock_starts_once_every_agent_has_answered_step_0(tmp_path):
    """The first message on each route is slow (zenoh resolves it, the router checks it
    against the access rules): at 1,000 Hz every agent missed the first deadlines. Step 0
    is now answered before tick 0, so its command is fresh at tick 1 however fast the rate."""
    path = variant(SCENARIOS / "paper-fig3.toml", tmp_path / "fast.toml", duration="0.05")
    out = run_scenario(path, tmp_path / "run", "--mode", "realtime", "--rate", "1000", "--on-overload", "warn")
    assert out.returncode in (0, UNSAFE_EXIT, DEGRADED_EXIT), out.stderr
    assert _load_only(tmp_path / "run")
    cols = read_scalars(tmp_path / "run" / "recording.rrd", "world/realtime")
    first = {i: int(cols[f"/world/realtime/agent_{i}/status"][1][0, 0]) for i in range(1, 6)}
    assert first == {i: FRESH for i in range(1, 6)}
    rt = json.loads((tmp_path / "run" / "summary.json").read_text())["realtime"]
    assert rt["steps"] == 50 and rt["command_latency_ms"]["count"] >= 5  # step 0's latencies are kept


def test_rate_applies_to_realtime_only():
    with pytest.raises(ValueError, match="only the realtime mode"):
        RunOptions(mode="lockstep", rate=100.0)
    with pytest.raises(ValueError, match="must be positive"):
        RunOptions(mode="realtime", rate=0.0)
    sc = at_rate(load(SCENARIOS / "paper-fig4.toml"), 50.0)
    assert sc.run.dt == 0.02 and sc.run.steps == 500


def test_watchdog_and_overload_options_are_checked_and_default_to_slow():
    assert RunOptions().on_overload == "slow" and RunOptions().command_max_age == 0.05
    with pytest.raises(ValueError, match="on-overload: expected one of slow, stop, warn"):
        RunOptions(mode="realtime", on_overload="panic")
    with pytest.raises(ValueError, match="command-max-age: must be positive"):
        RunOptions(mode="realtime", command_max_age=0.0)


def test_cli_refuses_a_rate_in_lockstep(capsys):
    from formation_swarm.cli.main import main

    assert main(["run", str(SCENARIOS / "paper-fig4.toml"), "--rate", "100"]) == 2
    assert "rate: only the realtime mode has a rate" in capsys.readouterr().err


def test_latest_holds_the_newest_command_and_counts_stale_ones():
    latest = Latest((1, 2), 2, steps=10)
    latest.sent[:4] = 0.0
    cmd = lambda step, x: wire.Command("agent-1", step, 0.0, step, np.array([x, 0.0]))  # noqa: E731
    latest.offer(1, cmd(2, 2.0))
    latest.offer(1, cmd(1, 1.0))  # older than the one held: stale
    latest.offer(1, cmd(7, 7.0))  # its sensing was never sent: stale
    assert latest.stale == 2 and latest.missing() == [2]
    _, held = latest.advance(0.0, 1e9)
    assert held.tolist() == [2, -1]


def test_a_command_applies_from_its_arrival():
    latest = Latest((1,), 1, steps=10)
    latest.sent[:3] = 0.0
    latest.v[0] = [1.0]  # held from the last tick
    latest.pending[0] += [(10.25, np.array([3.0])), (10.75, np.array([5.0]))]
    v, _ = latest.advance(10.0, 11.0)
    assert v[0, 0] == 0.25 * 1.0 + 0.5 * 3.0 + 0.25 * 5.0
    v, _ = latest.advance(11.0, 12.0)  # nothing new: the last command holds
    assert v[0, 0] == 5.0


def test_a_killed_agent_stops_in_place_in_real_time_too(tmp_path):
    path = variant(SCENARIOS / "paper-fig3.toml", tmp_path / "kill.toml", duration="3.0")
    path.write_text(path.read_text() + '\n[[fault]]\nat = 1.0\nduration = 1.0\nkind = "kill"\nagent = 3\n')
    out = run_scenario(path, tmp_path / "run", "--mode", "realtime", "--rate", f"{RATE:g}")
    # law (6): agents 1 and 2 may touch near t = 0.1 s; degraded if agent 3's loss kept the shape off
    assert out.returncode in (0, UNSAFE_EXIT, DEGRADED_EXIT), out.stderr
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert all(r.startswith(("the formation never converged", "real-time deadlines")) for r in summary.get("degraded", []))
    assert all(u.startswith("collision") for u in summary["unsafe"]) and summary["faults"]["kills"] == 1
    tr = read_trajectories(tmp_path / "run")
    k = int(round(1.0 * RATE)) + 1  # killed at the tick of t = 1 s: from the next step it stands still
    assert (tr.s[k:, 2] == tr.s[k, 2]).all()
    assert not (tr.s[:k, 2] == tr.s[k, 2]).all(axis=1).all()


def test_overload_slows_down_each_full_window_until_deadlines_hold_then_reports_it():
    from formation_swarm.world.overload import OVERLOAD_MISS_RATE, SLOW_FACTOR, Overload

    ov = Overload(dt=0.01, action="slow", window=10)
    actions = [ov.step(k, 5, 5) for k in range(30)]  # every command misses
    assert actions.count("slowed") == 3 and actions[9] == "slowed" and actions[19] == "slowed"
    assert ov.period == pytest.approx(0.01 * SLOW_FACTOR**3) and ov.overloaded
    for k in range(30, 40):  # now deadlines hold: the next full window ends the interval
        assert ov.step(k, 0, 5) is None
    assert not ov.overloaded and ov.intervals[0]["start_step"] == 9 and ov.intervals[0]["end_step"] == 39
    n = ov.numbers()
    assert n["slowdown"] == pytest.approx(SLOW_FACTOR**3) and n["settled_miss_rate"] == 0.0
    assert n["settled_from_step"] == 29 and n["settled_miss_rate"] <= OVERLOAD_MISS_RATE
    levels = [lv for lv, _ in ov.take_events()]
    assert levels == ["WARN", "WARN", "WARN", "WARN", "INFO"]  # overload, three slowdowns, over


def test_overload_stop_asks_to_end_the_run_and_warn_only_logs():
    from formation_swarm.world.realtime import Overload

    stop, warn = Overload(0.01, "stop", window=10), Overload(0.01, "warn", window=10)
    assert [stop.step(k, 3, 10) for k in range(10)][-1] == "stop"
    assert {warn.step(k, 3, 10) for k in range(20)} == {None} and warn.period == 0.01 and warn.overloaded
    assert [stop.step(k, 2, 10) for k in range(10, 20)] == [None] * 10  # 20 % is not more than 20 %
    assert not stop.overloaded


def test_a_halted_command_stops_applying_until_a_new_one_arrives():
    latest = Latest((1,), 1, steps=10)
    latest.sent[:3] = 0.0
    latest.v[0] = [2.0]
    latest.halt([0])
    v, _ = latest.advance(0.0, 1.0)
    assert v[0, 0] == 0.0
    latest.pending[0].append((1.5, np.array([4.0])))
    v, _ = latest.advance(1.0, 2.0)
    assert v[0, 0] == 2.0  # zero until the arrival at 1.5, then 4
