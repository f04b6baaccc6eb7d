"""Robots in the loop: `formation run` with `[world] kind = "ros2"` drives fake robots
(tests/swarm/fake_robots.py: one rclpy node per robot, x' = the Twist it last got, its
PoseStamped at 100 Hz) with the agents unchanged. The swarm of Fig. 4 reaches its shape on
them with no collision and a recording that verifies; a robot whose pose stops arriving
gets a zero Twist within the bound; a SIGKILLed launcher leaves every robot with a zero
Twist as the last it received.

Each test runs in its own ROS 2 domain (odd ids: the bridge's tests use even ones), with
discovery on this host only and rclpy's logs in the test's folder.
"""

from __future__ import annotations

import importlib.util
import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from formation_swarm import recording
from formation_swarm.recording.read import read_trajectories
from tests.conftest import ROOT, SCENARIOS, Launcher, pid_alive, run_pids, run_scenario, variant

pytestmark = pytest.mark.skipif(
    any(importlib.util.find_spec(m) is None for m in ("rclpy", "geometry_msgs")),
    reason="the ROS 2 world needs the ros2 extra: pip install -e '.[test,ros2]'")

ROBOT_RATE = 100.0  # Hz: each fake robot's poses
RATE = 50.0  # Hz, the world's: at 100 Hz a loaded 2-core machine fell behind, --on-overload slow
# stretched the steps 3.4 times, and the sign law chattered out of the band computed for dt
POSE_TIMEOUT = 0.2  # s
MAX_SPEED = 3.0  # m/s, the robots' actuators
RCLPY_LIB = "_rclpy_pybind11"  # rclpy's extension module, in /proc/PID/maps once imported
PAUSED, PAUSE_AFTER, PAUSE_FOR = 5, 0.8, 0.6  # agent 5's robot loses its pose 0.8 s in, for 0.6 s


def _ros_env(folder: Path) -> dict[str, str]:
    (folder / "ros" / "log").mkdir(parents=True, exist_ok=True)
    return {"ROS_HOME": str(folder / "ros"), "ROS_LOG_DIR": str(folder / "ros" / "log"),
            "ROS_DOMAIN_ID": str(21 + 2 * (os.getpid() % 40)), "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}


def _scenario(folder: Path, duration: float) -> Path:
    """Fig. 4 on robots: law (7) at RATE, speeds limited to MAX_SPEED."""
    path = variant(SCENARIOS / "paper-fig4.toml", folder / "fig4-ros2.toml", duration=f"{duration}",
                   d=f"0.5\nmax_speed = {MAX_SPEED}")
    path.write_text(path.read_text() + f'\n[world]\nkind = "ros2"\npose_timeout = {POSE_TIMEOUT}\n')
    return path


class FakeRobots:
    """The fake robots' process, started by the test and stopped by its pid."""

    def __init__(self, scenario: Path, out: Path, *extra: str):
        out.mkdir()
        self.out = out
        self.log = (out / "robots.log").open("w")
        self.proc = subprocess.Popen([sys.executable, "-m", "tests.swarm.fake_robots", str(scenario), str(out),
                                      "--rate", f"{ROBOT_RATE:g}", *extra], cwd=ROOT, stdout=self.log, stderr=self.log)

    def twists(self, i: int) -> list[dict]:
        path = self.out / f"robot_{i}.jsonl"
        lines = path.read_text().splitlines() if path.exists() else []
        return [json.loads(line) for line in lines if line.endswith("}")]  # a line being written is left out

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
        self.proc.wait()
        self.log.close()


@pytest.fixture(scope="module")
def fig4_on_robots(tmp_path_factory):
    """One 3 s run of Fig. 4 on fake robots, with the live bridge (`--ros2`); agent 5's robot
    loses its pose for a while."""
    folder = tmp_path_factory.mktemp("ros2")
    path = _scenario(folder, 3.0)
    with pytest.MonkeyPatch.context() as mp:
        for k, v in _ros_env(folder).items():
            mp.setenv(k, v)
        robots = FakeRobots(path, folder / "robots", "--pause", f"{PAUSED}:{PAUSE_AFTER}:{PAUSE_FOR}")
        try:
            out = run_scenario(path, folder / "run", "--mode", "realtime", "--rate", f"{RATE:g}", "--ros2",
                               timeout=120)
        finally:
            robots.stop()
    return path, folder / "run", out, robots


def test_the_swarm_reaches_the_formation_on_fake_robots(fig4_on_robots):
    path, run_dir, out, robots = fig4_on_robots
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["status"] in ("completed", "degraded"), (summary["status"], summary["failure"], out.stderr)
    # Reached: the error entered the band the sign law chatters in at this dt (the run's own
    # formation_error_band, about 1.4 m here, from 9.4 m at the start) and stayed there.
    assert summary["convergence_time"] is not None
    assert summary["final_formation_error"] < summary["formation_error_band"]
    # No collision: no pair ever closer than the summary's collision distance (3 cm). The
    # closest pair came within 0.17-0.22 m here (delays of a loaded machine), not 0.5 m = d.
    assert summary["collisions"]["pairs"] == 0
    assert summary["min_distance"]["value"] > summary["collisions"]["distance"]
    assert recording.verify(run_dir / "recording.rrd").returncode == 0
    # What the world recorded is what it measured: the robots' poses, each starting exactly
    # at its scenario start. The last Twist every robot got is a zero. (How far a robot went
    # between the last pose recorded and that zero is left alone: on a machine that stalls
    # the world's loop it is the stall times max_speed, with no bound a test could state.)
    tr = read_trajectories(run_dir)
    for r, agent in enumerate(tr.ids):
        got = robots.twists(agent)
        assert np.array_equal(tr.s[0, r], np.array(_start(path, agent)))
        assert np.allclose(got[-1]["v"], 0.0), agent


def test_a_robot_whose_pose_stops_gets_a_zero_twist_within_the_bound(fig4_on_robots):
    _, run_dir, _, robots = fig4_on_robots
    lines = robots.twists(PAUSED)
    t_pause = next(x["t"] for x in lines if x.get("event") == "pause")
    t_resume = next(x["t"] for x in lines if x.get("event") == "resume")
    during = [x for x in lines if "v" in x and t_pause < x["t"] < t_resume]
    # Where the zeros start that last until the poses come back (a loaded machine adds
    # single zeros before: the watchdog holding an agent whose command came late).
    moving = [k for k, x in enumerate(during) if any(x["v"])]
    first_zero = moving[-1] + 1 if moving else 0
    assert first_zero < len(during), "no zero Twist while the pose was lost"
    # The bound: pose_timeout after the last pose, plus the world's tick that sees it (1/RATE)
    # and the way back; 0.15 s of room for a loaded machine, under the pause's 0.6 s.
    assert during[first_zero]["t"] - t_pause < POSE_TIMEOUT + 0.15
    assert any(any(x["v"]) for x in lines if "v" in x and x["t"] > t_resume)  # and moved again after
    numbers = json.loads((run_dir / "summary.json").read_text())["realtime"]["robots"]
    assert numbers["pose_timeouts_by_agent"].get(str(PAUSED), 0) >= 1
    assert numbers["poses_back"] >= 1


def test_the_bridge_shows_the_robots_live(fig4_on_robots):
    """The ROS 2 world serves its state to the bridge as the simulated one does: the bridge
    of `--ros2` republished the robots' states while they moved, and ended with the run."""
    _, run_dir, _, _ = fig4_on_robots
    log = (run_dir / "bridge.log").read_text()
    last = re.search(r"bridge: the run has ended; (\d+) states republished, steps (\d+)-(\d+)", log)
    assert last, log
    states, first, final = map(int, last.groups())
    steps = json.loads((run_dir / "summary.json").read_text())["steps"]
    # 3 s of wall time at most one state per 20 ms (STATE_PERIOD): about 150; a loaded machine sends fewer.
    assert states >= 20 and first < final <= steps, (states, first, final, steps)


def test_a_run_on_robots_exports_as_a_bag(fig4_on_robots, tmp_path):
    """`formation export --mcap` takes a run on robots as any run: one measured pose per
    agent and recorded step."""
    pytest.importorskip("mcap", reason="the ros2 extra is not installed (pip install -e '.[ros2]')")
    from mcap.reader import make_reader

    from formation_swarm.cli.main import main

    _, run_dir, _, _ = fig4_on_robots
    assert main(["export", str(run_dir), "--mcap", str(tmp_path / "robots.mcap")]) == 0
    tr = read_trajectories(run_dir)
    with open(tmp_path / "robots.mcap", "rb") as f:
        summary = make_reader(f).get_summary()
    counts = {summary.channels[c].topic: n for c, n in summary.statistics.channel_message_counts.items()}
    assert {i: counts[f"/formation/agent_{i}/pose"] for i in tr.ids} == {i: len(tr.t) for i in tr.ids}


def _start(path: Path, agent: int) -> tuple[float, ...]:
    from formation_swarm.scenario import load
    return load(path).agent(agent).start


def test_a_sigkilled_launcher_leaves_every_robot_with_a_zero_twist(tmp_path, monkeypatch):
    path = _scenario(tmp_path, 60.0)
    for k, v in _ros_env(tmp_path).items():
        monkeypatch.setenv(k, v)
    robots = FakeRobots(path, tmp_path / "robots")
    run_dir = tmp_path / "run"
    lz = Launcher(["run", str(path), "--out", str(run_dir), "--mode", "realtime", "--rate", f"{RATE:g}"], run_dir)
    try:
        ids = range(1, 6)
        lz.wait_for(lambda: all(any(any(x["v"]) for x in robots.twists(i)) for i in ids), 90,
                    "every robot moving")
        pids = run_pids(run_dir)
        # rclpy (and its DDS threads) only in the forked world, never in the fork server.
        server = json.loads((run_dir / "run.json").read_text())["fork_server"]
        assert RCLPY_LIB not in Path(f"/proc/{server}/maps").read_text()
        assert RCLPY_LIB in Path(f"/proc/{pids['world']}/maps").read_text()
        assert all(RCLPY_LIB not in Path(f"/proc/{pid}/maps").read_text() for r, pid in pids.items() if r != "world")
        lz.proc.send_signal(signal.SIGKILL)
        lz.proc.wait(10)
        deadline = time.monotonic() + 30  # a bounded wait: the world gets SIGTERM through the fork server
        while pid_alive(pids["world"]) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert not pid_alive(pids["world"])
        time.sleep(0.2)  # nothing may come after the world is gone; this would show it
        for i in ids:
            last = robots.twists(i)[-1]
            assert last["v"] == [0.0, 0.0, 0.0], (i, last)
        world = json.loads((run_dir / "world.json").read_text())
        assert world["status"] == "interrupted"
    finally:
        lz.cleanup()
        robots.stop()
