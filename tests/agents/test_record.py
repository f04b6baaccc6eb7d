"""When an agent flushes its recording: on a grid of FLUSH_PERIOD from its first step, at
its own phase in real time (agents started together must not all stall in one step),
at the same phase for all in lockstep."""

import numpy as np

from formation_swarm import recording
from formation_swarm.agents import record
from formation_swarm.agents.record import AgentRecorder
from formation_swarm.bus import wire
from formation_swarm.core.controller import Terms


def _flush_times(tmp_path, monkeypatch, agent_id: int, stagger: bool, start: float) -> list[float]:
    clock = [0.0]
    monkeypatch.setattr(record.time, "monotonic", lambda: clock[0])
    rec = AgentRecorder(tmp_path / f"a{agent_id}.rrd", "r", agent_id, 2, (1,), 0.01, stagger=stagger)
    flushed = []
    monkeypatch.setattr(rec.columns, "flush", lambda: flushed.append(clock[0]))
    zero, none = np.zeros(2), np.zeros((0, 2))
    terms = Terms(zero, zero, zero, zero, zero, False)
    clock[0] = start  # the run starts long after the process made its recorder
    for k in range(500):  # 5 s of steps at 100 Hz
        rec.step(wire.Sensing("world", k, k * 0.01, k, (1,), np.ones((1, 2)), (), none, none, none, np.zeros(0),
                              none, np.zeros((0, 8))), terms)
        clock[0] += 0.01
    monkeypatch.undo()
    recording.close_stream(rec.rec)
    return flushed


def test_real_time_agents_flush_at_their_own_phases_every_period(tmp_path, monkeypatch):
    a = _flush_times(tmp_path, monkeypatch, 2, True, start=3.0)
    b = _flush_times(tmp_path, monkeypatch, 3, True, start=3.0)
    for times in (a, b):
        assert len(times) >= 4
        np.testing.assert_allclose(np.diff(times), recording.FLUSH_PERIOD, atol=0.011)  # the grid is kept
    assert abs(a[0] - b[0]) > 0.1  # not in the same step: phases 0.24 and 0.85 of the period


def test_lockstep_agents_flush_together_a_period_after_their_first_step(tmp_path, monkeypatch):
    a = _flush_times(tmp_path, monkeypatch, 2, False, start=3.0)
    b = _flush_times(tmp_path, monkeypatch, 3, False, start=3.0)
    assert a == b and abs(a[0] - (3.0 + recording.FLUSH_PERIOD)) <= 0.011
