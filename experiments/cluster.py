"""`--cluster ADDRESS`: each run a task on a Dask distributed scheduler (the `dask` extra).

The cluster is part of the swarm's trust (docs/security.md): whoever reaches a Dask
scheduler runs code on its workers, so the sweep talks only to a `tls://` scheduler, with
mutual certificates from the swarm's own authority (`formation keys`: the sweep's bundle
by `--keys FILE`, and the scheduler's and each worker's as PEM files, `formation keys
pem`), through distributed's `Security(require_encryption=True)`. A plain `tcp://` one,
loopback included (every local user reaches a loopback port), is refused in one line
unless `--insecure`.

A worker runs the run with `formation run` on its own machine, in a temporary folder, and
sends back plain data: its exit code, times, host, output and the run folder's files as
bytes with their sizes and SHA-256. The sweep's client deserializes task results with
msgpack only (an object a worker returns in its stead is refused, never unpickled), and
checks every file (a plain name, its size and hash, and the run's scenario: the one the
sweep sent) before it lands under DIR/runs/<run>/ through the run's writer. Workers need
this project installed (the same version) and nothing else of the sweep's. Ctrl-C sets a
Dask `Event` that every task polls: each stops its `formation run` as Ctrl-C would, and
the sweep waits for them before it cancels the rest.
"""

from __future__ import annotations

import hashlib
import re
import shutil
import socket
import subprocess
import sys
import tempfile
import time
import uuid
from collections.abc import Callable
from pathlib import Path

from formation_swarm.bus.access import write_file
from formation_swarm.bus.processes import stop_processes
from formation_swarm.experiments.backends import STOP_GRACE, Sweep
from formation_swarm.experiments.spec import PlannedRun
from formation_swarm.rundir.folder import SCENARIO_FILE, UserError, own_folder
from formation_swarm.scenario import dumps, loads

POLL = 0.5  # s between a task's looks at the stop event
WORKER_WAIT = 60.0  # s the sweep waits for a first worker at the scheduler before it gives up (exit 1)
FILE_NAME = re.compile(r"[A-Za-z0-9_.][A-Za-z0-9_.-]{0,127}")  # a run folder's own files: one plain name each
MAX_RUN_BYTES = 4 << 30  # a run folder a worker sends back, at most
RESULT_FIELDS = {"exit_code": (int, type(None)), "started": (float, int), "ended": (float, int), "host": (str,),
                 "worker": (str,), "log": (bytes,), "files": (dict,)}


class ClusterError(RuntimeError):
    """The cluster cannot run the sweep (no scheduler, no worker): one line, exit 1."""


class ResultError(ValueError):
    """What a worker sent back is not a run folder of the run it was given."""


def check_address(address: str, keys: Path | None, insecure: bool):
    """distributed's `Security` for `address` (None: a plain cluster, with `insecure`) and
    the warning to print once (or None). ValueError, in one line, for a plain address
    without `insecure`, or a tls:// one without `keys`; OSError for a bundle not readable."""
    scheme = address.split("://", 1)[0] if "://" in address else "tcp"
    if scheme != "tls":
        if not insecure:
            raise ValueError(f"--cluster {address}: a {scheme}:// scheduler runs the code of anyone who reaches it "
                             f"(loopback too: every local user does) and carries the results unencrypted; use "
                             f"tls:// with --keys FILE (docs/experiments.md), or pass --insecure")
        return None, (f"warning: --cluster {address}: plain {scheme}:// (--insecure): whoever reaches the scheduler "
                      f"runs code on its workers and can forge this sweep's runs\n")
    if keys is None:
        raise ValueError(f"--cluster {address}: a tls:// scheduler needs this machine's key bundle: --keys FILE "
                         f"(formation keys)")
    from formation_swarm.bus.tls import read_bundle

    bundle = read_bundle(keys)
    try:
        from distributed import Security
    except ImportError:
        raise SystemExit("error: --cluster needs Dask's distributed: pip install 'formation-swarm[dask]'") from None
    return Security(tls_ca_file=bundle.ca, tls_client_cert=bundle.cert, tls_client_key=bundle.key,
                    require_encryption=True), None


def run_task(name: str, text: str, stop_event: str) -> dict:
    """On a worker: run one expanded scenario; its exit code, times, host, output and the
    run folder's files (name -> bytes), all plain data."""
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
        files = {p.name: p.read_bytes() for p in sorted(run_dir.iterdir()) if p.is_file() and not p.is_symlink()} \
            if run_dir.is_dir() else {}
        return {"exit_code": proc.returncode, "started": started, "ended": ended, "host": socket.gethostname(),
                "worker": get_worker().address, "log": log_path.read_bytes(), "files": files,
                "sizes": {n: len(b) for n, b in files.items()},
                "sha256": {n: hashlib.sha256(b).hexdigest() for n, b in files.items()}}
    finally:
        shutil.rmtree(work, ignore_errors=True)


def check_result(res: object, run: PlannedRun) -> dict:
    """A task's result, if it is a run folder of `run` as plain data (ResultError naming
    what is not): the fields of `run_task` and their types, each file a plain name (no
    folder, no "..") whose size and SHA-256 are the ones sent with it, at most
    MAX_RUN_BYTES in all, and the run's scenario.toml the one the sweep gave the run."""
    if not isinstance(res, dict):
        raise ResultError(f"not a dict but {type(res).__name__}")
    for key, types in RESULT_FIELDS.items():
        if not isinstance(res.get(key), types) or isinstance(res.get(key), bool):
            raise ResultError(f"{key}: expected {' or '.join(t.__name__ for t in types)}")
    files, sizes, hashes = res["files"], res.get("sizes"), res.get("sha256")
    if not isinstance(sizes, dict) or not isinstance(hashes, dict) or set(sizes) != set(files) \
            or set(hashes) != set(files):
        raise ResultError("sizes and sha256: expected one of each per file")
    total = 0
    for name, data in files.items():
        if not isinstance(name, str) or not FILE_NAME.fullmatch(name) or name in (".", ".."):
            raise ResultError(f"file name {name!r}: expected one plain name in the run folder")
        if not isinstance(data, bytes) or sizes[name] != len(data):
            raise ResultError(f"{name}: not the size sent with it")
        if hashes[name] != hashlib.sha256(data).hexdigest():
            raise ResultError(f"{name}: not the SHA-256 sent with it")
        total += len(data)
    if total > MAX_RUN_BYTES:
        raise ResultError(f"{total} bytes: more than a run folder's {MAX_RUN_BYTES}")
    if files:
        got = files.get(SCENARIO_FILE)
        if got is None or _resolved(got.decode(errors="replace")) != _resolved(dumps(loads(run.text, run.name))):
            raise ResultError(f"{SCENARIO_FILE}: not the scenario the sweep gave the run")
    return res


def _resolved(text: str) -> str:
    """The SHA-256 of a run folder's scenario.toml without its comments (the first names
    the file it was resolved from: the worker's temporary one)."""
    return hashlib.sha256("\n".join(line for line in text.splitlines() if not line.startswith("#")).encode()).hexdigest()


def land(res: dict, run_dir: Path) -> None:
    """A checked result's files into `run_dir` (a folder of the sweep's own, made anew)."""
    if run_dir.exists():
        shutil.rmtree(run_dir)
    if not res["files"]:
        return
    try:
        own_folder(run_dir, what=f"runs/{run_dir.name}/", top=run_dir.parent)
    except UserError as exc:
        raise OSError(str(exc)) from None
    for name, data in res["files"].items():
        write_file(run_dir / name, data)


class ClusterBackend:
    """Each run a task on the Dask scheduler at `address` (`security`: check_address's)."""

    def __init__(self, address: str, security=None):
        self.address, self.security = address, security

    def run(self, sw: Sweep, todo: list[PlannedRun], on_end: Callable[[PlannedRun], None]) -> None:
        _run_cluster(sw, todo, self.address, self.security, on_end)


def _connect(address: str, security, stream=None):
    """A client of the scheduler at `address` that deserializes results with msgpack only,
    once a worker is there (ClusterError after WORKER_WAIT s, or if the scheduler does not
    answer or refuses this machine's certificate)."""
    try:
        from distributed import Client
    except ImportError:
        raise SystemExit("error: --cluster needs Dask's distributed: pip install 'formation-swarm[dask]'") from None
    try:
        client = Client(address, timeout="30s", security=security, deserializers=["msgpack"])
    except (OSError, TimeoutError) as exc:
        raise ClusterError(f"--cluster {address}: the scheduler did not answer or refused this machine: "
                           f"{str(exc).splitlines()[0][:300]}") from None
    try:
        if not client.scheduler_info().get("workers"):
            stream = stream or sys.stderr
            stream.write(f"[sweep] waiting for workers at {address} (up to {WORKER_WAIT:g} s)\n")
            stream.flush()
            client.wait_for_workers(1, timeout=WORKER_WAIT)
    except (OSError, TimeoutError):
        client.close()
        raise ClusterError(f"--cluster {address}: no worker joined the scheduler within {WORKER_WAIT:g} s") from None
    except BaseException:
        client.close()
        raise
    return client


def _run_cluster(sw: Sweep, todo: list[PlannedRun], address: str, security,
                 on_end: Callable[[PlannedRun], None]) -> None:
    from distributed import Event, as_completed, wait

    client = _connect(address, security)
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
            if fut.status == "error":  # the task failed on its worker: a failed row
                sw.end(r, exit_code=None, failure=f"task failed on the cluster: {fut.exception()!r}")
                on_end(r)
                continue
            try:
                res = check_result(fut.result(), r)
            except (TypeError, ResultError) as exc:  # TypeError: not msgpack (an object, pickled)
                sw.end(r, exit_code=None, failure=f"the worker's result was refused: {str(exc)[:300]}")
            except Exception as exc:  # e.g. cancelled: its worker died
                sw.end(r, exit_code=None, failure=f"task failed on the cluster: {exc!r}")
            else:
                land(res, sw.run_dir(r))
                write_file(sw.log_file(r), res["log"])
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
