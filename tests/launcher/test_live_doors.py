"""The live stream is served on purpose (issue 37, attack 2): `--serve` listens on
loopback unless an address is given, and off loopback only with `--serve-open`; a port
that another user (nobody) listens on first is refused in one line, exit 2, before any
process of the run starts, and that user is streamed nothing; the launcher takes the
proxy as ready only when the proxy's own pid holds the listening socket."""

from __future__ import annotations

import contextlib
import io
import os
import select
import signal
import socket
import subprocess
import sys
import time

import pytest

from formation_swarm.bus.processes import free_port
from formation_swarm.launcher import live
from formation_swarm.launcher.live import LiveView, listening_inodes
from formation_swarm.rundir.folder import UserError
from tests.conftest import ROOT, SCENARIOS

NOBODY = 65534
as_root = pytest.mark.skipif(os.getuid() != 0, reason="needs root, to act as another user (nobody)")
pytest.importorskip("rerun", reason="rerun-sdk (its rerun binary) is not installed")


@contextlib.contextmanager
def nobody_listening(port: int, bind: str = "0.0.0.0", limit: float = 120.0):
    """A forked child, as nobody, listening on `port`, reading whatever connects, for at
    most `limit` s; yields a function that stops it (SIGTERM, by pid) and returns the
    bytes it received."""
    ready_r, ready_w = os.pipe()
    count_r, count_w = os.pipe()
    pid = os.fork()
    if pid == 0:  # the child: nobody's listener
        try:
            os.close(ready_r)
            os.close(count_r)
            os.setgid(NOBODY)
            os.setuid(NOBODY)
            srv = socket.socket()
            srv.bind((bind, port))
            srv.listen(16)
            os.write(ready_w, b"1")
            stop = []
            signal.signal(signal.SIGTERM, lambda *_: stop.append(1))
            conns, total, deadline = [], 0, time.monotonic() + limit
            while not stop and time.monotonic() < deadline:
                with contextlib.suppress(InterruptedError):
                    readable, _, _ = select.select([srv, *conns], [], [], 0.1)
                    for s in readable:
                        if s is srv:
                            conns.append(srv.accept()[0])
                        else:
                            data = s.recv(65536)
                            total += len(data)
                            if not data:
                                conns.remove(s)
            os.write(count_w, str(total).encode())
            os._exit(0)
        except BaseException:
            os._exit(3)
    os.close(ready_w)
    os.close(count_w)
    received: list[int] = []

    def stop() -> int:
        if not received:
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGTERM)
            os.waitpid(pid, 0)
            received.append(int(os.read(count_r, 64) or b"-1"))
        return received[0]

    try:
        assert os.read(ready_r, 1) == b"1", "nobody's listener did not start"
        yield stop
    finally:
        stop()
        os.close(ready_r)
        os.close(count_r)


@as_root
def test_a_port_another_user_listens_on_is_refused_before_the_run_streams_to_it(tmp_path):
    port = free_port()
    run_dir = tmp_path / "run"
    with nobody_listening(port) as stop:
        done = subprocess.run([sys.executable, "-m", "formation_swarm", "run", str(SCENARIOS / "paper-fig4.toml"),
                               "--out", str(run_dir), "--serve", str(port)], cwd=ROOT, capture_output=True,
                              text=True, timeout=120)
        received = stop()
    assert done.returncode == 2, done.stderr
    assert done.stderr.strip().splitlines() == [
        f"error: cannot serve the live view on port {port}: the port is taken (another process listens there); "
        f"choose another with --serve PORT"]
    assert received == 0
    assert not (run_dir / "world.log").exists() and not list(run_dir.glob("agent-*.log"))


@as_root
def test_a_proxy_that_is_not_the_listener_is_refused_even_if_the_port_answers(tmp_path, monkeypatch):
    """Nobody takes the port after the launcher looked (a race, made certain here by
    hiding the first look): the port answers, but not from the proxy's pid."""
    looks = []
    real = live.listening_inodes
    monkeypatch.setattr(live, "listening_inodes", lambda port: real(port) if looks.append(port) or len(looks) > 1
                        else set())
    port = free_port()
    with nobody_listening(port, bind="127.0.0.1") as stop:
        view = LiveView(serve=port)
        with pytest.raises(UserError, match=rf"cannot serve the live view on port {port}: "):
            view.start(tmp_path, io.StringIO())
        assert view.proxy.poll() is not None  # stopped, by its pid
        assert stop() == 0


def test_serve_listens_on_loopback_only_and_off_loopback_needs_serve_open(tmp_path):
    with pytest.raises(UserError, match=r"--serve 0.0.0.0: off loopback the live stream is open to anyone who "
                                        r"reaches the port .* add --serve-open"):
        LiveView(serve=0, bind="0.0.0.0").start(tmp_path, io.StringIO())
    assert not (tmp_path / live.LOG_FILE).exists()  # refused before any proxy started
    view = LiveView(serve=free_port())
    printed = io.StringIO()
    try:
        view.start(tmp_path, printed)
        inodes = live.socket_inodes(view.proxy.pid)
        bound = set()
        for line in open("/proc/net/tcp").read().splitlines()[1:]:
            f = line.split()
            if f[3] == "0A" and int(f[9]) in inodes:
                bound.add(f[1].split(":")[0])
        assert bound == {"0100007F"}, bound  # 127.0.0.1, both the gRPC proxy and the web viewer
        assert not any(int(f.split()[9]) in inodes for f in open("/proc/net/tcp6").read().splitlines()[1:]
                       if f.split()[3] == "0A")
    finally:
        view.stop()
    assert "rerun+http://127.0.0.1:" in printed.getvalue() and "this machine only" in printed.getvalue()
    assert not listening_inodes(view.serve)
