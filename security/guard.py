"""Each user of a run's router holds at most the sessions its part needs (docs/security.md,
"Sessions").

zenoh 1.10 bounds sessions for the whole router only (`transport/unicast/max_sessions`),
and its connectivity API lists links and reports their opening, but names neither the
user a link authenticated as (`Link.auth_identifier` is None under user/password) nor
closes one. The router lives in the launcher's process, so its sockets are this process's
file descriptors: `SessionGuard` watches the router's links and closes a session that is
not allowed by shutting down the router's socket of its link (zenoh sees the end of the
stream and drops the session at once). What is allowed:

- on the unix socket (only this run's own children use it): one session per process that
  this run's fork server forked (the kernel names the peer's pid, SO_PEERCRED);
- on TCP or TLS (`formation status`, `stop`, `fault`, host daemons, or anyone who holds
  some credentials): a session whose zid is one of the run's users' slot zids
  (`bus.access.session_zid`, derived from each user's password). zenoh refuses a second
  session under a zid that is in use, so a user holds at most its quota
  (`bus.access.SESSION_QUOTA`), and cannot claim another user's zids.

A closed client reconnects at once (zenoh clients retry), and is closed again; the
router's `max_sessions` holds the quotas and room for those (`bus.access.max_sessions`).

A link the guard could not check (an error of its own) is logged with its traceback and
counted: `closed["errors"]`, in summary.json's `sessions_closed` next to the sessions it
closed; the guard goes on with the next link.
"""

from __future__ import annotations

import logging
import os
import queue
import socket
import struct
import threading

import zenoh

from formation_swarm.bus.access import UNIX_LINK

_PEERCRED = struct.Struct("3i")  # struct ucred: pid, uid, gid

log = logging.getLogger("formation.guard")


def _address(locator: str) -> tuple[str, int] | None:
    """(host, port) of a `tcp/HOST:PORT` or `tls/[HOST]:PORT` locator, or None."""
    host, colon, port = locator.split("/", 1)[-1].split("#")[0].rpartition(":")
    if not colon or not port.isdigit():
        return None
    return host.strip("[]"), int(port)


def _parent(pid: int) -> int | None:
    try:
        return int(open(f"/proc/{pid}/stat").read().rsplit(")", 1)[1].split()[1])
    except (OSError, ValueError, IndexError):
        return None


def _sockets():
    """(fd, a socket object on a dup of it) for each socket this process holds; close each."""
    for name in os.listdir("/proc/self/fd"):
        fd = int(name)
        try:
            if not os.readlink(f"/proc/self/fd/{fd}").startswith("socket:"):
                continue
            s = socket.socket(fileno=os.dup(fd))
        except OSError:
            continue
        yield fd, s


class SessionGuard:
    def __init__(self, router: zenoh.Session, unix_path: str | None, fork_server: int, zids: dict[str, str]):
        self.unix_path, self.fork_server, self.zids = unix_path, fork_server, zids
        # Sessions closed, by rule, and links it could not check (summary.json `sessions_closed`).
        self.closed = {"unix": 0, "zid": 0, "errors": 0}
        self.known: dict[int, int] = {}  # pid -> inode of the one unix socket it may hold
        self.events: queue.Queue = queue.Queue()
        self.thread = threading.Thread(target=self._run, name="session-guard", daemon=True)
        self.thread.start()
        self.listener = router.info.declare_link_events_listener(self._on_link, history=True)

    def _on_link(self, event) -> None:  # a zenoh thread: only queue it
        if event.kind == zenoh.SampleKind.PUT:
            link = event.link
            self.events.put((str(link.zid), str(link.src), str(link.dst)))

    def _run(self) -> None:
        while True:
            item = self.events.get()
            if item is None:
                return
            try:
                self.check(*item)
            except Exception:  # never let the guard end the launcher, nor fail without a word
                self.closed["errors"] += 1
                log.warning("session guard: could not check the link of zid %s (%s -> %s); "
                            "its session stays open", *item, exc_info=True)

    def check(self, zid: str, src: str, dst: str) -> None:
        if src.startswith(UNIX_LINK + "/"):
            self._check_unix()
        elif zid not in self.zids:
            self._close_inet(_address(src), _address(dst))

    def _check_unix(self) -> None:
        """Every session on the unix socket: one per process of the run's fork server (a
        process whose socket closed may open a new one)."""
        held = []  # (pid, inode, socket) of each session on the router's unix socket
        for _fd, s in _sockets():
            try:
                if s.family == socket.AF_UNIX and not s.getsockopt(socket.SOL_SOCKET, socket.SO_ACCEPTCONN) \
                        and s.getsockname() == self.unix_path:
                    pid = _PEERCRED.unpack(s.getsockopt(socket.SOL_SOCKET, socket.SO_PEERCRED, _PEERCRED.size))[0]
                    held.append((pid, os.fstat(s.fileno()).st_ino, s))
                    continue
            except OSError:
                pass
            s.close()
        open_inodes = {inode for _, inode, _ in held}
        self.known = {pid: inode for pid, inode in self.known.items() if inode in open_inodes}
        for pid, inode, s in held:
            with s:
                if not (_parent(pid) == self.fork_server and self.known.setdefault(pid, inode) == inode):
                    self._end(s, "unix")

    def _close_inet(self, local: tuple[str, int] | None, peer: tuple[str, int] | None) -> None:
        if local is None or peer is None:
            return
        for _fd, s in _sockets():
            with s:
                try:
                    ours = s.family in (socket.AF_INET, socket.AF_INET6) and s.getsockname()[:2] == local \
                        and s.getpeername()[:2] == peer
                except OSError:  # not connected (a listener), or gone
                    ours = False
                if ours:
                    self._end(s, "zid")

    def _end(self, s: socket.socket, why: str) -> None:
        """End the session on the router's socket that `s` duplicates (shutting it down
        reaches the router's descriptor too; closing `s` alone would not), counted by `why`."""
        try:
            s.shutdown(socket.SHUT_RDWR)
            self.closed[why] += 1
        except OSError:  # it closed meanwhile
            pass

    def close(self) -> None:
        self.listener.undeclare()
        self.events.put(None)
        self.thread.join(timeout=5)
