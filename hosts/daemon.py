"""`formation host --name NAME --connect ENDPOINT [--listen ENDPOINT]`: the daemon of one
extra machine. It hosts that machine's zenoh router (linked to the launcher's router
through `--connect`), announces itself with a liveliness token
(`formation/host/<name>/alive`) and serves `formation run --place NAME=…`
(hosts/placement.py) on its request key:

- `HostStart`: checks the scenario text against its hash, writes it into the run's folder
  under `--work`, opens the run's own router (below) and starts the agents as its
  clients, by pid;
- `HostCheck` (and every `HostStart`): whether it has the run's control law, from the same
  distribution at the same version; it refuses, naming the law, if not;
- `HostSignal`: SIGTERM or SIGKILL to one of them (a stop, a `kill` fault);
- `HostCollect`: the run's `.rrd`, `.json` and `.log` files in `FileChunk`s, then (with
  `release`) deletes them.

Each exit is put on `formation/host/<name>/exit`. When the launcher's liveliness token of a
run goes (it stopped, died, or its link is gone for longer than zenoh's lease), the host
stops that run's agents. They are forked from its fork server (hosts/forkserver.py), as the
launcher's are, and get SIGTERM if the daemon itself dies (the server goes with it). It
serves one run after another; Ctrl-C or SIGTERM stops it and its children.

Each run gets a router of its own in the daemon (docs/security.md): on a fresh loopback
port, with fresh credentials for the run's agents (0600 files in the run's folder) and the
run's access rules, generated from the scenario by `bus.access` as for the launcher's
router. It links to the daemon's router through a unix socket in the daemon's 0700
`secrets` folder (the relay, which carries the run), and closes when the run ends.

`--work` (default a folder of the user's own, `default_work`), its `secrets/` and each
run's folder are checked as a launcher's run folder is (rundir.folder.own_folder: this
user's, not a symlink, writable by nobody else, 0700) or refused in one line, and every
private file in them is created new and renamed into place (bus.access.write_file).
"""

from __future__ import annotations

import argparse
import contextlib
import hashlib
import json
import logging
import os
import queue
import re
import shutil
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import zenoh

from formation_swarm.bus import access, keys, wire
from formation_swarm.bus.access import Credential, authenticate, host_user, write_private
from formation_swarm.bus.session import UNIX_PATH_MAX, check_endpoint, publisher, router_config, unix_endpoint
from formation_swarm.bus.tls import link_keys, use_tls
from formation_swarm.hosts.forkserver import ForkedProc, ForkServer
from formation_swarm.rundir.folder import RUN_UMASK, UserError, own_folder
from formation_swarm.scenario import ScenarioError, loads, registry as laws
from formation_swarm.scenario.modes import AGENT_OPTIONS, RunOptions, option_flags
from formation_swarm.security.guard import SessionGuard

log = logging.getLogger("formation.host")

GRACE = 10.0  # s an agent gets to exit after SIGTERM before SIGKILL
LAST_WORDS = 0.5  # s between the last exit reports and the removal of the host's token
SCENARIO_FILE = "scenario.toml"
SENT = ("*.rrd", "*.json", "*.log")  # what goes back to the launcher
RUN_ID = re.compile(r"[A-Za-z0-9_-]{1,64}")

SECRETS = "secrets"  # in the work folder, 0700: the relay's socket and its router's dictionary
RELAY_SOCKET = "relay.sock"
RELAY_USERS = "relay-users.txt"
LINK_WAIT = 5.0  # s for a run's router to link to the daemon's


def relay_endpoint(work: Path) -> str:
    """Where the daemon's router listens for its runs' routers: a unix socket in its 0700
    secrets folder (ValueError if `work` makes the path too long for one, or for a run's)."""
    endpoint = unix_endpoint(Path(work) / SECRETS, RELAY_SOCKET)
    longest = max(RELAY_SOCKET, _run_socket("x"), key=len)
    if endpoint is None or unix_endpoint(Path(work) / SECRETS, longest) is None:
        raise ValueError(f"--work {work}: too long for the unix socket {Path(work).resolve() / SECRETS / longest} "
                         f"(at most {UNIX_PATH_MAX} bytes)")
    return endpoint


def _run_socket(run: str) -> str:
    return f"run-{hashlib.sha256(run.encode()).hexdigest()[:12]}.sock"  # one length for every run id


def run_endpoint(work: Path, run: str) -> str:
    """Where a run's own router listens for the run's agents on this host: a unix socket in
    the daemon's 0700 secrets folder, so that only this user reaches it, and the session
    guard can tell the daemon's children from anyone else by pid (security/guard.py)."""
    return unix_endpoint(Path(work) / SECRETS, _run_socket(run))


def default_work(name: str) -> Path:
    """`--work`'s default: a folder of this user's own, not a name anyone can make first in
    a shared temp dir: `$XDG_RUNTIME_DIR/formation-swarm/host-NAME` (the user's 0700
    runtime folder), else `~/.cache/formation-swarm/host-NAME`."""
    runtime = os.environ.get("XDG_RUNTIME_DIR")
    base = Path(runtime) if runtime else Path.home() / ".cache"
    return base / "formation-swarm" / f"host-{name}"


def own_work(work: Path, *subs: str) -> Path:
    """`work` and its `subs` (e.g. `secrets`, a run's folder) as folders of this user's
    alone, 0700, made if missing (rundir.folder.own_folder: not a symlink, this user's,
    writable by nobody else); OSError naming --work if not. The last folder."""
    work = Path(work)
    try:
        own_folder(work, "--work")
        for sub in subs:
            own_folder(work / sub, "--work", f"its {sub}/", top=work)
    except UserError as exc:
        raise OSError(str(exc)) from None
    return work.joinpath(*subs)


def relay_credential(work: Path) -> Credential:
    """A fresh credential for the runs' routers' links to the daemon's router, and that
    router's dictionary of it (0600 in the 0700 secrets folder, a new file renamed into
    place: one planted there beforehand is replaced, never written into)."""
    cred = access.new_credential(access.RELAY)
    write_private(own_work(work, SECRETS) / RELAY_USERS, f"{cred.user}:{cred.password}\n")
    return cred


@dataclass
class Proc:
    role: str
    agent: int
    popen: ForkedProc
    stopped_by: str = ""
    term_at: float | None = None  # when it got SIGTERM (SIGKILL after GRACE)
    reported: bool = False


@dataclass
class HostedRun:
    run: str
    folder: Path
    sha256: str
    procs: dict[str, Proc] = field(default_factory=dict)
    watch: object = None  # the liveliness subscriber on the launcher's token
    launcher_gone: bool = False
    router: zenoh.Session | None = None  # the run's own router, its agents' only endpoint
    endpoint: str = ""
    guard: SessionGuard | None = None  # of that router's sessions

    def running(self) -> list[Proc]:
        return [p for p in self.procs.values() if p.popen.poll() is None]

    def credential(self, agent: int) -> Path:
        return access.credential_path(self.folder, access.agent_user(agent))


class Host:
    """One `formation host` daemon: its state and the handlers of the launcher's requests."""

    def __init__(self, name: str, work: Path, endpoint: str, credentials: Credential | None = None,
                 spawner: ForkServer | None = None):
        self.name, self.work, self.endpoint = keys.check_host_name(name), Path(work), endpoint
        self.credentials = credentials  # what the runs' routers present at `endpoint` (the relay), or None
        self.spawner = spawner  # what forks its agents (None: it starts none)
        self.sender = f"host-{name}"
        self.runs: dict[str, HostedRun] = {}
        self.gone: queue.Queue[str] = queue.Queue()  # runs whose launcher token went
        self.seq = 0

    def _msg(self, cls, **kw):
        self.seq += 1
        return wire.encode(cls(self.sender, self.seq, 0.0, **kw))

    def state(self, run: str, p: Proc) -> bytes:
        code = p.popen.poll()
        return self._msg(wire.ProcessState, run=run, role=p.role, pid=p.popen.pid, running=int(code is None),
                         code=0 if code is None else code, stopped_by=p.stopped_by)

    # --- requests ------------------------------------------------------------------------

    def handle(self, session: zenoh.Session, query: zenoh.Query) -> None:
        try:
            payload = query.payload.to_bytes() if query.payload is not None else b""
            msg = wire.decode(payload, (wire.HostStart, wire.HostCheck, wire.HostSignal, wire.HostCollect), 0,
                              "launcher")
        except wire.WireError as exc:
            query.reply_err(f"bad request: {exc}")
            return
        try:
            if isinstance(msg, wire.HostStart):
                replies = self.start(session, msg)
            elif isinstance(msg, wire.HostCheck):
                replies = [self.check_law(msg)]
            elif isinstance(msg, wire.HostSignal):
                replies = self.send_signal(msg)
            else:
                replies = self.collect(msg)
            for r in replies:
                query.reply(query.key_expr, r)
        except (ValueError, OSError) as exc:  # OSError: the work folder, or a process that cannot start
            log.warning("%s: refused: %s", self.name, exc)
            query.reply_err(str(exc))

    def check_law(self, msg: wire.HostCheck | wire.HostStart) -> bytes:
        """ValueError naming the law unless this host has it from the same distribution at
        the same version; else its own HostCheck."""
        want = f"{msg.law_dist} {msg.law_version}".strip()
        try:
            law = laws.get(msg.law)
        except ScenarioError as exc:
            raise ValueError(f"run {msg.run}: law {msg.law} ({want}) is not usable here: "
                             f"{str(exc).partition(': ')[2]}") from None
        if (law.dist, law.version) != (msg.law_dist, msg.law_version):
            raise ValueError(f"run {msg.run}: law {msg.law} is {law.dist} {law.version} here, the run's is {want}")
        return self._msg(wire.HostCheck, run=msg.run, law=law.name, law_dist=law.dist, law_version=law.version)

    def start(self, session: zenoh.Session, msg: wire.HostStart) -> list[bytes]:
        if hashlib.sha256(msg.scenario.encode()).hexdigest() != msg.sha256:
            raise ValueError(f"run {msg.run}: the scenario does not match its hash")
        if not RUN_ID.fullmatch(msg.run):  # it names a folder under --work: no "..", no "/"
            raise ValueError(f"run id: expected letters, digits, '-' or '_', got {msg.run!r}")
        run_options(msg)  # ValueError naming the field
        if msg.restart < 0:
            raise ValueError(f"restart: must be 0 or more, got {msg.restart}")
        self.check_law(msg)  # before the scenario, which names the law, is read
        try:
            sc = loads(msg.scenario, f"run {msg.run}: scenario")
        except ScenarioError as exc:
            raise ValueError(str(exc)) from None
        if sc.control.law != msg.law:
            raise ValueError(f"run {msg.run}: the scenario's law is {sc.control.law}, the request's {msg.law}")
        unknown = sorted(set(msg.agents) - set(sc.ids))
        if unknown:
            raise ValueError(f"run {msg.run}: no agent(s) {unknown} in the scenario")
        hosted = self.runs.get(msg.run)
        if hosted is None:
            folder = own_work(self.work, msg.run)  # the daemon's own: 0700, checked as a launcher's run folder
            access.write_file(folder / SCENARIO_FILE, msg.scenario)
            hosted = HostedRun(msg.run, folder, msg.sha256)
            self._open_router(session, hosted, sc)
            run = msg.run

            def on_launcher(sample: zenoh.Sample) -> None:
                if sample.kind == zenoh.SampleKind.DELETE:
                    self.gone.put(run)

            hosted.watch = session.liveliness().declare_subscriber(keys.alive_launcher(run), on_launcher, history=True)
            self.runs[msg.run] = hosted
        elif hosted.sha256 != msg.sha256:
            raise ValueError(f"run {msg.run}: a different scenario than the run's")
        if hosted.launcher_gone:
            raise ValueError(f"run {msg.run}: its launcher is gone")
        roles = {i: keys.sender_name(i) + (f".r{msg.restart}" if msg.restart else "") for i in msg.agents}
        if all(r in hosted.procs for r in roles.values()):  # asked again: the same processes
            return [self.state(msg.run, hosted.procs[r]) for r in roles.values()]
        busy = [p.role for p in hosted.running() if p.agent in msg.agents]
        if busy:
            raise ValueError(f"run {msg.run}: {', '.join(busy)} still running")
        if self.spawner is None:
            raise OSError(f"host {self.name} starts no agents")
        out = []
        for i, role in roles.items():
            args = agent_args(msg, i, hosted.folder, hosted.endpoint, self.spawner.pid, hosted.credential(i))
            popen = self.spawner.start("formation_swarm.agents", args, hosted.folder / f"{role}.log", cwd=hosted.folder)
            hosted.procs[role] = p = Proc(role, i, popen)
            log.info("%s: run %s: started %s (pid %d)", self.name, msg.run, role, popen.pid)
            out.append(self.state(msg.run, p))
        return out

    def _open_router(self, session: zenoh.Session, hosted: HostedRun, sc) -> None:
        """The run's own router: fresh credentials for each of its agents, the run's rules
        (`bus.access`, as on the launcher's router), a link to this daemon's router, which
        it lets carry the run. OSError if it does not open or link."""
        endpoint = run_endpoint(self.work, hosted.run)
        if endpoint is None:  # `formation host` checked the length (relay_endpoint)
            raise OSError(f"run {hosted.run}: --work {self.work}: too long for a unix socket")
        own_work(self.work, SECRETS)
        dictionary = access.write_credentials(hosted.folder, {
            u: access.new_credential(u) for u in map(access.agent_user, sc.ids)})
        relay = str(session.info.zid())
        conf = router_config([endpoint], [self.endpoint])
        conf.insert_json5("scouting/gossip/enabled", "false")  # it links to the relay and to nothing else
        conf.insert_json5("scouting/delay", "0")  # zenoh.open waits 0.5 s for scouting: that link is waited for below
        if self.credentials is not None:
            authenticate(conf, self.credentials)
        access.enforce(conf, dictionary, access.access_rules(sc, hosted.run, relay=relay), access.max_sessions(sc))
        try:
            router = zenoh.open(conf)
        except zenoh.ZError as exc:  # e.g. its port was taken meanwhile
            access.remove_credentials(hosted.folder)
            raise OSError(f"run {hosted.run}: its router: {str(exc).split(' at /')[0]}") from None
        deadline = time.monotonic() + LINK_WAIT
        while relay not in {str(z) for z in router.info.routers_zid()}:
            if time.monotonic() > deadline:
                router.close()
                access.remove_credentials(hosted.folder)
                raise OSError(f"run {hosted.run}: its router did not link to the host's within {LINK_WAIT:g} s")
            time.sleep(0.01)
        hosted.router, hosted.endpoint = router, endpoint
        # One session per process this daemon's fork server forked, as on the launcher's router;
        # it listens on nothing else (its link to the daemon's router is its own, outgoing).
        if self.spawner is not None:
            hosted.guard = SessionGuard(router, endpoint.split("/", 1)[1], self.spawner.pid, {})

    def _close_router(self, hosted: HostedRun) -> None:
        if hosted.guard is not None:
            hosted.guard.close()
            if any(hosted.guard.closed.values()):
                log.warning("%s: run %s: sessions closed on its router: %s", self.name, hosted.run, hosted.guard.closed)
            hosted.guard = None
        if hosted.router is not None:
            hosted.router.close()
            hosted.router = None
        access.remove_credentials(hosted.folder)
        with contextlib.suppress(OSError):
            os.unlink(hosted.endpoint.split("/", 1)[1])

    def send_signal(self, msg: wire.HostSignal) -> list[bytes]:
        hosted = self.runs.get(msg.run)
        p = hosted.procs.get(msg.role) if hosted else None
        if p is None:
            raise ValueError(f"run {msg.run}: no process {msg.role!r} on host {self.name}")
        if msg.signal not in (signal.SIGTERM, signal.SIGKILL):
            raise ValueError(f"signal {msg.signal}: only SIGTERM and SIGKILL")
        if p.popen.poll() is None:
            self._send(p, signal.Signals(msg.signal))
            if msg.signal == signal.SIGKILL:
                p.popen.wait()
        return [self.state(msg.run, p)]

    def _send(self, p: Proc, sig: signal.Signals) -> None:
        try:
            p.popen.send_signal(sig)
        except ProcessLookupError:
            return
        p.stopped_by = sig.name
        if sig == signal.SIGTERM and p.term_at is None:
            p.term_at = time.monotonic()

    def collect(self, msg: wire.HostCollect) -> list[bytes]:
        hosted = self.runs.get(msg.run)
        if hosted is None:
            raise ValueError(f"run {msg.run}: not on host {self.name}")
        out = []
        for path in sorted({f for pattern in SENT for f in hosted.folder.glob(pattern)}):
            data = path.read_bytes()
            for offset in range(0, max(len(data), 1), wire.FILE_CHUNK):
                out.append(self._msg(wire.FileChunk, run=msg.run, name=path.name, offset=offset, size=len(data),
                                     data=data[offset:offset + wire.FILE_CHUNK]))
        if msg.release and not hosted.running():
            self._forget(hosted)
        return out

    def _forget(self, hosted: HostedRun) -> None:
        if hosted.watch is not None:
            hosted.watch.undeclare()
        self._close_router(hosted)
        shutil.rmtree(hosted.folder, ignore_errors=True)
        del self.runs[hosted.run]
        log.info("%s: run %s: released", self.name, hosted.run)

    # --- the loop ------------------------------------------------------------------------

    def tick(self, exit_pub: zenoh.Publisher) -> None:
        """Report exits, stop the runs whose launcher is gone, SIGKILL what outlived GRACE."""
        while not self.gone.empty():
            hosted = self.runs.get(self.gone.get())
            if hosted is not None and not hosted.launcher_gone:
                hosted.launcher_gone = True
                log.warning("%s: run %s: the launcher is gone; stopping its agents (files kept in %s)",
                            self.name, hosted.run, hosted.folder)
                for p in hosted.running():
                    self._send(p, signal.SIGTERM)
        now = time.monotonic()
        for hosted in self.runs.values():
            for p in hosted.procs.values():
                code = p.popen.poll()
                if code is None:
                    if p.term_at is not None and now - p.term_at > GRACE:
                        self._send(p, signal.SIGKILL)
                elif not p.reported:
                    p.reported = True
                    log.info("%s: run %s: %s exited with code %d", self.name, hosted.run, p.role, code)
                    exit_pub.put(self.state(hosted.run, p))
        for hosted in [h for h in self.runs.values() if h.launcher_gone and not h.running()]:
            if hosted.watch is not None:  # nobody will ask for it: forget the run, keep its files
                hosted.watch.undeclare()
            self._close_router(hosted)
            del self.runs[hosted.run]

    def stop_all(self) -> None:
        """SIGTERM every agent of every run, wait up to GRACE, then SIGKILL; by pid."""
        procs = [p for hosted in self.runs.values() for p in hosted.running()]
        for p in procs:
            self._send(p, signal.SIGTERM)
        deadline = time.monotonic() + GRACE
        for p in procs:
            try:
                p.popen.wait(timeout=max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                self._send(p, signal.SIGKILL)
                p.popen.wait()
        for hosted in self.runs.values():
            self._close_router(hosted)


def serve(conf: zenoh.Config, name: str, work: Path, endpoint: str, stop: threading.Event,
          credentials: Credential | None = None) -> int:
    spawner = ForkServer()  # one import for all the runs it serves
    try:
        return _serve(Host(name, work, endpoint, credentials, spawner), conf, stop)
    finally:
        spawner.close()  # after stop_all: nothing of it is left to report


def _serve(host: Host, conf: zenoh.Config, stop: threading.Event) -> int:
    name, work, endpoint = host.name, host.work, host.endpoint
    with zenoh.open(conf) as session:
        queryable = session.declare_queryable(keys.host_request(name))
        exit_pub = publisher(session, keys.host_exit(name))  # reliable and never dropped
        token = session.liveliness().declare_token(keys.host_alive(name))
        log.info("%s: ready; its runs' routers link to %s; files under %s", name, endpoint, work)
        try:
            while not stop.is_set():
                query = queryable.try_recv()
                if query is not None:
                    with query:
                        host.handle(session, query)
                    continue
                host.tick(exit_pub)
                stop.wait(0.05)
        finally:
            host.stop_all()
            host.tick(exit_pub)
            # The token's removal travels as a declaration, which can overtake the last
            # exit reports (a put): give them time to leave before the launcher hears the
            # host is gone.
            time.sleep(LAST_WORDS)
            token.undeclare()
            queryable.undeclare()
    log.info("%s: stopped", name)
    return 0


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--name", required=True, help="this host's name, as in `formation run --place NAME=…`")
    p.add_argument("--connect", action="append", required=True, metavar="ENDPOINT",
                   help="the launcher's zenoh router, e.g. tcp/192.168.1.10:7447 (repeatable)")
    p.add_argument("--listen", action="append", metavar="ENDPOINT",
                   help="an endpoint of this host's router besides its unix socket in --work (default: none; "
                        "its agents connect to a router of their run)")
    p.add_argument("--work", type=Path, help="folder for the runs' files until they are sent, this user's alone "
                                             "(default: $XDG_RUNTIME_DIR/formation-swarm/host-<name>, else "
                                             "~/.cache/formation-swarm/host-<name>)")
    p.add_argument("--keys", type=Path, metavar="FILE",
                   help="this host's key bundle (formation keys issue NAME): mutual TLS on tls/ links")
    p.add_argument("--insecure", action="store_true", help="allow tcp/ endpoints off loopback (unencrypted)")


def main(a: argparse.Namespace) -> int:
    os.umask(RUN_UMASK)  # its runs' files, as a launcher's: 0640 at most, whatever the user's umask
    endpoints = [*a.connect, *(a.listen or [])]
    try:
        name = keys.check_host_name(a.name)
        for e in endpoints:
            check_endpoint(e, "--connect/--listen")
        bundle, warning = link_keys(endpoints, a.keys, a.insecure)
        if bundle is not None and bundle.name != name:
            raise ValueError(f"--keys {a.keys}: the bundle is host {bundle.name!r}'s, not {name!r}'s")
        work = a.work if a.work is not None else default_work(name)
        relay = relay_endpoint(work)
        own_work(work, SECRETS)
    except (ValueError, OSError) as exc:  # InsecureEndpoint is a ValueError
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if warning:
        sys.stderr.write(warning)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    credentials = None
    stop = threading.Event()

    def on_signal(signum, _frame):
        log.info("%s: signal %d, stopping", name, signum)
        stop.set()

    for s in (signal.SIGINT, signal.SIGTERM):
        signal.signal(s, on_signal)
    try:
        conf = router_config([*(a.listen or []), relay], list(a.connect))
        if bundle is not None:
            use_tls(conf, bundle)
            if bundle.password:  # its link to each run's router (bus.access: the hosts' rule) ...
                # slot 0's zid: the launcher's router admits a host's session by it (security/guard.py)
                authenticate(conf, Credential(host_user(name), bundle.password), slot=0)
                # ... and then its own router asks for a credential too (zenoh's user/password
                # handshake is all or nothing on a router): the relay's, of its runs' routers.
                credentials = relay_credential(work)
                conf.insert_json5("transport/auth/usrpwd/dictionary_file",
                                  json.dumps(str(work / SECRETS / RELAY_USERS)))
        return serve(conf, name, work, relay, stop, credentials)
    except zenoh.ZError as exc:  # e.g. the --listen port is taken
        print(f"error: {name}: {str(exc).split(' at /')[0]}", file=sys.stderr)
        return 1


def run_options(msg: wire.HostStart) -> RunOptions:
    """The run's options a start request carries (ValueError naming a bad one)."""
    return RunOptions(mode=msg.mode, startup_timeout=msg.startup_timeout, log_level=msg.log_level,
                      stream=msg.stream or None, command_max_age=msg.command_max_age)


def agent_args(msg: wire.HostStart, agent: int, folder: Path, endpoint: str, parent: int,
               credentials: Path | None = None) -> list[str]:
    """`python -m formation_swarm.agents` arguments of an agent this host starts: the run's options as the
    launcher's own agents get them, a client of this host's router, and SIGTERM when its
    `parent` (this daemon's fork server) dies, as a local agent when its launcher dies
    (bus.lifecycle)."""
    args = ["--scenario", str(folder / SCENARIO_FILE), "--scenario-sha256", msg.sha256, "--id", str(agent),
            "--run-id", msg.run, "--run-dir", str(folder), "--connect", endpoint, "--launcher-pid", str(parent),
            *option_flags(run_options(msg), AGENT_OPTIONS)]
    if credentials is not None:
        args += ["--credentials", str(credentials)]
    if msg.restart:
        args += ["--restart", str(msg.restart)]
    return args
