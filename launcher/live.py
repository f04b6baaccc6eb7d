"""A live view of a run: `formation run --view` and `--serve [PORT]`.

The launcher starts a Rerun gRPC proxy (the `rerun` binary of the rerun-sdk wheel) before
the world and the agents, and each of them streams its recording to the proxy while it
writes its own `.rrd` as before (`recording.open_stream(..., live=URL)`). The proxy
buffers what it has seen, so a viewer that joins late (`formation view RUN_DIR`) gets the
run from its start. Viewers come and go without the run noticing: they talk to the proxy,
never to the processes.

- `--view`: a proxy on 127.0.0.1 and a native viewer connected to it. The viewer is the
  user's window: it stays open when the run ends (as `rr.spawn()`'s does).
- `--serve [PORT | ADDR:PORT]`: a proxy (gRPC on PORT, default 9876) plus Rerun's web
  viewer over HTTP, on 127.0.0.1 unless ADDR is given; the URLs to open are printed. Off
  loopback it needs `--serve-open`, which says the stream is open to anyone who reaches the
  port: the proxy has no authentication, and anyone who reaches it reads the whole run
  and can add messages that every viewer is served (rerun 0.41's proxy has no option to
  refuse writes). The proxy lets the web viewer's page in by rerun's own
  `--cors-allow-origin http://*:WEB_PORT` (by default it answers CORS only for localhost,
  127.0.0.1 and rerun.io origins, so the printed URL failed from any other machine).

The launcher knows its proxy is its own: a port something already listens on is refused
before the proxy starts, and the proxy counts as ready only once a listening socket on its
port is one of the proxy's own descriptors (/proc/PID/fd), never because the port answers
(another user listening there first would be streamed the run). Either refusal is one
line, exit 2, before any process of the run starts.

The proxy dies with the launcher (it is started through `bus.lifecycle`, which asks for
the parent-death signal and then runs the binary).
"""

from __future__ import annotations

import ipaddress
import os
import socket
import subprocess
import sys
import time
import urllib.parse
from dataclasses import dataclass, field
from pathlib import Path
from typing import TextIO

from formation_swarm.bus.processes import free_port, stop_processes
from formation_swarm.rundir.folder import UserError

DEFAULT_PORT = 9876  # Rerun's own default gRPC port
DEFAULT_BIND = "127.0.0.1"  # --serve without an address: this machine only
READY_TIMEOUT = 30.0  # s for the proxy to listen
LOG_FILE = "live.log"  # the proxy's and the viewer's output, in the run folder


def grpc_url(host: str, port: int) -> str:
    return f"rerun+http://{host}:{port}/proxy"


def serve_address(text: str) -> tuple[str, int]:
    """`--serve`'s value, `PORT` or `ADDR:PORT` (an IPv4 address), as (ADDR, PORT);
    ValueError naming what is wrong."""
    host, sep, port_text = text.rpartition(":")
    host = host if sep else DEFAULT_BIND
    try:
        port = int(port_text)
        ipaddress.IPv4Address(host)
    except ValueError:
        raise ValueError(f"--serve {text!r}: expected PORT or ADDR:PORT (an IPv4 address)") from None
    if not 0 <= port <= 65535:
        raise ValueError(f"--serve {text!r}: port {port} is not in 0..65535")
    return host, port


def is_loopback(host: str) -> bool:
    return ipaddress.ip_address(host).is_loopback


def listening_inodes(port: int) -> set[int]:
    """The socket inodes of every TCP socket (IPv4 and IPv6) that listens on `port` on this
    machine's network namespace (/proc/net/tcp*)."""
    out = set()
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        try:
            lines = Path(table).read_text().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            f = line.split()
            if len(f) > 9 and f[3] == "0A" and int(f[1].rsplit(":", 1)[1], 16) == port:  # 0A: LISTEN
                out.add(int(f[9]))
    return out


def socket_inodes(pid: int) -> set[int]:
    """The inodes of the sockets among `pid`'s descriptors."""
    out = set()
    try:
        fds = os.listdir(f"/proc/{pid}/fd")
    except OSError:
        return out
    for fd in fds:
        try:
            target = os.readlink(f"/proc/{pid}/fd/{fd}")
        except OSError:
            continue
        if target.startswith("socket:["):
            out.add(int(target[8:-1]))
    return out


def owns_listener(pid: int, port: int) -> bool | None:
    """Whether `pid` listens on `port`: True, False if only other processes do, None if
    nothing listens there (yet)."""
    listeners = listening_inodes(port)
    if not listeners:
        return None
    return bool(listeners & socket_inodes(pid))


@dataclass
class LiveView:
    """What the user asked for; `start` makes it happen for one run."""

    view: bool = False
    serve: int | None = None  # the gRPC port of --serve (0: a free one)
    bind: str = DEFAULT_BIND  # --serve ADDR:PORT's address
    open: bool = False  # --serve-open: the user knows that the stream is open to anyone who reaches it
    proxy: subprocess.Popen | None = field(default=None, init=False)
    viewer: subprocess.Popen | None = field(default=None, init=False)
    url: str | None = field(default=None, init=False)  # what the run's processes stream to
    web: str | None = field(default=None, init=False)  # --serve: the web viewer's URL, as printed

    def check(self) -> None:
        """UserError unless the stream is served on loopback, or the user said it is open."""
        if self.serve is not None and not is_loopback(self.bind) and not self.open:
            raise UserError(f"--serve {self.bind}: off loopback the live stream is open to anyone who reaches the "
                            f"port (no authentication; they can also write into it): add --serve-open, or serve on "
                            f"127.0.0.1 and watch through an SSH tunnel (docs/security.md)")

    def start(self, run_dir: Path, stream: TextIO) -> str:
        """Start the proxy (and the viewer); returns the URL the processes stream to."""
        from formation_swarm import (
            recording,  # rerun-sdk: a second of imports that `formation status` (same CLI) need not pay
        )

        rerun = recording.rerun_binary()
        self.check()
        bind = self.bind if self.serve is not None else DEFAULT_BIND
        port = self.serve or free_port(bind)
        if listening_inodes(port):
            raise UserError(f"cannot serve the live view on port {port}: the port is taken (another process listens "
                            f"there); choose another with --serve PORT")
        args = [rerun, "--port", str(port)]
        ports = [port]
        if self.serve is not None:
            web_port = free_port(bind)
            ports.append(web_port)
            # The proxy answers CORS only for a localhost, 127.0.0.1 or rerun.io origin: the
            # web viewer's own page, reached by any name or address, is let in by its port.
            args += ["--serve-web", "--bind", bind, "--web-viewer-port", str(web_port),
                     "--cors-allow-origin", f"http://*:{web_port}"]
        else:
            args += ["--serve-grpc", "--bind", bind]
        with open(run_dir / LOG_FILE, "ab") as log:
            # The parent-death signal, then the binary itself (the shim execs it).
            self.proxy = subprocess.Popen([sys.executable, "-P", "-m", "formation_swarm.bus.lifecycle", str(os.getpid()), *args],
                                          stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                          start_new_session=True)
        deadline = time.monotonic() + READY_TIMEOUT
        waiting = list(ports)
        while waiting:
            owned = owns_listener(self.proxy.pid, waiting[0])
            if owned:
                waiting.pop(0)
                continue
            if owned is False or self.proxy.poll() is not None or time.monotonic() > deadline:
                self.stop()
                tail = (run_dir / LOG_FILE).read_text(errors="replace").strip().splitlines()[-1:] or ["no output"]
                why = "another process listens there, not the proxy" if owned is False else tail[0][-300:]
                raise UserError(f"cannot serve the live view on port {waiting[0]}: {why}")
            time.sleep(0.05)
        self.url = grpc_url("127.0.0.1" if bind == "0.0.0.0" else bind, port)
        if self.serve is not None:
            host = socket.gethostname() if bind == "0.0.0.0" else bind
            public = grpc_url(host, port)
            self.web = f"http://{host}:{web_port}/?url={urllib.parse.quote(public, safe='')}"
            note = (" (open: anyone who reaches the port reads the run and can write into it; no authentication)"
                    if not is_loopback(bind) else " (this machine only; from elsewhere: an SSH tunnel, "
                                                  "docs/security.md)")
            stream.write(f"live view: rerun {public}{note}\n       or: {self.web}\n")
        if self.view:
            # Its own session: a Ctrl-C on the run's terminal stops the run, not the window.
            with open(run_dir / LOG_FILE, "ab") as log:
                self.viewer = subprocess.Popen([rerun, self.url], stdout=log, stderr=subprocess.STDOUT,
                                               stdin=subprocess.DEVNULL, start_new_session=True)
        stream.flush()
        return self.url

    def pids(self) -> dict[str, int]:
        return {name: p.pid for name, p in (("rerun-proxy", self.proxy), ("viewer", self.viewer)) if p is not None}

    def stop(self, stream: TextIO | None = None, run_dir: Path | None = None) -> None:
        """Stop the proxy (every process has flushed its stream by now). The viewer stays;
        if it failed (no display, say), that is said, since the run went on without it."""
        v = self.viewer
        if stream is not None and v is not None and v.poll() not in (None, 0):
            where = f" (see {run_dir / LOG_FILE})" if run_dir is not None else ""
            stream.write(f"warning: the viewer exited with code {v.returncode}{where}; the run went on without it\n")
        if self.proxy is not None:
            stop_processes([self.proxy], 10.0)

