"""`--cluster ADDRESS`: each run a task on a Dask distributed scheduler (the `dask` extra).

A worker runs the run with `formation run` on its own machine, in a temporary folder, and
sends the run folder back as the bytes of a tar, which the sweep unpacks into
DIR/runs/<run>/. Workers need this project installed (the same version) and nothing else
of the sweep's. Ctrl-C sets a Dask `Event` that every task polls: each stops its
`formation run` as Ctrl-C would, and the sweep waits for them before it cancels the rest.
"""

from __future__ import annotations

import io
import shutil
import socket
import subprocess
import sys
import tarfile
import tempfile
import time
import uuid
from collections.abc import Callable
from pathlib import Path

from formation_swarm.bus.processes import stop_processes
from formation_swarm.experiments.backends import STOP_GRACE, Sweep
from formation_swarm.experiments.spec import PlannedRun

POLL = 0.5  # s between a task's looks at the stop event


def run_task(name: str, text: str, stop_event: str) -> dict:
    """On a worker: run one expanded scenario; its exit code, times, host, output and the
    run folder as a tar (members under `name/`)."""
    from distributed import Event, get_worker

    work = Path(tempfile.mkdtemp(prefix="formation-sweep-"))
    try:
        scenario = work / f"{name}.toml"
        scenario.write_text(text)
        run_dir = work / name
        log_path = work / "launcher.log"
        stop = Event(stop_event)
        started = time.time()
        with open(log_path, "wb") as log:
            proc = subprocess.Popen([sys.executable, "-P", "-m", "formation_swarm", "run", str(scenario), "--out",
                                     str(run_dir)], stdout=log, stderr=subprocess.STDOUT,
                                    stdin=subprocess.DEVNULL, start_new_session=True)
            try:
                while True:
                    try:
                        proc.wait(POLL)
                        break
                    except subprocess.TimeoutExpired:
                        if stop.is_set():
                            stop_processes([proc], STOP_GRACE)
                            break
            finally:
                if proc.poll() is None:
                    proc.kill()
                    proc.wait()
        ended = time.time()
        buf = io.BytesIO()
        with tarfile.open(fileobj=buf, mode="w") as tar:
            if run_dir.is_dir():
                tar.add(run_dir, arcname=name)
        return {"exit_code": proc.returncode, "started": started, "ended": ended, "host": socket.gethostname(),
                "worker": get_worker().address,
                "log": log_path.read_bytes(), "tar": buf.getvalue()}
    finally:
        shutil.rmtree(work, ignore_errors=True)


def unpack(tar_bytes: bytes, name: str, runs: Path) -> None:
    """The run folder `runs/name` from a task's tar; only regular files under `name/`."""
    dest = runs / name
    if dest.exists():
        shutil.rmtree(dest)
    with tarfile.open(fileobj=io.BytesIO(tar_bytes), mode="r") as tar:
        members = [m for m in tar.getmembers()
                   if (m.isfile() or m.isdir()) and (m.name == name or m.name.startswith(name + "/"))]
        tar.extractall(runs, members=members, filter="data")


class ClusterBackend:
    """Each run a task on the Dask scheduler at `address`."""

    def __init__(self, address: str):
        self.address = address

    def run(self, sw: Sweep, todo: list[PlannedRun], on_end: Callable[[PlannedRun], None]) -> None:
        _run_cluster(sw, todo, self.address, on_end)


def _run_cluster(sw: Sweep, todo: list[PlannedRun], address: str, on_end: Callable[[PlannedRun], None]) -> None:
    try:
        from distributed import Client, Event, as_completed, wait
    except ImportError:
        raise SystemExit("error: --cluster needs Dask's distributed: pip install 'formation-swarm[dask]'") from None
    client = Client(address, timeout="30s")
    stop_name = f"formation-sweep-stop-{uuid.uuid4().hex}"
    stop = Event(stop_name, client=client)
    futures = {}
    try:
        for r in todo:
            sw.begin(r, submitted=time.time())
            fut = client.submit(run_task, r.name, r.text, stop_name, key=f"formation-run-{r.name}-{uuid.uuid4().hex}",
                                pure=False, retries=0)
            futures[fut] = r
        sw.save()
        for fut in as_completed(futures):
            r = futures[fut]
            try:
                res = fut.result()
            except Exception as exc:  # the task failed on its worker: a failed row
                sw.end(r, exit_code=None, failure=f"task failed on the cluster: {exc!r}")
            else:
                unpack(res["tar"], r.name, sw.out / "runs")
                sw.log_file(r).write_bytes(res["log"])
                sw.end(r, started=res["started"], ended=res["ended"], exit_code=res["exit_code"],
                       where=res["worker"], host=res["host"])
            on_end(r)
    except BaseException:
        stop.set()
        running = [f for f in futures if not f.done()]
        wait(running, timeout=STOP_GRACE + 5)
        client.cancel(running)
        raise
    finally:
        client.close()
