"""Asking the sensed neighbours for their offsets δ_j, over their status queryables."""

from __future__ import annotations

import logging
import threading
import time

import numpy as np
import zenoh

from formation_swarm.bus import keys, wire

log = logging.getLogger("agent")


def fetch_offsets(session: zenoh.Session, run: str, neighbours: tuple[int, ...], dim: int,
                  timeout: float, stop: threading.Event | None = None, partial: bool = False) -> dict[int, np.ndarray]:
    """Ask each sensed neighbour for its offset δ_j, retrying until `timeout` seconds (or
    `stop`). With `partial`, return what was found by then instead of raising TimeoutError."""
    found: dict[int, np.ndarray] = {}
    deadline = time.monotonic() + timeout
    while len(found) < len(neighbours) and not (stop is not None and stop.is_set()):
        for j in neighbours:
            if j in found:
                continue
            for reply in session.get(keys.status(run, j), timeout=1.0):
                if reply.ok is None:
                    continue
                try:
                    msg = wire.decode(reply.ok.payload.to_bytes(), wire.Status, dim, keys.sender_name(j))
                except wire.WireError as err:
                    log.warning("bad status reply from agent %d: %s", j, err)
                    continue
                found[j] = msg.offset
        if len(found) < len(neighbours):
            if time.monotonic() > deadline:
                if partial:
                    break
                missing = sorted(set(neighbours) - set(found))
                raise TimeoutError(f"no status from neighbour(s) {missing} within {timeout:g} s")
            time.sleep(0.05)
    return found
