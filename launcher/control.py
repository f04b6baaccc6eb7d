"""`formation stop RUN_DIR` and `formation status RUN_DIR`: a running swarm, from any
terminal that reaches its router.

Both find the run in `RUN_DIR/run.json`, join its router as a client and look for the
launcher's liveliness token: without it the run is not running, and they say so in one
line. `stop` publishes a `StopRequest` on the run's control key; the launcher takes it as
Ctrl-C (the children stop by pid, the recordings are merged, exit 130).
"""

from __future__ import annotations

import contextlib
import ipaddress
import json
import sys
import time
from pathlib import Path
from typing import Iterator, TextIO

import zenoh

from bus import keys, wire
from launcher.secure import control_config
from launcher.rundir import STOP_SENDER, NotRunning, RunInfo, read_run, require_running
from launcher.progress import progress_line

NOT_RUNNING = 3  # `formation status` of a run that is not running (as `systemctl status`)


def _short(exc: Exception) -> str:
    """zenoh's message without the Rust source location it ends with."""
    return str(exc).split(" at /")[0].strip()


@contextlib.contextmanager
def join(info: RunInfo) -> Iterator[zenoh.Session]:
    """A client session on the run's router, or UserError if the run is not running."""
    require_running(info)
    try:
        conf = control_config(info.run_dir, info.router)  # the launcher's credentials, from the run folder
    except (FileNotFoundError, OSError, ValueError) as exc:
        raise NotRunning(info.run_dir, str(exc)) from None
    try:
        session = zenoh.open(conf)
    except zenoh.ZError as exc:
        raise NotRunning(info.run_dir, f"no router answers at {', '.join(info.router)} ({_short(exc)})") from None
    with session:
        if not _tokens(session, keys.alive_launcher(info.run_id)):
            raise NotRunning(info.run_dir, f"its launcher does not answer at {', '.join(info.router)}")
        yield session


def _tokens(session: zenoh.Session, key: str, timeout: float = 2.0) -> list[str]:
    return [str(r.ok.key_expr) for r in session.liveliness().get(key, timeout=timeout) if r.ok is not None]


def _host(locator: str) -> str:
    """The host of a link's address: tcp/10.0.0.7:5555 -> 10.0.0.7, tcp/[::1]:5555 -> ::1."""
    address = locator.split("/", 1)[-1].split("#")[0]
    return address.rpartition(":")[0].strip("[]") or address


def hosts(session: zenoh.Session, info: RunInfo, alive: set[str] = frozenset()) -> dict[str, list[str]]:
    """host -> the run's processes there, from the routers' admin space: which session
    declared each liveliness token, and the address that session's link comes from. A
    loopback link is on its router's host: the launcher's for the launcher's own router
    (which declares the launcher's token), the address it links from for another."""
    routers: dict[str, dict] = {}
    for reply in session.get(keys.admin_routers(), timeout=2.0):
        if reply.ok is not None:
            routers[str(reply.ok.key_expr).split("/")[1]] = json.loads(reply.ok.payload.to_string())
    tokens: dict[str, str] = {}  # role -> the session that declared its token
    for reply in session.get(keys.admin_tokens(keys.alive_all(info.run_id)), timeout=2.0):
        if reply.ok is None:
            continue
        owners = json.loads(reply.ok.payload.to_string())
        role = keys.admin_token_key(reply.ok.key_expr).rsplit("/alive/", 1)[-1].replace("agent/", "agent ")
        tokens[role] = (owners.get("clients") or owners.get("peers") or owners.get("routers") or ["?"])[0]
    router_host = {tokens.get("launcher", ""): info.launcher_host or "this host"}
    for zid, router in routers.items():
        for sess in router.get("sessions", []):
            if sess.get("whatami") == "router" and zid in router_host:
                for link in sess.get("links", [])[:1]:
                    host = _host(link.get("dst", ""))
                    router_host.setdefault(sess["peer"], router_host[zid] if is_loopback(host) else host)
    where = dict(router_host)  # session id -> host
    for zid, router in routers.items():
        for sess in router.get("sessions", []):
            for link in sess.get("links", [])[:1]:
                host = _host(link.get("dst", ""))
                where.setdefault(sess["peer"], router_host.get(zid, f"router {zid[:8]}") if is_loopback(host) else host)
    out: dict[str, list[str]] = {}
    for role, zid in tokens.items():
        out.setdefault(where.get(zid, f"session {zid[:8]}"), []).append(role)
    if not out:
        out = placed_hosts(info, alive)
    return {h: sorted(roles, key=_role_order) for h, roles in sorted(out.items())}


def placed_hosts(info: RunInfo, alive: set[str]) -> dict[str, list[str]]:
    """host -> the run's live processes there, from run.json's placement: what `hosts`
    says when the routers' admin space is closed (it is, under access control)."""
    try:
        placed = json.loads((info.run_dir / "run.json").read_text()).get("hosts", {})
    except (OSError, ValueError):
        placed = {}
    here = info.launcher_host or "this host"
    out: dict[str, list[str]] = {here: ["launcher"]}
    for role in sorted(alive):
        host = placed.get(role.replace("agent ", "agent-"), "local")
        out.setdefault(here if host in (None, "local") else host, []).append(role)
    return out


def is_loopback(host: str) -> bool:
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return host == "localhost"


def _role_order(role: str) -> tuple[int, int]:
    if role.startswith("agent "):
        return (2, int(role.split()[1]))
    return (0 if role == "launcher" else 1, 0)


def stop(run_dir: Path, timeout: float = 60.0, stream: TextIO | None = None) -> int:
    """Ask the run's launcher to stop it; wait until it has (its token goes, then its pid
    when it runs on this host: the recordings are merged by then)."""
    stream = stream or sys.stdout
    info = read_run(run_dir)
    gone: list[bool] = []
    with join(info) as session:
        watch = session.liveliness().declare_subscriber(
            keys.alive_launcher(info.run_id),
            lambda s: gone.append(True) if s.kind == zenoh.SampleKind.DELETE else None)
        request = wire.StopRequest(STOP_SENDER, 1, 0.0, "formation stop")
        session.put(keys.control_stop(info.run_id), wire.encode(request))
        deadline = time.monotonic() + timeout
        while not gone and time.monotonic() < deadline:
            time.sleep(0.05)
        watch.undeclare()
    while info.launcher_alive() and time.monotonic() < deadline:
        time.sleep(0.1)
    if not gone or info.launcher_alive():
        print(f"error: {info.run_dir}: the launcher did not stop within {timeout:g} s", file=sys.stderr)
        return 1
    status = info.finished_status()
    stream.write(f"{info.run_dir}: stopped" + (f" ({status}; summary in {info.run_dir / 'summary.json'})"
                                               if status else "") + "\n")
    return 0


def status(run_dir: Path, stream: TextIO | None = None, wait: float = 2.0) -> int:
    """Print whether the run is running and, if it is, its step, steps/s and the processes
    alive. Exit 0 running, 3 not running."""
    info = read_run(run_dir)
    w = (stream or sys.stdout).write
    try:
        with join(info) as session:
            latest: list[wire.Progress] = []

            def on_progress(sample: zenoh.Sample) -> None:
                with contextlib.suppress(wire.WireError):
                    latest.append(wire.decode(sample.payload.to_bytes(), wire.Progress, 2, "world"))

            sub = session.declare_subscriber(keys.progress(info.run_id), on_progress)
            world = _tokens(session, keys.alive_world(info.run_id))
            agents = sorted(keys.agent_of(k) for k in _tokens(session, keys.alive_agents(info.run_id)))
            where = hosts(session, info, ({"world"} if world else set()) | {f"agent {i}" for i in agents})
            deadline = time.monotonic() + wait  # the world reports about twice a second
            while not latest and time.monotonic() < deadline:
                time.sleep(0.05)
            sub.undeclare()
    except NotRunning as exc:
        w(f"{info.run_dir}: not running: {exc.why}\n")
        return NOT_RUNNING
    expected = sorted(int(r.split("-")[1]) for r in info.processes if r.startswith("agent-") and ".r" not in r)
    w(f"{info.run_dir}: running (run {info.run_id[:8]}, launcher pid {info.launcher_pid}"
      + (f" on {info.launcher_host}" if info.launcher_host else "") + ")\n")
    w(f"  progress: {progress_line('', latest[-1])}\n" if latest else
      "  progress: none yet (the world has not started stepping)\n")
    w(f"  world: {'alive' if world else 'not alive'}; agents alive {len(agents)}/{len(expected) or '?'}: "
      f"{' '.join(map(str, agents)) or '-'}\n")
    w("  hosts: " + "; ".join(f"{h} ({', '.join(roles)})" for h, roles in where.items())
      + f"; router {', '.join(info.router)}\n")
    return 0
