"""No child outlives its launcher: two ways for a process to notice the launcher is gone.

- `die_with_launcher(pid)`: on Linux, ask the kernel for SIGTERM when the parent dies
  (`prctl(PR_SET_PDEATHSIG)`), even when it dies by SIGKILL. The process's own SIGTERM
  handler then stops it as `formation stop` would: it flushes its recording and exits.
- `watch_launcher(session, run, on_gone)`: the launcher's liveliness token going away
  (for a process on another host, where there is no parent to watch).

How a parent stops its children (SIGTERM then SIGKILL, by pid) is bus/processes.py.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os
import signal
import sys
from collections.abc import Callable

import zenoh

from formation_swarm.bus import keys

PR_SET_PDEATHSIG = 1  # <linux/prctl.h>


def die_with_launcher(launcher_pid: int) -> bool:
    """SIGTERM to this process when its parent, the launcher `launcher_pid`, dies.

    Returns False where the kernel offers no such signal (not Linux). If the launcher is
    already gone (it died before this call), the SIGTERM is raised now.
    """
    if not sys.platform.startswith("linux"):
        return False
    libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
    if libc.prctl(PR_SET_PDEATHSIG, int(signal.SIGTERM), 0, 0, 0) != 0:
        return False
    if os.getppid() != launcher_pid:  # the parent died before prctl: no signal will come
        os.kill(os.getpid(), signal.SIGTERM)
    return True


def watch_launcher(session: zenoh.Session, run: str, on_gone: Callable[[], None]):
    """Call `on_gone()` once when the launcher's liveliness token, seen before, goes away.
    Keep the returned subscriber referenced."""
    seen = []

    def on_token(sample: zenoh.Sample) -> None:
        if sample.kind == zenoh.SampleKind.PUT:
            seen.append(True)
        elif seen:
            seen.clear()
            on_gone()

    return session.liveliness().declare_subscriber(keys.alive_launcher(run), on_token, history=True)


def add_launcher_arg(parser) -> None:
    parser.add_argument("--launcher-pid", type=int, metavar="PID",
                        help="the process that started this one (the launcher, or a host daemon): exit cleanly "
                             "when it dies (Linux)")


def main(argv: list[str]) -> None:
    """`python -m formation_swarm.bus.lifecycle PID PROGRAM ARGS...`: run PROGRAM (not ours, e.g. the rerun
    binary) so that it gets SIGTERM when the launcher PID dies; the signal survives exec."""
    die_with_launcher(int(argv[0]))
    os.execv(argv[1], argv[1:])


if __name__ == "__main__":
    main(sys.argv[1:])
