"""Child processes and ports, by pid and by number: what the launcher, the sweep and the
tools on finished runs share. No zenoh here, so that those tools never load the bus."""

from __future__ import annotations

import signal
import socket
import subprocess
import time
from collections.abc import Sequence


def stop_processes(procs: Sequence, grace: float) -> list[str | None]:
    """SIGTERM each process that still runs, wait up to `grace` s for them all, then SIGKILL
    what is left. By pid, never by name. `procs` are Popen-like (poll, send_signal, wait,
    kill); returns, for each, how it was stopped: "SIGTERM", "SIGKILL", or None if it had
    exited already."""
    how: list[str | None] = [None] * len(procs)
    running = [k for k, p in enumerate(procs) if p.poll() is None]
    for k in running:
        try:
            procs[k].send_signal(signal.SIGTERM)
            how[k] = "SIGTERM"
        except ProcessLookupError:  # it exited since; still reaped below
            pass
    deadline = time.monotonic() + grace
    for k in running:
        p = procs[k]
        try:
            p.wait(timeout=max(0.0, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            p.kill()
            how[k] = "SIGKILL"
            p.wait()
    return how


def free_port(host: str = "127.0.0.1") -> int:
    """A TCP port on `host` that is free now."""
    with socket.socket() as sock:
        sock.bind((host, 0))
        return sock.getsockname()[1]
