"""Bad messages an agent drops: counted by kind, the first of each kind logged."""

from __future__ import annotations

import logging

from bus import wire

log = logging.getLogger("agent")


class BadMessages:
    """Counts dropped messages by kind; logs the first of each kind only."""

    def __init__(self, who: str):
        self.who, self.counts = who, {}

    def drop(self, key: str, err: wire.WireError) -> None:
        n = self.counts.get(err.kind, 0) + 1
        self.counts[err.kind] = n
        if n == 1:
            log.warning("%s: dropped a bad message on %s (%s); further ones of this kind are only counted",
                        self.who, key, err)
