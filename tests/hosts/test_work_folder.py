"""The host daemon's folder is its user's alone (issue 37, attack 3): a `--work` or a
`secrets/` that another user (nobody) made first is refused in one line, exit 2, before
the daemon starts; the default is a per-user folder, not a name in the shared temp dir;
a private file planted beforehand is replaced, never written into."""

from __future__ import annotations

import os
import shutil
import signal
import stat
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest

from formation_swarm.bus.access import write_private
from formation_swarm.bus.processes import free_port
from tests.conftest import ROOT

NOBODY = 65534
as_root = pytest.mark.skipif(os.getuid() != 0, reason="needs root, to act as another user (nobody)")


def _host(name: str, *extra: str, env: dict | None = None, log=None) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "formation_swarm", "host", "--name", name, "--connect",
                             f"tcp/127.0.0.1:{free_port()}", *extra], cwd=ROOT, env=env, stdin=subprocess.DEVNULL,
                            stdout=subprocess.PIPE if log is None else log, stderr=subprocess.STDOUT,
                            text=log is None)


def _refused(name: str, work) -> str:
    """What `formation host --work WORK` said, having exited by itself (else it is stopped
    by pid and the test fails)."""
    p = _host(name, "--work", str(work))
    try:
        out, _ = p.communicate(timeout=60)
    except subprocess.TimeoutExpired:
        p.kill()
        p.wait()
        pytest.fail(f"formation host --work {work} started (another user's folder)")
    assert p.returncode == 2, out
    return out


@pytest.fixture
def short():
    """A folder of a short path (a unix socket's path has at most 107 bytes), removed after."""
    path = Path(tempfile.mkdtemp(prefix="fh", dir="/tmp"))
    yield path
    shutil.rmtree(path, ignore_errors=True)


def _nobodys(path, mode=0o777):
    path.mkdir(exist_ok=True)
    os.chown(path, NOBODY, NOBODY)
    os.chmod(path, mode)


@as_root
def test_a_work_folder_or_secrets_another_user_made_first_is_refused(short):
    tmp_path = short
    work = tmp_path / "formation-host-a"
    _nobodys(work)
    _nobodys(work / "secrets")
    planted = work / "secrets" / "relay-users.txt"
    planted.write_text("")
    os.chown(planted, NOBODY, NOBODY)
    out = _refused("a", work)
    assert out.strip().splitlines() == [f"error: --work {work}: the folder is owned by uid {NOBODY}, not by you "
                                        f"(uid 0); choose a folder of your own"]
    # The folder is root's now, its secrets/ still nobody's (0700 too): refused all the same.
    os.chown(work, 0, 0)
    os.chmod(work, 0o700)
    os.chmod(work / "secrets", 0o700)
    assert f"--work {work}: its secrets/ is owned by uid {NOBODY}" in _refused("a", work)
    assert planted.read_text() == ""
    # A secrets/ that is a symlink to a folder of nobody's.
    os.rename(work / "secrets", tmp_path / "elsewhere")
    (work / "secrets").symlink_to(tmp_path / "elsewhere")
    assert f"--work {work}: its secrets/ is a symlink" in _refused("a", work)


def test_the_default_work_folder_is_the_users_own_and_0700(short):
    tmp_path = short
    runtime = tmp_path / "run"
    runtime.mkdir(mode=0o700)
    name = f"t{os.getpid()}"
    old = tempfile.gettempdir() + f"/formation-host-{name}"
    log_path = tmp_path / "host.log"
    with open(log_path, "wb") as log:
        p = _host(name, env={**os.environ, "XDG_RUNTIME_DIR": str(runtime)}, log=log)
    try:
        deadline = time.monotonic() + 60
        while "ready" not in log_path.read_text() and p.poll() is None and time.monotonic() < deadline:
            time.sleep(0.1)
        assert "ready" in log_path.read_text(), log_path.read_text()
    finally:
        p.send_signal(signal.SIGTERM)
        try:
            p.wait(30)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()
    work = runtime / "formation-swarm" / f"host-{name}"
    assert f"files under {work}" in log_path.read_text()
    assert {stat.S_IMODE(f.stat().st_mode) for f in (work, work / "secrets", work.parent)} == {0o700}
    assert not os.path.exists(old)


@as_root
def test_a_private_file_planted_beforehand_is_replaced_not_written_into(tmp_path):
    path = tmp_path / "relay-users.txt"
    path.write_text("")
    os.chown(path, NOBODY, NOBODY)
    os.chmod(path, 0o666)
    with open(path) as theirs:  # what nobody would read from later, through its own descriptor
        write_private(path, "relay:secret\n")
        assert theirs.read() == ""
    st = path.stat()
    assert (st.st_uid, stat.S_IMODE(st.st_mode)) == (0, 0o600)
    assert path.read_text() == "relay:secret\n"
