"""Bad messages an agent drops: counted by kind and by sender, the first of each kind logged."""

from __future__ import annotations

import logging

from formation_swarm.bus import wire

log = logging.getLogger("agent")


class BadMessages:
    """Counts dropped messages by kind (`counts`) and, for a neighbour's, by its sender
    (`senders`: sender -> kind -> count); logs the first of each kind only."""

    def __init__(self, who: str):
        self.who, self.counts = who, {}
        self.senders: dict[str, dict[str, int]] = {}

    def drop(self, key: str, err: wire.WireError, sender: str | None = None) -> None:
        n = self.counts.get(err.kind, 0) + 1
        self.counts[err.kind] = n
        if sender is not None:
            mine = self.senders.setdefault(sender, {})
            mine[err.kind] = mine.get(err.kind, 0) + 1
        if n == 1:
            log.warning("%s: dropped a bad message on %s (%s); further ones of this kind are only counted",
                        self.who, key, err)
