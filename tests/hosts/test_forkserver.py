"""The fork server's children are what `python -P -m MODULE ARGS` would be, and the
launcher sees their pid, exit code and death signal as with `subprocess.Popen`."""

import os
import shutil
import signal
import subprocess
import time
from pathlib import Path

import pytest

from formation_swarm.hosts.forkserver import ForkServer
from tests.conftest import pid_alive


@pytest.fixture(scope="module")
def server():
    s = ForkServer()
    yield s
    for proc in s.children.values():
        proc.kill()
    s.close()


def _stat(pid: int, field: str) -> str:
    return next(ln for ln in Path(f"/proc/{pid}/status").read_text().splitlines() if ln.startswith(field)).split()[1]


def test_a_child_is_the_servers_in_its_own_session_and_dies_by_the_signal_sent(server, tmp_path):
    # bus.lifecycle execs a program with the parent-death signal set: a child that waits.
    proc = server.start("formation_swarm.bus.lifecycle", [str(server.pid), shutil.which("sleep"), "60"], tmp_path / "sleep.log")
    try:
        assert int(_stat(proc.pid, "PPid:")) == server.pid != os.getpid()
        deadline = time.monotonic() + 10  # the server answers with the pid before the child's setsid
        while os.getsid(proc.pid) != proc.pid and time.monotonic() < deadline:
            time.sleep(0.01)
        assert os.getsid(proc.pid) == proc.pid  # its own session: a Ctrl-C on the terminal does not reach it
        with pytest.raises(subprocess.TimeoutExpired):
            proc.wait(timeout=0.2)
        assert proc.poll() is None
        proc.kill()
        assert proc.wait(timeout=10) == -signal.SIGKILL
    finally:
        proc.kill()
    assert not pid_alive(proc.pid)


def test_a_child_writes_its_log_runs_in_its_folder_and_reports_its_exit_code(server, tmp_path):
    bad = server.start("formation_swarm.agents", ["--scenario", str(tmp_path / "missing.toml"), "--id", "1", "--run-id", "r",
                                  "--run-dir", str(tmp_path), "--connect", "tcp/127.0.0.1:1"], tmp_path / "agent.log")
    assert bad.wait(timeout=30) == 2
    assert "error: " in (tmp_path / "agent.log").read_text() and "missing.toml" in (tmp_path / "agent.log").read_text()
    folder = tmp_path / "here"
    folder.mkdir()
    pwd = server.start("formation_swarm.bus.lifecycle", [str(server.pid), shutil.which("pwd")], tmp_path / "pwd.log", cwd=folder)
    assert pwd.wait(timeout=30) == 0
    assert (tmp_path / "pwd.log").read_text().splitlines()[-1] == str(folder)


def test_a_log_that_cannot_be_opened_is_an_oserror_naming_it(server, tmp_path):
    with pytest.raises(OSError, match="cannot open .*nowhere"):
        server.start("formation_swarm.agents", [], tmp_path / "nowhere" / "agent.log")
