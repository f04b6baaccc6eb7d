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
  receiver.
"""

from __future__ import annotations

import math
import threading

import numpy as np

from core.faults import window


def _on_links(links, a: int, b: int) -> bool:
    return not links or any({a, b} == {i, j} for i, j in links)


class LinkFilter:
    def __init__(self, me: int, faults, dt: float, seed: int):
        self.me, self.dt = me, dt
        self.rng = np.random.default_rng(np.random.SeedSequence([int(seed) & 0xFFFFFFFF, int(me)]))
        self.faults: list = []
        self.held: list[tuple[int, int, object]] = []  # (release step, order, item)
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

    def offer(self, sender: int, step: int, item) -> list:
        """`item` came from agent `sender` while the receiver is at `step`: what to deliver now."""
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
            self.held.append((step + hold, self._order, item))
            return []

    def release(self, step: int) -> list:
        """Held items due at `step`, in the order they arrived."""
        with self.lock:
            if not self.held:
                return []
            due = sorted((h for h in self.held if h[0] <= step), key=lambda h: (h[0], h[1]))
            self.held = [h for h in self.held if h[0] > step]
            return [h[2] for h in due]
