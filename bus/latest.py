"""A one-slot mailbox: the newest sample wins, like `zenoh.handlers.RingChannel(1)`, but
with a bounded wait so the loop still sees a stop.

The zenoh callback only stores the payload (no decoding on the zenoh thread), so a slow
reader never works through a queue of stale samples: a real-time agent always acts on the
latest sensing, a bridge that falls behind skips states.
"""

from __future__ import annotations

import threading
import time


class LatestSample:
    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._ready = threading.Event()
        self._item = None
        self._arrived = 0.0
        self.overwritten = 0  # samples replaced before they were read
        self.waited = 0.0  # s the item `take` returned last had waited in the slot

    def offer(self, item) -> None:
        with self._lock:
            if self._item is not None:
                self.overwritten += 1
            self._item = item
            self._arrived = time.monotonic()
            self._ready.set()

    def take(self, timeout: float):
        """The newest item, or None after `timeout` seconds without one."""
        if not self._ready.wait(timeout):
            return None
        with self._lock:
            item, self._item = self._item, None
            self._ready.clear()
            self.waited = time.monotonic() - self._arrived if item is not None else 0.0
        return item

    def wake(self) -> None:
        """Make a waiting `take` return (with None if nothing is there)."""
        self._ready.set()
