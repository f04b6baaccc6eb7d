"""Stopping a run: Ctrl-C (SIGINT) or SIGTERM to the launcher, or a process that dies.
No orphan processes, the recordings are still merged, and summary.json says what happened."""

import json
import os
import signal

import numpy as np
import pytest

from formation_swarm import recording
from formation_swarm.recording.read import read_text_log, read_trajectories
from formation_swarm.rundir.summary import DEGRADED_EXIT
from tests.conftest import SCENARIOS, pid_alive, run_pids, variant


def _start_long_run(tmp_path, launcher, duration="60.0"):
    scenario = variant(SCENARIOS / "paper-fig4.toml", tmp_path / "long.toml", duration=duration)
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
    assert s["failure"] == {signal.SIGINT: "interrupted by Ctrl-C (SIGINT to the launcher)",
                            signal.SIGTERM: "interrupted by SIGTERM to the launcher"}[sig]
    assert all(p["exit_code"] is not None for p in s["processes"].values())
    assert recording.verify(run_dir / "recording.rrd").returncode == 0
    tr = read_trajectories(run_dir)
    assert len(tr.t) == s["steps"] + 1  # every step the world made is in the recording


def test_a_sigkilled_agent_stops_in_place_and_the_run_completes(tmp_path, launcher):
    lz, run_dir = _start_long_run(tmp_path, launcher, duration="6.0")
    pids = run_pids(run_dir)
    os.kill(pids["agent-3"], signal.SIGKILL)
    out = lz.wait(120)
    assert out.returncode == DEGRADED_EXIT, out.stderr  # it completes, degraded: agent 3 is lost for good
    assert "warning: agent-3 was killed by SIGKILL; the swarm goes on without it" in out.stderr
    assert not [role for role, pid in pids.items() if pid_alive(pid)]
    s = json.loads((run_dir / "summary.json").read_text())
    assert s["status"] == "degraded" and s["steps"] == 6000
    assert "never readmitted: agent-3 (exit -9)" in " ".join(s["degraded"])
    assert s["processes"]["agent-3"]["exit_code"] == -signal.SIGKILL
    assert s["faults"]["deaths"] == 1 and s["faults"]["unexpected_exits"] == {"agent-3": -signal.SIGKILL}
    assert s["recording"] == "recording.rrd"
    assert recording.verify(run_dir / "recording.rrd").returncode == 0
    tr = read_trajectories(run_dir)
    assert len(tr.t) == s["steps"] + 1
    # From its death on, agent 3 stands where it was: its position stops changing.
    moves = np.abs(np.diff(tr.s[:, 2], axis=0)).sum(axis=1)
    last_move = int(np.flatnonzero(moves > 0)[-1])
    assert 0 < last_move < 5500 and (moves[last_move + 1:] == 0).all()
    events = read_text_log(run_dir / "recording.rrd", "log/world")
    assert any("agent 3 died at step" in e for e in events)
