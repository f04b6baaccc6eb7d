"""Stopping a run: Ctrl-C (SIGINT) or SIGTERM to the launcher, or a process that dies.
No orphan processes, the recordings are still merged, and summary.json says what happened."""

import json
import os
import signal

import pytest

from launcher import recording
from launcher.export import read_trajectories
from tests.conftest import SCENARIOS, pid_alive, run_pids, variant


def _start_long_run(tmp_path, launcher):
    scenario = variant(SCENARIOS / "paper-fig4.toml", tmp_path / "long.toml", duration="60.0")
    run_dir = tmp_path / "run"
    lz = launcher(["run", str(scenario), "--out", str(run_dir)], run_dir)
    # The world writes its recording as it goes; wait for the first flushed steps.
    lz.wait_for(lambda: (run_dir / "world.rrd").exists() and (run_dir / "world.rrd").stat().st_size > 200_000,
                90, "the first recorded steps")
    return lz, run_dir


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_signal_to_launcher_stops_everything_and_keeps_the_recording(tmp_path, launcher, sig):
    lz, run_dir = _start_long_run(tmp_path, launcher)
    pids = run_pids(run_dir)
    assert len(pids) == 6
    lz.proc.send_signal(sig)
    out = lz.wait(60)
    assert out.returncode == 130, out.stderr
    assert not [role for role, pid in pids.items() if pid_alive(pid)]
    s = json.loads((run_dir / "summary.json").read_text())
    assert s["status"] == "interrupted" and 0 < s["steps"] < 60000
    assert all(p["exit_code"] is not None for p in s["processes"].values())
    assert recording.verify(run_dir / "recording.rrd").returncode == 0
    tr = read_trajectories(run_dir)
    assert len(tr.t) == s["steps"] + 1  # every step the world made is in the recording


def test_a_killed_agent_fails_the_run_with_a_clear_message(tmp_path, launcher):
    lz, run_dir = _start_long_run(tmp_path, launcher)
    pids = run_pids(run_dir)
    os.kill(pids["agent-3"], signal.SIGKILL)
    out = lz.wait(60)
    assert out.returncode == 1
    assert "agent-3" in out.stderr or "agent(s) [3]" in out.stderr
    assert not [role for role, pid in pids.items() if pid_alive(pid)]
    s = json.loads((run_dir / "summary.json").read_text())
    assert s["status"] == "failed"
    assert s["processes"]["agent-3"]["exit_code"] == -signal.SIGKILL
    assert s["recording"] == "recording.rrd"
    assert len(read_trajectories(run_dir).t) == s["steps"] + 1
