"""`formation sweep --cluster`: a Dask scheduler and two workers, each in a network
namespace the test makes (tests/netns.py), linked only by their veth pairs, over mutual
TLS with certificates of the swarm's own authority (formation keys); the sweep in the
scheduler's namespace. Its results equal the local sweep's (timing aside)."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from formation_swarm.experiments.results import TIMING_COLUMNS, read_csv
from formation_swarm.recording.read import read_trajectories
from tests.experiments.daskkeys import ENCRYPTED, dask_exe, make_keys, tls_args
from tests.netns import Net, can_make_namespaces, wait_until

pytestmark = pytest.mark.skipif(can_make_namespaces() is not None, reason=str(can_make_namespaces()))
distributed = pytest.importorskip("distributed", reason="the dask extra (pip install -e '.[dask]') is not installed")

PORT = 8786
HOSTS = ["a", "b"]




@pytest.fixture
def cluster(tmp_path):
    """A scheduler in the launcher's namespace, a worker (one thread) in each host's."""
    net = Net(HOSTS, tag="d")
    procs: list[subprocess.Popen] = []
    logs = []
    keys = make_keys(tmp_path / "keys", "sched", *HOSTS)
    try:
        def start(ns: str, args: list[str], name: str) -> None:
            log = open(tmp_path / f"{name}.log", "wb")
            logs.append(log)
            procs.append(subprocess.Popen([*net.exec_prefix(ns), "env", *(f"{k}={v}" for k, v in ENCRYPTED.items()),
                                           dask_exe(), *args], stdout=log, stderr=subprocess.STDOUT,
                                          stdin=subprocess.DEVNULL, cwd=tmp_path))

        start(net.launcher_ns, ["scheduler", "--host", "0.0.0.0", "--port", str(PORT), "--no-dashboard",
                                *tls_args(keys["sched"])], "scheduler")
        for h in HOSTS:
            start(net.ns[h], ["worker", f"tls://10.77.{net.subnet[h]}.1:{PORT}", "--nthreads", "1", "--no-nanny",
                              "--no-dashboard", "--host", f"10.77.{net.subnet[h]}.2", *tls_args(keys[h]),
                              "--local-directory", str(tmp_path / f"worker-{h}")], f"worker-{h}")
        address = f"tls://10.77.1.1:{PORT}"

        def workers() -> int:
            code = (f"from distributed import Client; from formation_swarm.experiments.cluster import check_address; "
                    f"c = Client({address!r}, timeout=5, "
                    f"security=check_address({address!r}, __import__('pathlib').Path({str(keys['sweep'])!r}), "
                    f"False)[0]); print(len(c.scheduler_info()['workers'])); c.close()")
            p = subprocess.run([*net.exec_prefix(net.launcher_ns), sys.executable, "-c", code],
                               capture_output=True, text=True, timeout=60)
            return int(p.stdout.strip() or 0) if p.returncode == 0 else 0

        wait_until(lambda: workers() == 2, 120, "two workers at the scheduler")
        net.address, net.keys = address, keys["sweep"]
        yield net
    finally:
        for p in procs:
            if p.poll() is None:
                p.terminate()
        for p in procs:
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
        for log in logs:
            log.close()
        net.close()  # and whatever is left in the namespaces, by pid


def test_a_cluster_sweep_equals_the_local_one(local_sweep, cluster, sweeping, tmp_path):
    out = tmp_path / "cluster"
    done = sweeping([local_sweep.spec, "--cluster", cluster.address, "--keys", cluster.keys], out,
                    prefix=cluster.exec_prefix(cluster.launcher_ns)).wait(600)
    assert done.returncode == 0, done.stderr[-3000:]
    strip = lambda rows: [{k: v for k, v in r.items() if k not in TIMING_COLUMNS} for r in rows]  # noqa: E731
    rows = read_csv(out / "results.csv")
    assert strip(rows) == strip(local_sweep.rows)
    assert read_csv(out / "points.csv") == read_csv(local_sweep.out / "points.csv")
    where = {r["where"] for r in json.loads((out / "sweep.json").read_text())["runs"].values()}
    assert {w.rsplit(":", 1)[0] for w in where} == {"tls://10.77.1.2", "tls://10.77.2.2"}, where  # both workers ran
    a = read_trajectories(out / "runs" / "p001-r01")
    b = read_trajectories(local_sweep.out / "runs" / "p001-r01")
    assert np.array_equal(a.s, b.s)
    assert (out / "report.png").stat().st_size > 20_000
