"""`formation run … --place NAME=ID,ID,…`: agents started on other machines by their
`formation host` daemons (hosts/daemon.py), through the routers' link.

`parse_places` checks the flags before anything starts. `Hosts` is the launcher's side of
the protocol (a host stops a run's agents when the launcher's token goes; `launch`
declares it): it waits a bounded time for each host's token,
checks that each has the run's law from the same distribution at the same version
(`HostCheck`), starts agents there (`HostStart`: the resolved scenario's text and its
SHA-256, and the law again), follows
their exits (`formation/host/<name>/exit`) and, at the end, brings their files back
(`HostCollect`). A `RemoteProc` stands for one remote process where the launcher expects a
`subprocess.Popen`: pid, poll, wait, send_signal, kill.
"""

from __future__ import annotations

import hashlib
import os
import re
import signal
import subprocess
import threading
import time
from pathlib import Path
from typing import TextIO

import zenoh

from formation_swarm.bus import keys, wire
from formation_swarm.bus.access import open_file

REQUEST_TIMEOUT = 10.0  # s for a host to answer a start or a signal
COLLECT_TIMEOUT = 120.0  # s for a host to send a run's files
EXIT_WAIT = 15.0  # s `wait()` without a timeout waits for a host's exit report
STOP_LOOK = 0.05  # s between looks at the launcher's stop flag while it waits for hosts
RETRY = 0.1  # s before a request that found no queryable, though the bus reports one, is sent again
ASK_ANYWAY = 1.0  # s between requests to a host whose queryable the bus has not reported
FILE_NAME = re.compile(r"agent[-_]\d+(\.r\d+)?\.(rrd|json|log)")  # what a host may write into the run folder


class PlacementError(RuntimeError):
    """A host that is missing, refuses or does not answer; the message names it."""


def parse_places(values: list[str], ids) -> dict[str, tuple[int, ...]]:
    """`NAME=ID,ID,…` values -> {host: agent ids}. ValueError, naming the value, for a
    malformed one, an unknown agent, an agent placed twice or a host named twice."""
    known = set(ids)
    places: dict[str, tuple[int, ...]] = {}
    where: dict[int, str] = {}
    for value in values:
        name, sep, rest = value.partition("=")
        if not sep:
            raise ValueError(f"--place {value!r}: expected NAME=ID,ID,...")
        try:
            keys.check_host_name(name)
        except ValueError as exc:
            raise ValueError(f"--place {value!r}: {exc}") from None
        if name in places:
            raise ValueError(f"--place {value!r}: host {name} is placed twice (one --place per host)")
        items = rest.split(",")
        if not all(re.fullmatch(r"\d+", x.strip()) for x in items):
            raise ValueError(f"--place {value!r}: expected agent ids separated by commas after '='")
        agents = tuple(int(x) for x in items)
        for i in agents:
            if i not in known:
                raise ValueError(f"--place {value!r}: no agent {i} in the scenario (agents {sorted(known)})")
            if i in where:
                raise ValueError(f"--place {value!r}: agent {i} is placed twice (also on {where[i]})")
            where[i] = name
        places[name] = agents
    return places


def _twins(host: str, n: int) -> str:
    return f"host {host}: {n} daemons answer to this name (give each machine its own --name)"


class RemoteProc:
    """One agent process on a host, with the part of `subprocess.Popen` the launcher uses."""

    def __init__(self, hosts: Hosts, host: str, role: str, pid: int):
        self.hosts, self.host, self.role, self.pid = hosts, host, role, pid
        self.returncode: int | None = None
        self.lost = ""  # why its end is unknown (its host is gone)
        self.done = threading.Event()

    def ended(self, code: int, lost: str = "") -> None:
        if self.returncode is None:
            self.returncode, self.lost = code, lost
            self.done.set()

    def poll(self) -> int | None:
        return self.returncode

    def wait(self, timeout: float | None = None) -> int:
        if not self.done.wait(EXIT_WAIT if timeout is None else timeout):
            if timeout is not None:
                raise subprocess.TimeoutExpired(self.role, timeout)
            self.ended(1, f"host {self.host} did not report its exit")
        return self.returncode

    def send_signal(self, sig: int) -> None:
        if self.returncode is None:
            self.hosts.signal(self, sig)

    def terminate(self) -> None:
        self.send_signal(signal.SIGTERM)

    def kill(self) -> None:
        self.send_signal(signal.SIGKILL)


class Hosts:
    """The launcher's side of the hosts of one run (on the launcher's router session)."""

    def __init__(self, session: zenoh.Session, run_id: str, places: dict[str, tuple[int, ...]],
                 scenario_text: str, opts, stream: TextIO, law=None):
        self.session, self.run_id, self.places, self.opts, self.stream = session, run_id, places, opts, stream
        # The run's control law (scenario.laws.Law): each host must have it, same distribution and version.
        self.law = {"law": law.name, "law_dist": law.dist, "law_version": law.version} if law is not None else None
        self.scenario_text = scenario_text
        self.sha256 = hashlib.sha256(scenario_text.encode()).hexdigest()
        self.where = {i: name for name, ids in places.items() for i in ids}
        self.procs: dict[str, RemoteProc] = {}
        self.early: dict[tuple[str, str], wire.ProcessState] = {}
        self.present: set[str] = set()
        self.lost: dict[str, str] = {}  # host -> why
        self.files: dict[str, list[str]] = {name: [] for name in places}
        self.lock = threading.Lock()
        # What the waits below wait on, under `lock`: a host's token comes or goes, the bus
        # reports a host's queryable or its end (`matched`, and `matches` counts the reports).
        self.changed = threading.Condition(self.lock)
        self.matched: dict[str, bool] = {name: False for name in places}
        self.matches: dict[str, int] = {name: 0 for name in places}
        self.seq = 0
        self.declared = [session.liveliness().declare_subscriber(keys.all_hosts_alive(), self._on_alive, history=True)]
        self.declared += [session.declare_subscriber(keys.host_exit(name), self._on_exit) for name in places]
        for name in places:
            # Only for its matching status: the requests go by `session.get`, each with its own timeout.
            querier = session.declare_querier(keys.host_request(name))
            listener = querier.declare_matching_listener(lambda status, name=name: self._on_match(name, status.matching))
            self.declared += [listener, querier]

    def placed(self, agent: int) -> str | None:
        return self.where.get(agent)

    def _msg(self, cls, **kw) -> bytes:
        self.seq += 1
        return wire.encode(cls("launcher", self.seq, 0.0, **kw))

    def _on_alive(self, sample: zenoh.Sample) -> None:
        try:
            name = keys.host_of(str(sample.key_expr))
        except ValueError:
            return
        with self.lock:
            self.changed.notify_all()
            if sample.kind == zenoh.SampleKind.PUT:
                self.present.add(name)
                return
            self.present.discard(name)
            if name not in self.places or name in self.lost:
                return
            self.lost[name] = f"host {name} is gone"
            procs = [p for p in self.procs.values() if p.host == name and p.returncode is None]
        for p in procs:
            p.ended(1, f"lost with host {name} (its daemon or its link is gone)")
        self.stream.write(f"warning: host {name} is gone; lost {', '.join(p.role for p in procs) or 'no process'}\n")

    def _on_match(self, host: str, matching: bool) -> None:
        with self.lock:
            self.matched[host] = matching
            self.matches[host] += 1
            self.changed.notify_all()

    def _reachable(self, host: str, deadline: float, seen: int = -1) -> int | None:
        """Until the bus reports a queryable of `host`, or the host is lost: the count of
        reports then, None at `deadline` or when the host is lost. After a request that
        found none (`seen`, the count then) it waits for the next report, but at most
        RETRY s while the bus still says matched: the match is this router's view, and a
        query routed over a link that is still coming up can find nobody with no new report
        to follow (seen in a loaded CI run: a TLS host's request waited out its 30 s)."""
        with self.lock:
            if self.matched[host] and self.matches[host] == seen:
                self.changed.wait_for(lambda: host in self.lost or self.matches[host] != seen,
                                      timeout=max(0.0, min(RETRY, deadline - time.monotonic())))
            # And without a report, a request still goes every ASK_ANYWAY s: the report is
            # a hint, the reply is the answer.
            self.changed.wait_for(lambda: host in self.lost or self.matched[host],
                                  timeout=max(0.0, min(ASK_ANYWAY, deadline - time.monotonic())))
            return self.matches[host] if host not in self.lost and time.monotonic() < deadline else None

    def _on_exit(self, sample: zenoh.Sample) -> None:
        try:
            name = keys.host_of(str(sample.key_expr))
            msg = wire.decode(sample.payload.to_bytes(), wire.ProcessState, 0, f"host-{name}")
        except (ValueError, wire.WireError):
            return
        self._update(name, msg)

    def _update(self, host: str, msg: wire.ProcessState) -> None:
        if msg.run != self.run_id or msg.running:
            return
        with self.lock:
            p = self.procs.get(msg.role)
            if p is None:  # its exit came before the reply that started it
                self.early[(host, msg.role)] = msg
                return
        if p.host == host:
            p.ended(msg.code)

    def _ask(self, host: str, payload: bytes, timeout: float, expect) -> list:
        """One request to a host: its decoded replies; PlacementError on an error or none.

        A request that finds no queryable returns at once with no reply: right after the
        routers link up, a host's token can arrive before its queryable. So a request waits
        until the bus reports the host's queryable (its querier's matching status; or
        ASK_ANYWAY s), and an empty answer waits for the next report (or RETRY s), until
        `timeout`; every request is idempotent on the host.
        """
        deadline = time.monotonic() + timeout
        seen = -1
        while True:
            seen = self._reachable(host, deadline, seen)
            if seen is None:
                raise PlacementError(f"host {host} did not answer within {timeout:g} s")
            replies, errors, repliers = [], [], set()
            # No consolidation: every reply comes on the request key, and each one counts.
            for reply in self.session.get(keys.host_request(host), payload=payload,
                                          timeout=max(0.1, deadline - time.monotonic()),
                                          consolidation=zenoh.ConsolidationMode.NONE):
                repliers.add(str(reply.replier_id))
                if reply.ok is not None:
                    try:
                        replies.append(wire.decode(reply.ok.payload.to_bytes(), expect, 0, f"host-{host}"))
                    except wire.WireError as exc:
                        errors.append(f"bad reply: {exc}")
                else:
                    errors.append(reply.err.payload.to_string())
            if len(repliers) > 1:
                raise PlacementError(_twins(host, len(repliers)))
            if errors:
                raise PlacementError(f"host {host}: {errors[0]}")
            if replies:
                return replies
            if time.monotonic() > deadline or host in self.lost:
                raise PlacementError(f"host {host} did not answer within {timeout:g} s")

    def wait(self, timeout: float, stop=lambda: False) -> None:
        """Until every placed host's token is present and one daemon answers to each name;
        PlacementError naming the missing or doubled."""
        deadline = time.monotonic() + timeout
        with self.lock:
            while True:
                missing = sorted(set(self.places) - self.present)
                if not missing:
                    break
                if stop():
                    raise PlacementError(f"interrupted while waiting for host(s) {', '.join(missing)}")
                if time.monotonic() > deadline:
                    raise PlacementError(
                        f"host(s) {', '.join(missing)} did not answer within {timeout:g} s "
                        f"(is `formation host --name {missing[0]}` running and linked to this router?)")
                # Woken by the hosts' tokens (`_on_alive`). `stop` is a flag the launcher's
                # signal handler sets, with no event to wait on: looked at every STOP_LOOK s.
                self.changed.wait(min(STOP_LOOK, max(0.0, deadline - time.monotonic())))
        for host in self.places:
            self._one_daemon(host, max(REQUEST_TIMEOUT, deadline - time.monotonic()))
        if self.law is not None:
            for host in self.places:
                self.check_law(host)

    def check_law(self, host: str) -> None:
        """PlacementError naming the host and the law unless `host` has the run's law from
        the same distribution at the same version (before any process of the run starts)."""
        self._ask(host, self._msg(wire.HostCheck, run=self.run_id, **self.law), REQUEST_TIMEOUT, wire.HostCheck)

    def _one_daemon(self, host: str, timeout: float) -> None:
        """Ask `host` about this run (it has none yet, so every daemon answers with an
        error) and count who answers: two daemons with one name would each start the
        agents placed there."""
        req = self._msg(wire.HostCollect, run=self.run_id, release=0)
        deadline = time.monotonic() + timeout
        seen = -1
        while True:
            seen = self._reachable(host, deadline, seen)
            if seen is None:  # its token came, its queryable never did
                raise PlacementError(f"host {host} did not answer within {timeout:g} s")
            repliers = {str(r.replier_id) for r in self.session.get(
                keys.host_request(host), payload=req, timeout=max(0.1, min(2.0, deadline - time.monotonic())),
                consolidation=zenoh.ConsolidationMode.NONE)}
            if len(repliers) > 1:
                raise PlacementError(_twins(host, len(repliers)))
            if repliers:
                return
            if time.monotonic() > deadline:
                raise PlacementError(f"host {host} did not answer within {timeout:g} s")

    def start(self, agent: int, restart: int = 0) -> RemoteProc:
        host = self.where[agent]
        if host in self.lost:
            raise PlacementError(f"agent {agent}: {self.lost[host]}")
        req = self._msg(wire.HostStart, run=self.run_id, scenario=self.scenario_text, sha256=self.sha256,
                        agents=(agent,), restart=restart, mode=self.opts.mode,
                        startup_timeout=self.opts.startup_timeout, log_level=self.opts.log_level,
                        command_max_age=self.opts.command_max_age, stream=self.opts.stream or "", **(self.law or {}))
        (state,) = self._ask(host, req, REQUEST_TIMEOUT, wire.ProcessState)[:1]
        p = RemoteProc(self, host, state.role, state.pid)
        with self.lock:
            self.procs[state.role] = p
            early = self.early.pop((host, state.role), None)
        self._update(host, early or state)
        return p

    def signal(self, p: RemoteProc, sig: int) -> None:
        if p.host in self.lost:
            p.ended(1, f"lost with host {p.host}")
            return
        req = self._msg(wire.HostSignal, run=self.run_id, role=p.role, signal=int(sig))
        try:
            for state in self._ask(p.host, req, REQUEST_TIMEOUT, wire.ProcessState):
                self._update(p.host, state)
        except PlacementError as exc:
            self.stream.write(f"warning: {exc}\n")

    def collect(self, run_dir: Path) -> None:
        """Each reachable host's files of the run into `run_dir`; the host then deletes them."""
        for host in self.places:
            if host in self.lost:
                continue
            req = self._msg(wire.HostCollect, run=self.run_id, release=1)
            try:
                chunks = self._ask(host, req, COLLECT_TIMEOUT, wire.FileChunk)
            except PlacementError as exc:
                self.stream.write(f"warning: {exc}; its files stay on the host\n")
                continue
            files: dict[str, bytearray] = {}
            got: dict[str, int] = {}
            for c in chunks:
                if c.run != self.run_id or not FILE_NAME.fullmatch(c.name) or c.offset + len(c.data) > c.size:
                    continue
                buf = files.setdefault(c.name, bytearray(c.size))
                buf[c.offset:c.offset + len(c.data)] = c.data
                got[c.name] = got.get(c.name, 0) + len(c.data)
            for name, data in files.items():
                if got[name] != len(data):
                    self.stream.write(f"warning: host {host}: {name} arrived incomplete; not kept\n")
                    continue
                with os.fdopen(open_file(Path(run_dir) / name), "wb") as f:  # 0640, never through a symlink
                    f.write(bytes(data))
                self.files[host].append(name)

    def annotate(self, summary: dict) -> None:
        """The summary's `hosts` section, and which processes were lost with their host."""
        for role, p in self.procs.items():
            if p.lost and role in summary["processes"]:
                summary["processes"][role]["lost"] = p.lost
        summary["hosts"] = {
            name: {"agents": list(ids), "status": "lost" if name in self.lost else "ok",
                   "lost": sorted(r for r, p in self.procs.items() if p.host == name and p.lost),
                   "files": self.files[name]}
            for name, ids in self.places.items()
        }

    def close(self) -> None:
        for d in self.declared:
            d.undeclare()
        self.declared = []
