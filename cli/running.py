"""`formation stop RUN_DIR` and `formation status RUN_DIR`: a running swarm, from any
terminal that reaches its router.

Both find the run in `RUN_DIR/run.json`, join its router as a client and look for the
launcher's liveliness token: without it the run is not running, and they say so in one
line. `stop` publishes a `StopRequest` on the run's control key; the launcher takes it as
Ctrl-C (the children stop by pid, the recordings are merged, exit 130).
"""

from __future__ import annotations

import contextlib
import os
import select
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import TextIO

import zenoh

from formation_swarm.bus import access, keys
from formation_swarm.bus.session import wait_matched
from formation_swarm.rundir.folder import PROGRESS_FILE, STOP_SENDER, NotRunning, RunInfo, read_run, require_running
from formation_swarm.rundir.progress import kept, progress_line
from formation_swarm.security.runaccess import control_config

NOT_RUNNING = 3  # `formation status` of a run that is not running (as `systemctl status`)


def _short(exc: Exception) -> str:
    """zenoh's message without the Rust source location it ends with."""
    return str(exc).split(" at /")[0].strip()


@contextlib.contextmanager
def join(info: RunInfo) -> Iterator[zenoh.Session]:
    """A client session on the run's router, or UserError if the run is not running."""
    require_running(info)
    session = None
    # The control user's session slots, in turn: zenoh refuses a zid in use (another
    # `formation status` or `fault` at the same time holds it).
    for slot in range(access.session_quota(access.CONTROL)):
        try:
            conf = control_config(info.run_dir, info.router, slot)  # the launcher's credentials, from the run folder
        except (FileNotFoundError, OSError, ValueError) as exc:
            raise NotRunning(info.run_dir, str(exc)) from None
        try:
            session = zenoh.open(conf)
            break
        except zenoh.ZError as exc:
            error = exc
    if session is None:
        raise NotRunning(info.run_dir, f"no router answers at {', '.join(info.router)} ({_short(error)})") from None
    with session:
        if not _tokens(session, keys.alive_launcher(info.run_id)):
            raise NotRunning(info.run_dir, f"its launcher does not answer at {', '.join(info.router)}")
        yield session


def _tokens(session: zenoh.Session, key: str, timeout: float = 2.0) -> list[str]:
    return [str(r.ok.key_expr) for r in session.liveliness().get(key, timeout=timeout) if r.ok is not None]


def hosts(info: RunInfo, alive: set[str]) -> dict[str, list[str]]:
    """host -> the run's live processes there ("launcher", "world", "agent 3"): the
    launcher's host for its own, and each placed process's host from run.json (the
    routers' admin space is closed under access control)."""
    here = info.launcher_host or "this host"
    out: dict[str, list[str]] = {here: ["launcher"]}
    for role in alive:
        host = (info.hosts or {}).get(role.replace("agent ", "agent-"), "local")
        out.setdefault(here if host == "local" else host, []).append(role)
    return {h: sorted(roles, key=_role_order) for h, roles in sorted(out.items())}


def _role_order(role: str) -> tuple[int, int]:
    if role.startswith("agent "):
        return (2, int(role.split()[1]))
    return (0 if role == "launcher" else 1, 0)


def stop(run_dir: Path, timeout: float = 60.0, stream: TextIO | None = None) -> int:
    """Ask the run's launcher to stop it; wait until it has (its token goes, then its pid
    when it runs on this host: the recordings are merged by then)."""
    from formation_swarm.bus import wire

    stream = stream or sys.stdout
    info = read_run(run_dir)
    gone = threading.Event()
    with join(info) as session:
        deadline = time.monotonic() + timeout
        watch = session.liveliness().declare_subscriber(
            keys.alive_launcher(info.run_id),
            lambda s: gone.set() if s.kind == zenoh.SampleKind.DELETE else None)
        pub = session.declare_publisher(keys.control_stop(info.run_id))
        # The launcher's subscriber to stop requests, as the bus reports it: the launcher
        # declares its token first, so a request put at once might find nobody.
        if wait_matched(pub, timeout):
            pub.put(wire.encode(wire.StopRequest(STOP_SENDER, 1, 0.0, "formation stop")))
            gone.wait(max(0.0, deadline - time.monotonic()))
        pub.undeclare()
        watch.undeclare()
    if gone.is_set():
        _wait_exit(info, deadline)
    if not gone.is_set() or info.launcher_alive():
        print(f"error: {info.run_dir}: the launcher did not stop within {timeout:g} s", file=sys.stderr)
        return 1
    status = info.finished_status()
    stream.write(f"{info.run_dir}: stopped" + (f" ({status}; summary in {info.run_dir / 'summary.json'})"
                                               if status else "") + "\n")
    return 0


def _wait_exit(info: RunInfo, deadline: float) -> None:
    """Until the launcher's process has exited (it merges the recordings after its token
    goes), or `deadline`. The kernel's answer: a pidfd turns readable when the process ends.
    Nothing to wait for when it runs on another host."""
    if not info.launcher_alive():
        return
    try:
        fd = os.pidfd_open(info.launcher_pid)
    except ProcessLookupError:
        return
    except OSError:  # no pidfd (a kernel before 5.3, a sandbox): look at its pid, no answer to wait on
        while info.launcher_alive() and time.monotonic() < deadline:
            time.sleep(0.1)
        return
    try:
        if info.launcher_alive():  # still the run's launcher, not a reused pid
            select.select([fd], [], [], max(0.0, deadline - time.monotonic()))
    finally:
        os.close(fd)


def _next_progress(session: zenoh.Session, info: RunInfo, wait: float):
    """The world's next Progress message, or None within `wait` s."""
    from formation_swarm.bus import wire

    latest: list[wire.Progress] = []
    came = threading.Event()

    def on_progress(sample: zenoh.Sample) -> None:
        with contextlib.suppress(wire.WireError):
            latest.append(wire.decode(sample.payload.to_bytes(), wire.Progress, 2, "world"))
            came.set()

    sub = session.declare_subscriber(keys.progress(info.run_id), on_progress)
    came.wait(wait)  # the world reports about twice a second
    sub.undeclare()
    return latest[-1] if latest else None


def status(run_dir: Path, stream: TextIO | None = None, wait: float = 2.0) -> int:
    """Print whether the run is running and, if it is, its step, steps/s and the processes
    alive. Exit 0 running, 3 not running."""
    info = read_run(run_dir)
    w = (stream or sys.stdout).write
    try:
        with join(info) as session:
            world = _tokens(session, keys.alive_world(info.run_id))
            agents = sorted({keys.agent_of(k) for k in _tokens(session, keys.alive_agents(info.run_id))})
            where = hosts(info, ({"world"} if world else set()) | {f"agent {i}" for i in agents})
            # What this run's launcher kept; only when it is stale (start-up, a launcher on
            # another host) the next message, which costs the codec's imports and up to 0.5 s.
            latest = kept(info.run_dir / PROGRESS_FILE) or _next_progress(session, info, wait)
    except NotRunning as exc:
        w(f"{info.run_dir}: not running: {exc.why}\n")
        return NOT_RUNNING
    expected = sorted(int(r.split("-")[1]) for r in info.processes if r.startswith("agent-") and ".r" not in r)
    w(f"{info.run_dir}: running (run {info.run_id[:8]}, launcher pid {info.launcher_pid}"
      + (f" on {info.launcher_host}" if info.launcher_host else "") + ")\n")
    w(f"  progress: {progress_line('', latest)}\n" if latest else
      "  progress: none yet (the world has not started stepping)\n")
    w(f"  world: {'alive' if world else 'not alive'}; agents alive {len(agents)}/{len(expected) or '?'}: "
      f"{' '.join(map(str, agents)) or '-'}\n")
    w("  hosts: " + "; ".join(f"{h} ({', '.join(roles)})" for h, roles in where.items())
      + f"; router {', '.join(info.router)}\n")
    return 0
