"""`formation fault`, `stop` and `status` wait on the bus's answers, not on sleeps: the
subscriber of their request (a publisher's matching status), the world's notice, the
launcher's token going and then its process (a pidfd), the world's next progress.

A router, a launcher token and a stand-in for the world live in this test process (or in
one child for `stop`, stopped by pid); endpoints are explicit TCP ports, multicast off.
"""

from __future__ import annotations

import io
import json
import os
import select
import socket
import subprocess
import sys
import threading
import time

import pytest
import zenoh

from formation_swarm.bus import access, keys, wire
from formation_swarm.bus.session import client_config, free_tcp_endpoint, router_config
from formation_swarm.cli import running
from formation_swarm.cli.inject import inject
from formation_swarm.rundir.folder import process_start
from formation_swarm.scenario import parse_fault
from formation_swarm.security.runaccess import OPEN_FILE
from tests.conftest import ROOT, SCENARIOS

RUN_ID = "0123abcd"


def _run_folder(path, endpoint: str, pid: int | None = None):
    """A running run's folder with launcher `pid` (default this process) whose router
    admits anyone (no credentials to read)."""
    pid = pid or os.getpid()
    path.mkdir()
    (path / "run.json").write_text(json.dumps({
        "program": "formation-swarm", "run_id": RUN_ID, "router": [endpoint],
        "scenario_path": str(SCENARIOS / "paper-fig4.toml"), "launcher_pid": pid,
        "launcher_host": socket.gethostname(), "launcher_start": process_start(pid), "processes": {}, "files": []}))
    access.credentials_dir(path).mkdir(mode=0o700)
    access.write_private(access.credentials_dir(path) / OPEN_FILE, "no credentials\n")
    return path


@pytest.fixture
def router():
    """A router with the launcher's token, in this process: (endpoint, its session)."""
    endpoint = free_tcp_endpoint()
    with zenoh.open(router_config([endpoint])) as session:
        token = session.liveliness().declare_token(keys.alive_launcher(RUN_ID))
        yield endpoint, session
        token.undeclare()


class _World:
    """The world's part of a fault: a client that subscribes to requests `late` s after it
    starts (as a world still starting) and answers each at once, in the callback, with the
    notice that it was added."""

    def __init__(self, endpoint: str, late: float):
        self.session = zenoh.open(client_config([endpoint]))
        self.notices = self.session.declare_publisher(keys.faults(RUN_ID))
        self.sub = None
        self.index = 0
        self.timer = threading.Timer(late, self._subscribe)
        self.timer.start()

    def _subscribe(self) -> None:
        self.sub = self.session.declare_subscriber(keys.control_fault(RUN_ID), self._on_request)

    def _on_request(self, sample: zenoh.Sample) -> None:
        req = wire.decode(sample.payload.to_bytes(), wire.FaultRequest, 2, "formation-fault")
        self.notices.put(wire.encode(wire.FaultNotice("world", self.index + 1, 0.0, self.index, "added", 7, req.fault)))
        self.index += 1

    def close(self) -> None:
        self.timer.cancel()
        self.timer.join()
        self.session.close()


def test_a_fault_waits_for_the_worlds_subscriber_and_gets_its_immediate_answer(tmp_path, router):
    endpoint, _ = router
    run_dir = _run_folder(tmp_path / "run", endpoint)
    world = _World(endpoint, late=0.5)  # a request put at once would reach nobody
    try:
        out = io.StringIO()
        assert inject(run_dir, {"kind": "kill", "agent": 2, "at": 0.0}, timeout=10.0, stream=out) == 0
        fault = parse_fault({"kind": "kill", "agent": 2, "at": 0.0}, "fault")
        assert out.getvalue() == f"fault #0 added at step 7: {json.dumps(fault.as_table())}\n"
        # The answer comes in the world's callback, as soon as the request does: the
        # subscription of each new `formation fault` is at the router before its request.
        for n in range(1, 11):
            out = io.StringIO()
            t0 = time.monotonic()
            assert inject(run_dir, {"kind": "kill", "agent": 2, "at": 0.0}, timeout=5.0, stream=out) == 0
            assert out.getvalue().startswith(f"fault #{n} added at step 7: "), out.getvalue()
            assert time.monotonic() - t0 < 2.0
    finally:
        world.close()


def test_a_fault_nobody_takes_fails_in_one_line_within_its_timeout(tmp_path, router, capsys):
    endpoint, _ = router
    run_dir = _run_folder(tmp_path / "run", endpoint)
    t0 = time.monotonic()
    assert inject(run_dir, {"kind": "kill", "agent": 2, "at": 0.0}, timeout=1.0) == 1
    assert time.monotonic() - t0 < 4.0
    assert capsys.readouterr().err == (f"error: {run_dir}: the world did not accept the fault within 1 s "
                                       f"(is the run still going?)\n")


def test_status_waits_for_the_worlds_next_progress(tmp_path, router):
    endpoint, session = router
    run_dir = _run_folder(tmp_path / "run", endpoint)
    info = running.read_run(run_dir)
    with zenoh.open(client_config([endpoint])) as world:
        pub = world.declare_publisher(keys.progress(RUN_ID))
        timer = threading.Timer(0.3, lambda: pub.put(wire.encode(wire.Progress("world", 1, 0.5, 40, 400, 80.0))))
        with running.join(info) as s:
            timer.start()
            t0 = time.monotonic()
            got = running._next_progress(s, info, 5.0)
            waited = time.monotonic() - t0
            timer.join()
            assert running._next_progress(s, info, 0.2) is None  # none comes: None after the wait
    assert (got.step, got.steps) == (40, 400)
    assert waited < 3.0  # woken by the message, not at the end of the wait


# A launcher's part of `formation stop`: its router and token first, its subscriber to stop
# requests LATE s later; on a request its token goes, and its process ends EXIT s later.
_LAUNCHER = """
import sys, threading, time, zenoh
from formation_swarm.bus import keys
from formation_swarm.bus.session import router_config
endpoint, run, late, exit_after = sys.argv[1], sys.argv[2], float(sys.argv[3]), float(sys.argv[4])
stopped = threading.Event()
with zenoh.open(router_config([endpoint])) as s:
    token = s.liveliness().declare_token(keys.alive_launcher(run))
    print("ready", flush=True)
    time.sleep(late)
    sub = s.declare_subscriber(keys.control_stop(run), lambda sample: stopped.set())
    if stopped.wait(30):
        token.undeclare()
        time.sleep(exit_after)
"""


def test_stop_waits_for_the_launchers_subscriber_its_token_and_its_exit(tmp_path):
    endpoint = free_tcp_endpoint()
    proc = subprocess.Popen([sys.executable, "-c", _LAUNCHER, endpoint, RUN_ID, "0.5", "0.5"], cwd=ROOT,
                            stdout=subprocess.PIPE, text=True)
    try:
        ready, _, _ = select.select([proc.stdout], [], [], 60)
        assert ready and proc.stdout.readline() == "ready\n"
        run_dir = _run_folder(tmp_path / "run", endpoint, proc.pid)
        out = io.StringIO()
        assert running.stop(run_dir, timeout=20.0, stream=out) == 0
        assert proc.poll() is not None  # it has exited when stop says so (a zombie until reaped here)
        assert out.getvalue() == f"{run_dir}: stopped\n"
        assert proc.wait(timeout=5) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.wait(timeout=10)
        proc.stdout.close()
