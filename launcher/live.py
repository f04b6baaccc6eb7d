"""A live view of a run: `formation run --view` and `--serve [PORT]`.

The launcher starts a Rerun gRPC proxy (the `rerun` binary of the rerun-sdk wheel) before
the world and the agents, and each of them streams its recording to the proxy while it
writes its own `.rrd` as before (`recording.open_stream(..., live=URL)`). The proxy
buffers what it has seen, so a viewer that joins late (`formation view RUN_DIR`) gets the
run from its start. Viewers come and go without the run noticing: they talk to the proxy,
never to the processes.

- `--view`: a proxy on 127.0.0.1 and a native viewer connected to it. The viewer is the
  user's window: it stays open when the run ends (as `rr.spawn()`'s does).
- `--serve [PORT]`: a proxy on every interface (gRPC on PORT, default 9876) plus Rerun's
  web viewer over HTTP; the URLs to open are printed. The proxy lets the web viewer's page
  in by rerun's own `--cors-allow-origin http://*:WEB_PORT` (by default it answers CORS
  only for localhost, 127.0.0.1 and rerun.io origins, so the printed URL failed from any
  other machine).

The proxy dies with the launcher (it is started through `bus.lifecycle`, which asks for
the parent-death signal and then runs the binary).
"""

from __future__ import annotations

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
READY_TIMEOUT = 30.0  # s for the proxy to listen
LOG_FILE = "live.log"  # the proxy's and the viewer's output, in the run folder


def grpc_url(host: str, port: int) -> str:
    return f"rerun+http://{host}:{port}/proxy"


@dataclass
class LiveView:
    """What the user asked for; `start` makes it happen for one run."""

    view: bool = False
    serve: int | None = None  # the gRPC port of --serve (0: a free one)
    proxy: subprocess.Popen | None = field(default=None, init=False)
    viewer: subprocess.Popen | None = field(default=None, init=False)
    url: str | None = field(default=None, init=False)  # what the run's processes stream to
    web: str | None = field(default=None, init=False)  # --serve: the web viewer's URL, as printed

    def start(self, run_dir: Path, stream: TextIO) -> str:
        """Start the proxy (and the viewer); returns the URL the processes stream to."""
        from formation_swarm import (
            recording,  # rerun-sdk: a second of imports that `formation status` (same CLI) need not pay
        )

        rerun = recording.rerun_binary()
        port = self.serve or free_port()
        args = [rerun, "--port", str(port)]
        if self.serve is not None:
            web_port = free_port("0.0.0.0")
            # The proxy answers CORS only for a localhost, 127.0.0.1 or rerun.io origin: the
            # web viewer's own page, reached by any name or address, is let in by its port.
            args += ["--serve-web", "--bind", "0.0.0.0", "--web-viewer-port", str(web_port),
                     "--cors-allow-origin", f"http://*:{web_port}"]
        else:
            args += ["--serve-grpc", "--bind", "127.0.0.1"]
        with open(run_dir / LOG_FILE, "ab") as log:
            # The parent-death signal, then the binary itself (the shim execs it).
            self.proxy = subprocess.Popen([sys.executable, "-P", "-m", "formation_swarm.bus.lifecycle", str(os.getpid()), *args],
                                          stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                          start_new_session=True)
        deadline = time.monotonic() + READY_TIMEOUT
        while not _listening(port):
            if self.proxy.poll() is not None or time.monotonic() > deadline:
                self.stop()
                tail = (run_dir / LOG_FILE).read_text(errors="replace").strip().splitlines()[-1:] or ["no output"]
                raise UserError(f"cannot serve the live view on port {port}: {tail[0][-300:]}")
            time.sleep(0.05)
        self.url = grpc_url("127.0.0.1", port)
        if self.serve is not None:
            host = socket.gethostname()
            public = grpc_url(host, port)
            self.web = f"http://{host}:{web_port}/?url={urllib.parse.quote(public, safe='')}"
            stream.write(f"live view: rerun {public}\n       or: {self.web}\n")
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


def _listening(port: int) -> bool:
    with socket.socket() as sock:
        sock.settimeout(0.5)
        return sock.connect_ex(("127.0.0.1", port)) == 0
