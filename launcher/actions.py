"""Faults from the launcher's side: carrying out `kill` faults (SIGKILL by pid, a fresh
process on restart) when the world announces them. `formation fault` (cli/inject.py)
publishes a fault into a running swarm; the world validates and announces it.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TextIO

from formation_swarm.bus import keys, wire

MAX_RESTARTS = 8  # fresh processes per agent and run, beyond its scheduled restarts


class FaultActions:
    """What the launcher does on the world's fault notices (`world/faults`).

    Only the world may publish them (bus.access); still, a notice naming no agent of the
    scenario is ignored, and an agent is restarted at most `MAX_RESTARTS` times more than
    its scheduled `kill` faults with `restart` ask for, so no stream of notices can start
    processes without bound.
    """

    def __init__(self, scenario, children: list, spawn_agent: Callable[[int, int], object], stream: TextIO):
        self.sc, self.children, self.spawn_agent, self.stream = scenario, children, spawn_agent, stream
        self.restarts: dict[int, int] = {}
        self.ids = set(scenario.ids)
        self.refused: set[int] = set()  # agents whose restart bound was reached (warned once)

    def restart_bound(self, agent: int) -> int:
        scheduled = sum(1 for f in self.sc.faults if f.kind == "kill" and f.restart and f.agent == agent)
        return scheduled + MAX_RESTARTS

    def current(self, agent: int):
        """The newest process of `agent` (a restart is a new process)."""
        name = keys.sender_name(agent)
        mine = [c for c in self.children if c.role == name or c.role.startswith(name + ".r")]
        return mine[-1] if mine else None

    def on_notice(self, payload: bytes, stopping: bool = False) -> bool:
        """Act on one notice; True if a process was started (run.json must be rewritten)."""
        try:
            msg = wire.decode(payload, wire.FaultNotice, self.sc.run.dim, "world")
        except wire.WireError:
            return False
        f = msg.fault
        if f.kind != "kill" or msg.phase not in ("start", "end") or f.agent not in self.ids:
            return False
        c = self.current(f.agent)
        if msg.phase == "start":
            if c is not None and c.poll() is None:
                c.killed_by_fault = True
                c.proc.kill()  # by pid, here or through its host (a placement.RemoteProc)
                self.stream.write(f"fault #{msg.index}: killed {c.role} (pid {c.proc.pid}) at t = {msg.t:.3f} s\n")
            return False
        if f.restart and not stopping:
            if self.restarts.get(f.agent, 0) >= self.restart_bound(f.agent):
                if f.agent not in self.refused:
                    self.refused.add(f.agent)
                    self.stream.write(f"warning: fault #{msg.index}: agent {f.agent} was restarted "
                                      f"{self.restarts[f.agent]} times; no more restarts of it in this run\n")
                return False
            n = self.restarts.get(f.agent, 0) + 1
            self.restarts[f.agent] = n
            if c is not None and c.poll() is None:  # never two processes for one agent
                c.killed_by_fault = True
                c.proc.kill()
                c.proc.wait()
            new = self.spawn_agent(f.agent, n)
            self.stream.write(f"fault #{msg.index}: restarted agent {f.agent} as {new.role} (pid {new.proc.pid}) "
                              f"at t = {msg.t:.3f} s\n")
            return True
        return False
