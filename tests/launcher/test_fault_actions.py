"""The launcher's side of `kill` faults, on notices fed to it directly (no processes): a
flood of notices never starts processes without bound, and a notice naming an agent the
scenario does not have does nothing."""

import io

from formation_swarm.bus import wire
from formation_swarm.launcher.actions import MAX_RESTARTS, FaultActions
from formation_swarm.scenario import load, parse_fault
from tests.conftest import SCENARIOS


class Gone:
    """A child process that has already exited: nothing to signal."""

    def __init__(self, role: str):
        self.role, self.killed_by_fault = role, False
        self.proc = type("P", (), {"pid": 0})()

    def poll(self):
        return 0


def _notice(index: int, phase: str, agent: int) -> bytes:
    f = parse_fault({"kind": "kill", "at": 0.0, "agent": agent, "duration": 0.001, "restart": True}, "fault")
    return wire.encode(wire.FaultNotice("world", index, 0.0, index, phase, index, f))


def test_a_flood_of_kill_restart_notices_starts_a_bounded_number_of_processes():
    sc = load(SCENARIOS / "paper-fig4.toml")
    children = [Gone("world")] + [Gone(f"agent-{i}") for i in sc.ids]
    started = []

    def spawn(i, n):
        started.append((i, n))
        child = Gone(f"agent-{i}.r{n}")
        children.append(child)
        return child

    out = io.StringIO()
    actions = FaultActions(sc, children, spawn, out)
    for k in range(10 * MAX_RESTARTS):
        actions.on_notice(_notice(k, "start", 2))
        actions.on_notice(_notice(k, "end", 2))
    assert started == [(2, n) for n in range(1, MAX_RESTARTS + 1)]
    assert out.getvalue().count("no more restarts") == 1


def test_a_notice_for_an_agent_the_scenario_lacks_does_nothing():
    sc = load(SCENARIOS / "paper-fig4.toml")
    started = []
    actions = FaultActions(sc, [Gone("world")], lambda i, n: started.append(i), io.StringIO())
    assert actions.on_notice(_notice(0, "end", 99)) is False
    assert started == []
