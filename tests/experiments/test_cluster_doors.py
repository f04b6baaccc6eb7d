"""The Dask cluster is part of the swarm's trust (issue 37, attack 1), on loopback: a
plain tcp:// cluster is refused before anything is sent; a TLS scheduler of the swarm's
authority refuses a client with no certificate (or one of another authority), which
therefore cannot run code on it; a scheduler with no worker ends the sweep with exit 1;
a worker's result that is not plain data is refused, never unpickled, and a file name
that climbs out of the run folder is refused too."""

from __future__ import annotations

import os
import socket
import ssl
import subprocess
import sys
import time
from pathlib import Path

import pytest

from formation_swarm.bus.processes import free_port
from formation_swarm.experiments import cli, cluster
from formation_swarm.experiments.results import read_csv
from tests.conftest import ROOT, SCENARIOS, variant
from tests.experiments.daskkeys import ENCRYPTED, dask_exe, make_keys, tls_args

NOBODY = 65534
distributed = pytest.importorskip("distributed", reason="the dask extra (pip install -e '.[dask]') is not installed")
SPEC = '[sweep]\nscenario = "fig4.toml"\nrepeats = 1\n\n[[axis]]\nfield = "control.d"\nvalues = [0.45, 0.5]\n'


@pytest.fixture
def spec(tmp_path):
    variant(SCENARIOS / "paper-fig4.toml", tmp_path / "fig4.toml", duration="0.2")
    (tmp_path / "spec.toml").write_text(SPEC)
    return tmp_path / "spec.toml"


def _sweep(*args) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "formation_swarm", "sweep", *map(str, args)], cwd=ROOT,
                          capture_output=True, text=True, timeout=180)


class Dask:
    """`dask scheduler` (TLS, on 127.0.0.1) and the workers the test adds, each stopped by pid."""

    def __init__(self, folder: Path):
        self.folder, self.procs, self.logs = folder, [], []
        self.keys = make_keys(folder / "keys", "sched", "w1")
        self.port = free_port()
        self.address = f"tls://127.0.0.1:{self.port}"
        self.start("scheduler", ["--host", "127.0.0.1", "--port", str(self.port), "--no-dashboard",
                                 *tls_args(self.keys["sched"])])
        deadline = time.monotonic() + 60
        while not self._listening():
            assert time.monotonic() < deadline and self.procs[0].poll() is None, self.log("scheduler")
            time.sleep(0.1)

    def _listening(self) -> bool:
        with socket.socket() as s:
            return s.connect_ex(("127.0.0.1", self.port)) == 0

    def start(self, name: str, args: list[str], env: dict | None = None) -> None:
        log = open(self.folder / f"{name}.log", "wb")
        self.logs.append(log)
        self.procs.append(subprocess.Popen([dask_exe(), name.split("-")[0], *args], stdout=log,
                                           stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, cwd=self.folder,
                                           env={**os.environ, **ENCRYPTED, **(env or {})}))

    def log(self, name: str) -> str:
        return (self.folder / f"{name}.log").read_text(errors="replace")[-2000:]

    def close(self) -> None:
        for p in self.procs:
            if p.poll() is None:
                p.terminate()
        for p in self.procs:
            try:
                p.wait(15)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
        for log in self.logs:
            log.close()


@pytest.fixture
def dask(tmp_path):
    d = Dask(tmp_path)
    try:
        yield d
    finally:
        d.close()


def _as_nobody_without_a_certificate(port: int, ca: str) -> str:
    """What a TLS client with the authority's certificate (public) but no certificate of
    its own gets from the scheduler at `port`, tried as nobody in a forked child:
    "refused" (TLS's "certificate required" alert) or "heard" (the link was up: whatever
    the scheduler then made of the bytes)."""
    pid = os.fork()
    if pid == 0:
        code = 2
        try:
            if os.getuid() == 0:
                os.setgid(NOBODY)
                os.setuid(NOBODY)
            ctx = ssl.create_default_context(cadata=ca)
            ctx.check_hostname = False
            with socket.create_connection(("127.0.0.1", port), timeout=10) as raw, ctx.wrap_socket(raw) as tls:
                tls.sendall(b"x" * 16)
                tls.recv(1)  # TLS 1.3: the scheduler's refusal arrives at the first read
                code = 0
        except ssl.SSLError as exc:
            code = 1 if "certificate required" in str(exc).lower().replace("_", " ") else 4
        except BaseException:
            code = 3
        os._exit(code)
    _, status = os.waitpid(pid, 0)
    code = os.waitstatus_to_exitcode(status)
    assert code in (0, 1), code
    return "heard" if code == 0 else "refused"


def test_a_plain_cluster_is_refused_before_anything_is_sent(spec, tmp_path):
    with socket.socket() as listener:  # what stands at the address: it must never be reached
        listener.bind(("127.0.0.1", 0))
        listener.listen(4)
        listener.setblocking(False)
        address = f"tcp://127.0.0.1:{listener.getsockname()[1]}"
        done = _sweep(spec, "--cluster", address, "--out", tmp_path / "out")
        assert done.returncode == 2, done.stderr
        assert done.stderr.strip().splitlines() == [
            f"error: --cluster {address}: a tcp:// scheduler runs the code of anyone who reaches it (loopback too: "
            f"every local user does) and carries the results unencrypted; use tls:// with --keys FILE "
            f"(docs/experiments.md), or pass --insecure"]
        with pytest.raises(BlockingIOError):
            listener.accept()
    assert not (tmp_path / "out").exists()
    done = _sweep(spec, "--cluster", "tls://127.0.0.1:1", "--out", tmp_path / "out")
    assert done.returncode == 2 and "a tls:// scheduler needs this machine's key bundle: --keys FILE" in done.stderr


def test_a_client_without_the_swarms_certificate_is_refused_and_a_sweep_without_workers_ends(dask, spec, tmp_path,
                                                                                          monkeypatch, capsys):
    from distributed import Client

    # Another user of the machine (nobody, in a forked child) with no certificate: the
    # scheduler ends the handshake (its context requires one), so it never hears a message.
    assert _as_nobody_without_a_certificate(dask.port, (dask.keys["sched"] / "ca.pem").read_text()) == "refused"
    # Plain TCP to the TLS scheduler, and a certificate of another authority: no client.
    other = make_keys(tmp_path / "other", "x")["sweep"]
    for address, security in ((f"tcp://127.0.0.1:{dask.port}", None),
                              (dask.address, cluster.check_address(dask.address, other, False)[0])):
        with pytest.raises((OSError, TimeoutError)):
            Client(address, security=security, timeout=3)
    # The swarm's own bundle is let in (what makes the refusals above mean something).
    with Client(dask.address, security=cluster.check_address(dask.address, dask.keys["sweep"], False)[0],
                timeout=10) as c:
        assert c.run_on_scheduler(os.getpid) == dask.procs[0].pid
    # No worker: the sweep says it waits, and gives up after its bound, exit 1.
    monkeypatch.setattr(cluster, "WORKER_WAIT", 1.0)
    code = cli.main([str(spec), "--cluster", dask.address, "--keys", str(dask.keys["sweep"]),
                     "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert code == 1, err
    assert f"[sweep] waiting for workers at {dask.address} (up to 1 s)" in err
    assert err.strip().splitlines()[-1] == f"error: --cluster {dask.address}: no worker joined the scheduler within 1 s"


def test_a_worker_result_that_is_not_plain_data_is_refused_by_the_sweep(dask, spec, tmp_path):
    marker = tmp_path / "unpickled"
    dask.start("worker-w1", [dask.address, "--host", "127.0.0.1", "--nthreads", "1", "--no-nanny", "--no-dashboard",
                             "--preload", str(Path(__file__).with_name("evil_worker.py")),
                             "--local-directory", str(tmp_path / "w1"), *tls_args(dask.keys["w1"])],
               env={"EVIL_MARKER": str(marker)})
    out = tmp_path / "out"
    done = _sweep(spec, "--cluster", dask.address, "--keys", dask.keys["sweep"], "--out", out)
    assert done.returncode == 0, done.stderr[-3000:] + dask.log("worker-w1")
    failures = {r["run"]: r["failure"] for r in read_csv(out / "results.csv")}
    assert failures["p000-r00"].startswith("the worker's result was refused: Data serialized with "), failures
    assert failures["p001-r00"] == ("the worker's result was refused: file name '../escape': expected one plain "
                                    "name in the run folder"), failures
    assert not marker.exists()  # the object's command never ran: nothing unpickled it
    assert not (out / "escape").exists() and not (out / "runs" / "escape").exists()
    assert not any((out / "runs").iterdir())
