"""Real time past what the link carries: the swarm slows down or stops, it never flies apart.

The load is made on purpose and is the same on any machine: a `delay` fault with
`commands = true` holds every agent's command to the world for 0.1 s of wall time (a slow
link to the world), five steps at 50 Hz, twice the command watchdog's default age of
0.05 s. No assertion reads the wall clock: each compares what the run measured with what
the scenario and the fault imply.

The set-up is Fig. 4's (law 7) at 50 Hz with `max_speed = 3`: without the limit, Euler
with a 20 ms step under law (7) is unstable (docs/architecture.md); with it the reference
keeps every pair 0.38 m apart or more.
"""

import json

import numpy as np
import pytest

from formation_swarm.core import metrics
from formation_swarm.core.kinematics import obstacle_distances, obstacles_at
from formation_swarm.core.reference import run_reference
from formation_swarm.recording.read import read_scalars, read_trajectories
from formation_swarm.rundir.summary import DEGRADED_EXIT, UNSAFE_EXIT
from formation_swarm.scenario import load
from formation_swarm.world.overload import OVERLOAD_MISS_RATE
from formation_swarm.world.realtime import FRESH
from tests.conftest import SCENARIOS, run_scenario, variant

RATE = 50.0
DELAY = 0.1  # s of wall time each command is held: 5 steps
LIMIT = 3.0  # m/s
FAULT_AT = 1.0  # s


def _scenario(folder, duration: float, fault_duration: float):
    path = variant(SCENARIOS / "paper-fig4.toml", folder / "slow-link.toml", duration=f"{duration}",
                   d=f"0.5\nmax_speed = {LIMIT}")
    path.write_text(path.read_text() + f'\n[[fault]]\nkind = "delay"\nat = {FAULT_AT}\nduration = {fault_duration}\n'
                                       f'seconds = {DELAY}\ncommands = true\n')
    return path


def _run(folder, duration, fault_duration, *flags):
    path = _scenario(folder, duration, fault_duration)
    out = run_scenario(path, folder / "run", "--mode", "realtime", "--rate", f"{RATE:g}", *flags)
    return path, folder / "run", out


@pytest.fixture(scope="module")
def warned(tmp_path_factory):
    """The link is slow from t = 1 s to t = 2 s; the world only warns about the overload."""
    return _run(tmp_path_factory.mktemp("warn"), 3.0, 1.0, "--on-overload", "warn")


@pytest.fixture(scope="module")
def slowed(tmp_path_factory):
    """The link stays slow from t = 1 s to the end; the world slows down (the default)."""
    return _run(tmp_path_factory.mktemp("slow"), 5.0, 4.0)


def _covering(intervals, t):
    """The overload intervals open at simulated time t."""
    return [iv for iv in intervals if iv["start"] <= t and (iv["end"] is None or iv["end"] > t)]


def _errors(sc, tr):
    edges = np.array([[sc.index(i), sc.index(j)] for i, j in sc.graph.sensing])
    return metrics.formation_errors(tr.s, sc.delta, edges)


def _is_safe(run_dir, summary, settled=True):
    """No collision, no agent faster than the limit, the shape error bounded by its start
    (and, for a run that went on after the overload, well below it at the end)."""
    sc = load(run_dir / "scenario.toml")  # at the rate: dt = 1/50
    tr = read_trajectories(run_dir)
    assert metrics.min_distances(tr.s)[0].min() > sc.control.collision_distance
    assert summary["collisions"]["pairs"] == 0 and not summary["diverged"] and summary["unsafe"] == []
    speed = np.linalg.norm(np.diff(tr.s, axis=0), axis=2) / sc.run.dt
    assert speed.max() <= LIMIT * (1 + 1e-9)
    assert summary["max_speed"]["value"] <= LIMIT * (1 + 1e-12)
    err = _errors(sc, tr)
    assert err.max() <= 1.1 * err[0]
    if settled:
        assert err[-1] < 0.25 * err[0]
    return sc, tr


def test_a_slow_link_stops_the_swarm_in_place_and_the_summary_says_so(warned):
    _, run_dir, out = warned
    assert out.returncode == DEGRADED_EXIT, out.stderr  # safe, but a third of the deadlines missed
    s = json.loads((run_dir / "summary.json").read_text())
    assert s["status"] == "degraded" and s["degraded"][0].startswith("real-time deadlines: ")
    sc, tr = _is_safe(run_dir, s)
    rt = s["realtime"]
    # Every agent (the leader too) was stopped by the watchdog and moved again after the fault.
    assert rt["watchdog"]["stops"] >= sc.n and rt["watchdog"]["resumes"] >= sc.n
    assert s["faults"]["watchdog_stops"] == rt["watchdog"]["stops"]
    # From three steps into the fault (a command answering step k0 - 1 is 0.06 s old at
    # tick k0 + 3) to its end, no command was young enough: nobody moved.
    k0, k1 = int(FAULT_AT * RATE), int((FAULT_AT + 1.0) * RATE)
    still = tr.s[k0 + 4: k1 + 1]
    assert (still == still[0]).all()
    assert rt["watchdog"]["steps"] >= sc.n * (k1 - k0 - 4)
    # The overload is seen during the fault (a loaded machine may add intervals of its own).
    ov = rt["overload"]
    assert ov["on_overload"] == "warn" and ov["slowdown"] == 1.0
    assert _covering(ov["intervals"], FAULT_AT + 0.8)
    # The printed summary says the same.
    assert "OVERLOAD: " in out.stderr and "on-overload warn" in out.stderr
    assert f"command watchdog (0.05 s): {rt['watchdog']['stops']} stop(s)" in out.stderr
    assert "collisions: none" in out.stderr


def test_the_watchdog_is_visible_per_step_in_the_recording(warned):
    _, run_dir, _ = warned
    cols = read_scalars(run_dir / "recording.rrd", "world/realtime")
    k0 = int(FAULT_AT * RATE)
    for i in range(1, 6):
        status = cols[f"/world/realtime/agent_{i}/status"][1].ravel()
        age = cols[f"/world/realtime/agent_{i}/sensing_age"][1].ravel()
        # inside the fault the applied command is always late and at least 3 steps old
        assert (status[k0 + 4: k0 + 45] != FRESH).all() and (age[k0 + 4: k0 + 45] >= 3).all()


def test_on_overload_slow_slows_down_until_deadlines_hold_and_says_by_how_much(slowed):
    _, run_dir, out = slowed
    assert out.returncode == 0, out.stderr
    s = json.loads((run_dir / "summary.json").read_text())
    assert s["status"] == "completed" and s["steps"] == 250
    _is_safe(run_dir, s)
    ov = s["realtime"]["overload"]
    assert ov["on_overload"] == "slow" and ov["slowdowns"]
    # A command held 0.1 s can only be fresh when a step takes longer than that on the wall
    # clock: the world must have slowed at least DELAY * RATE = 5 times.
    assert ov["slowdown"] >= DELAY * RATE and ov["period_s"] == pytest.approx(ov["slowdown"] / RATE)
    # ... and then deadlines held: the overload of the fault ended, few misses since the
    # last slowdown.
    (during,) = _covering(ov["intervals"], FAULT_AT + 0.8)
    assert during["end"] is not None
    assert ov["settled_miss_rate"] is not None and ov["settled_miss_rate"] <= 2 * OVERLOAD_MISS_RATE
    status = np.stack([read_scalars(run_dir / "recording.rrd", "world/realtime")[f"/world/realtime/agent_{i}/status"][1]
                       .ravel() for i in range(1, 6)])
    after = status[:, ov["settled_from_step"] + 1:]
    assert (after != FRESH).mean() == pytest.approx(ov["settled_miss_rate"], abs=1e-12)
    assert f"{ov['slowdown']:.3g} x slower than real time" in out.stderr


def test_on_overload_stop_ends_the_run_with_a_clear_status(tmp_path):
    _, run_dir, out = _run(tmp_path, 3.0, 2.0, "--on-overload", "stop")
    assert out.returncode == 1, out.stderr
    s = json.loads((run_dir / "summary.json").read_text())
    assert s["status"] == "overloaded" and s["failure"].startswith("overloaded: ")
    assert "--on-overload stop ended the run" in s["failure"]
    assert s["steps"] <= (FAULT_AT + 1.0) * RATE  # a window after the fault began (or earlier on a loaded machine)
    _is_safe(run_dir, s, settled=False)  # it stopped 0.1 s into the fault
    assert "paper-fig4: overloaded (overloaded: " in out.stderr
    assert all(p["exit_code"] == 0 for p in s["processes"].values())  # stopped on purpose, nobody crashed


def test_a_lockstep_run_with_a_speed_limit_equals_the_reference_and_reports_the_clips(tmp_path):
    path = variant(SCENARIOS / "paper-fig4.toml", tmp_path / "limited.toml", duration="0.8",
                   d=f"0.5\nmax_speed = {LIMIT}")
    out = run_scenario(path, tmp_path / "run")
    assert out.returncode == 0, out.stderr
    sc = load(path)
    tr, ref = read_trajectories(tmp_path / "run"), run_reference(sc)
    assert np.array_equal(tr.s, ref.s)
    s = json.loads((tmp_path / "run" / "summary.json").read_text())
    clips = s["speed_limit"]
    assert clips["max_speed"] == LIMIT and clips["clipped"] > 0 and clips["first"]["t"] == 0.0
    assert clips["agents"] and set(clips["agents"]) <= {"2", "3", "4", "5"}  # the leader stays below the limit
    assert f"max_speed {LIMIT:g} m/s clipped {clips['clipped']} agent-step(s)" in out.stderr


def test_fig3_collision_makes_the_run_unsafe_not_completed(tmp_path):
    path = variant(SCENARIOS / "paper-fig3.toml", tmp_path / "fig3.toml", duration="0.3")
    out = run_scenario(path, tmp_path / "run")
    assert out.returncode == UNSAFE_EXIT, out.stderr
    s = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert s["status"] == "unsafe" and s["failure"].startswith("collision: ")
    assert f"COLLISIONS: {s['collisions']['pairs']} pair(s) closer than 0.03 m" in out.stderr


def test_an_agent_inside_an_obstacle_makes_the_run_unsafe(tmp_path):
    # Fig. 5 under law (6), which has no repulsion: agents drive into an obstacle from t = 1.9 s.
    path = variant(SCENARIOS / "paper-fig5.toml", tmp_path / "fig5.toml", duration="2.2", dt="0.002")
    path.write_text(path.read_text().replace('law = "eq7"', 'law = "eq6"'))
    sc = load(path)
    tr = run_reference(sc)
    gaps = np.array([obstacle_distances(p, obstacles_at(sc.all_obstacles, t)) for p, t in zip(tr.s, tr.t)])
    inside = (gaps < 0).any(axis=(1, 2))
    assert inside.any()
    out = run_scenario(path, tmp_path / "run")
    assert out.returncode == UNSAFE_EXIT, out.stderr
    s = json.loads((tmp_path / "run" / "summary.json").read_text())
    first = int(np.argmax(inside))
    agent, obstacle = np.unravel_index(int(np.argmin(gaps[first])), gaps[first].shape)
    assert s["status"] == "unsafe" and s["collisions"]["pairs"] == 0
    assert s["inside_obstacle"] == {"steps": int(inside.sum()), "first": {
        "t": pytest.approx(tr.t[first]), "agent": sc.ids[agent], "obstacle": int(obstacle)}}
    assert s["failure"].startswith(f"obstacle: agent {sc.ids[agent]} inside obstacle {obstacle} at t = {tr.t[first]:.3f} s")
    assert "INSIDE AN OBSTACLE" in out.stderr
    assert f"minimum agent-obstacle distance {s['min_obstacle_distance']['value']:.4f} m" in out.stderr
