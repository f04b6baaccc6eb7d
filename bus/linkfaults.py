"""Receive-side link faults: the filter a receiving process puts between zenoh and its
handlers for messages from other agents, so a comm fault looks to the algorithm like a
real lost (or late) message. Usable for any message kind: `offer` takes the sender's id,
the receiver's current step and an opaque item, and hands back what to deliver now.

Faults (scenario.Fault) on the comm layer, for the receiving agent `me`:
- `drop-link` (layer comm/both), link [i, j]: `me` = i loses what j sends; both ways
  unless `directed`.
- `partition` (layer comm/both): a message across the cut is lost.
- `loss`: on the chosen links (none: all), each message is lost with `probability`, drawn
  from a generator seeded by (scenario seed, me): a run is reproducible.
- `delay`: on the chosen links, a message is held for ceil(seconds / dt) steps of the
  receiver; one offered with the wall time `now` (Algorithm 1's round values, which an
  agent waits for within one step in lockstep) for those steps' nominal time,
  ceil(seconds / dt) dt seconds (`release_timed`). With `commands = true` the agents' commands to the world are also held, on
  the sending side, for `seconds` of wall time (`command_delay`, `DelayLine`): a slow
  link between the agents and the world.
"""

from __future__ import annotations

import math
import queue
import threading
import time

import numpy as np

from formation_swarm.core.faultschedule import window


def _on_links(links, a: int, b: int) -> bool:
    return not links or any({a, b} == {i, j} for i, j in links)


class LinkFilter:
    def __init__(self, me: int, faults, dt: float, seed: int):
        self.me, self.dt = me, dt
        self.rng = np.random.default_rng(np.random.SeedSequence([int(seed) & 0xFFFFFFFF, int(me)]))
        self.faults: list = []
        self.held: list[tuple[int, int, object]] = []  # (release step, order, item)
        self.timed: list[tuple[float, int, object]] = []  # (release wall time, order, item)
        self.counts = {"lost": 0, "delayed": 0}
        self.lock = threading.Lock()
        self._order = 0
        for f in faults:
            self.add(f)

    def add(self, fault) -> None:
        if fault.comm:
            with self.lock:
                self.faults.append((fault, window(fault, self.dt)))

    def _verdict(self, sender: int, step: int) -> int | None:
        """None: lost; otherwise the number of steps to hold the message."""
        me, hold = self.me, 0
        for f, (k0, k1) in self.faults:
            if not k0 <= step < k1:
                continue
            if f.kind == "drop-link":
                i, j = f.link
                if (me, sender) == (i, j) or (not f.directed and (me, sender) == (j, i)):
                    return None
            elif f.kind == "partition":
                if (me in f.agents) != (sender in f.agents):
                    return None
            elif f.kind == "loss":
                if _on_links(f.links, me, sender) and self.rng.random() < f.probability:
                    return None
            elif f.kind == "delay":
                if _on_links(f.links, me, sender):
                    hold = max(hold, int(math.ceil(f.seconds / self.dt - 1e-9)))
        return hold

    def command_delay(self, step: int) -> float:
        """Seconds of wall time a command for `step` is held before it is sent (0: none)."""
        if not self.faults:  # a live fault added meanwhile starts at a later step anyway
            return 0.0
        with self.lock:
            return max((f.seconds for f, (k0, k1) in self.faults
                        if f.kind == "delay" and f.commands and k0 <= step < k1), default=0.0)

    def offer(self, sender: int, step: int, item, now: float | None = None) -> list:
        """`item` came from agent `sender` while the receiver is at `step`: what to deliver now.
        With `now` (wall time, s) a delayed item is held in wall time (`release_timed`)."""
        with self.lock:
            if not self.faults:
                return [item]
            hold = self._verdict(sender, step)
            if hold is None:
                self.counts["lost"] += 1
                return []
            if hold == 0:
                return [item]
            self.counts["delayed"] += 1
            self._order += 1
            if now is None:
                self.held.append((step + hold, self._order, item))
            else:
                self.timed.append((now + hold * self.dt, self._order, item))
            return []

    def release_timed(self, now: float) -> list:
        """Items held in wall time that are due at `now`, in the order they arrived."""
        with self.lock:
            if not self.timed:
                return []
            due = sorted(h for h in self.timed if h[0] <= now)
            self.timed = [h for h in self.timed if h[0] > now]
            return [h[2] for h in due]

    def next_timed(self) -> float | None:
        """The wall time the next item held in wall time is due, or None."""
        with self.lock:
            return min((h[0] for h in self.timed), default=None)

    def delay_seconds(self, step: int) -> float:
        """The longest hold (s, ceil(seconds / dt) dt) a delay active at `step` puts on a
        message to this agent: how much longer a round waits than with no delay."""
        if not self.faults:
            return 0.0
        with self.lock:
            holds = [int(math.ceil(f.seconds / self.dt - 1e-9)) for f, (k0, k1) in self.faults
                     if f.kind == "delay" and k0 <= step < k1
                     and (not f.links or any(self.me in link for link in f.links))]
            return max(holds, default=0) * self.dt

    def release(self, step: int) -> list:
        """Held items due at `step`, in the order they arrived."""
        with self.lock:
            if not self.held:
                return []
            due = sorted((h for h in self.held if h[0] <= step), key=lambda h: (h[0], h[1]))
            self.held = [h for h in self.held if h[0] > step]
            return [h[2] for h in due]


class DelayLine:
    """Sends payloads with `put` after a delay, in the order given, from its own thread
    (started on first use). A payload given with no delay while others wait goes after them."""

    def __init__(self, put):
        self.put = put
        self.queue: queue.Queue = queue.Queue()
        self.waiting = 0
        self.lock = threading.Lock()
        self.thread: threading.Thread | None = None
        self.closed = threading.Event()

    def send(self, payload, delay: float) -> None:
        with self.lock:
            if delay <= 0 and self.waiting == 0:
                self.put(payload)
                return
            self.waiting += 1
            if self.thread is None:
                self.thread = threading.Thread(target=self._run, name="delay-line", daemon=True)
                self.thread.start()
        self.queue.put((time.monotonic() + max(delay, 0.0), payload))

    def _run(self) -> None:
        while not self.closed.is_set():
            try:
                due, payload = self.queue.get(timeout=0.2)
            except queue.Empty:
                continue
            wait = due - time.monotonic()
            if wait > 0 and self.closed.wait(wait):
                return
            with self.lock:
                self.put(payload)
                self.waiting -= 1

    def close(self) -> None:
        """Stop; what still waits is dropped (the run is over)."""
        self.closed.set()
