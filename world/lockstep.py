"""Lockstep: the world waits for every agent's command of step k (up to the step deadline)
before it integrates eq. (1). Deterministic, as fast as the slowest agent."""

from __future__ import annotations

import threading
import time

import numpy as np

from formation_swarm.bus import wire


class Lockstep:
    """The commands of the step in progress; filled from the zenoh callback thread."""

    def __init__(self, ids: tuple[int, ...], dim: int):
        self.ids = ids
        self.row = {i: r for r, i in enumerate(ids)}
        self.v = np.zeros((len(ids), dim))
        self.agreed = np.tile([1.0, 0.0], (len(ids), 1))  # (σ, θ) each agent applied
        self.evading = np.zeros(len(ids), dtype=bool)  # Ω_i of each agent's last command
        self.got = np.zeros(len(ids), dtype=bool)
        self.expect = np.ones(len(ids), dtype=bool)  # the agents the step waits for
        self.accept = np.ones(len(ids), dtype=bool)  # the agents whose command counts
        self.step = -1
        self.lock = threading.Lock()
        self.complete = threading.Event()
        self.stale = 0
        self.waiting = 0

    def begin(self, step: int, expect: list[int] | None = None, accept: list[int] | None = None) -> None:
        """Step `step` waits for the commands of `expect` (default all) and takes those of
        `accept` (default `expect`); every other agent's velocity is zero."""
        with self.lock:
            self.step = step
            self.got[:] = False
            self.v[:] = 0.0
            self._mark(self.expect, expect)
            self._mark(self.accept, accept if accept is not None else expect)
            self.waiting = int(self.expect.sum())  # expected commands not yet in
            self.complete.clear()
            if not self.waiting:
                self.complete.set()

    def _mark(self, flags: np.ndarray, agents: list[int] | None) -> None:
        """flags[r] = the agent of row r is in `agents` (distinct ids; None: all)."""
        if agents is None or len(agents) == len(self.ids):
            flags[:] = True
            return
        flags[:] = False
        for i in agents:
            flags[self.row[i]] = True

    def offer(self, agent: int, msg: wire.Command) -> None:
        with self.lock:
            r = self.row[agent]
            if msg.step != self.step or self.got[r] or not self.accept[r]:
                self.stale += 1
                return
            self.v[r] = msg.v
            self.agreed[r, 0], self.agreed[r, 1] = msg.sigma, msg.theta
            self.evading[r] = msg.evading
            self.got[r] = True
            if self.expect[r]:
                self.waiting -= 1
                if not self.waiting:
                    self.complete.set()

    def drop(self, agent: int) -> None:
        """Stop waiting for `agent` this step (it died): its velocity is zero."""
        with self.lock:
            r = self.row[agent]
            if self.expect[r] and not self.got[r]:
                self.waiting -= 1
            self.expect[r] = self.accept[r] = self.got[r] = False
            self.v[r] = 0.0
            if not self.waiting:
                self.complete.set()

    def received(self) -> dict[int, bool]:
        with self.lock:
            return {i: bool(g) for i, g in zip(self.ids, self.got)}

    def missing(self) -> list[int]:
        """The agents this step still waits for (the others are down already)."""
        with self.lock:
            return [i for i, e, g in zip(self.ids, self.expect, self.got) if e and not g]


RESEND_AFTER = 0.25  # s without an agent's command before its sensing of the step is sent again


def _wait_commands(world, k: int) -> bool:
    """Wait up to the step deadline for step k's commands. Sensing is published
    drop-when-congested (a congested link must not stall the swarm), so a message can be
    lost: each agent still missing after RESEND_AFTER gets the same sensing again, which
    an agent that did answer ignores. Lockstep stays the in-process reference's step."""
    deadline = time.monotonic() + world.step_deadline
    while True:
        left = deadline - time.monotonic()
        if world.lockstep.complete.wait(min(RESEND_AFTER, max(left, 0.0))):
            return True
        if left <= RESEND_AFTER or world.stop.is_set():
            return False
        world.resend_sensing(world.lockstep.missing())


def lockstep_loop(world) -> None:
    """Step `world` (a `world.node.World` whose agents are ready) in lockstep."""
    sc = world.sc
    s = world.begin_run(f"all {sc.n} agents ready; {sc.run.steps} steps of {sc.run.dt:g} s")
    all_down_since = None
    for k in range(sc.run.steps):
        if world.stop.is_set():
            return
        world.begin_step(k)
        up, late = world.health.up(), world.health.late()
        world.lockstep.begin(k, up, up + late)
        for i in set(up) - set(world.health.up()):  # died since: do not wait for it
            world.lockstep.drop(i)
        world.publish_sensing(k, s)
        complete = _wait_commands(world, k)
        if not complete and not world.stop.is_set():
            world.health.missed_deadline(world.lockstep.missing(), k, world.step_deadline)
        if late or not complete:  # only a late agent changes there
            world.health.step_done(k, world.lockstep.received())
        world.log_health(k)
        if up:
            all_down_since = None
        elif all_down_since is None:
            all_down_since = time.monotonic()
        elif time.monotonic() - all_down_since > world.command_timeout:
            world.fail(f"no agent has answered for {world.command_timeout:g} s (step {k})")
        if world.stop.is_set():
            return
        s = world.end_step(k + 1, s, world.lockstep.v.copy(), world.lockstep.evading, world.lockstep.agreed)
