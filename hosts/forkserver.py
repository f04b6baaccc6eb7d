"""How the launcher and the host daemon start the world and the agents: forked from a
preloaded fork server, so that numpy, zenoh, rerun and the project are imported once per
run, not once per process, and the children share those pages.

`ForkServer` (the parent's side) starts `python -P -m launcher.spawn FD PARENT`, which
imports `PRELOAD` and what rerun imports on first use (`recording.warm_up`), freezes the
heap for the garbage collector and then, on request over a private socket pair, forks. A
child starts as `python -P -m MODULE ARGS` would: its own session (setsid), its log file
as stdout and stderr, stdin from /dev/null, the working directory it was given, its
command line as ps shows it, `sys.argv` and `__main__` set by `runpy`, the interpreter's
normal exit. The server reports each child's pid and, when it reaps it, its exit status;
it also sends the parent's signals, so that a pid is never signalled after it was reaped
and possibly reused. `ForkedProc` stands for one child where the launcher expects a
`subprocess.Popen`: pid, returncode, poll, wait, send_signal, terminate, kill.

The server opens no session, stream or thread of its own before a fork (numpy's OpenBLAS
is held to one thread; rerun's allocator and runtime threads stay behind in the server:
a forked child starts its own). Its children are not the parent's: they get
`--launcher-pid` of the server (`ForkServer.pid`), which gets SIGTERM when its own parent
dies (bus.lifecycle), exits, and so passes a SIGTERM on to each child. Starting a process
by hand (`python -m formation_swarm.agents …`) does not involve the server at all.
"""

from __future__ import annotations

import gc
import importlib
import json
import os
import queue
import runpy
import select
import signal
import socket
import subprocess
import sys
import threading
from dataclasses import dataclass
from pathlib import Path

import setproctitle

from formation_swarm.bus.access import open_file
from formation_swarm.bus.lifecycle import die_with_launcher
from formation_swarm.bus.session import client_env  # the children open zenoh clients
from formation_swarm.rundir.folder import RUN_UMASK
from formation_swarm.scenario import registry as laws

# What the children import (not their __main__ modules: runpy runs those afresh, and warns
# about one already imported).
PRELOAD = ("numpy", "zenoh", "rerun", "msgpack", "argparse", "logging", "formation_swarm.bus.lifecycle", "formation_swarm.bus.session",
           "formation_swarm.scenario.modes", "formation_swarm.agents.node", "formation_swarm.world.node")
READY_TIMEOUT = 120.0  # s for the server to import PRELOAD (seconds on a loaded machine)
REPLY_TIMEOUT = 30.0  # s for it to answer one start request
CLOSE_TIMEOUT = 5.0  # s for it to exit once its socket is closed
SERVER_ENV = {"OPENBLAS_NUM_THREADS": "1"}  # no BLAS thread pool in the server (nor in its children)


def _frame(msg: dict) -> bytes:
    """One message between the launcher and its fork server: a line of JSON."""
    return json.dumps(msg).encode() + b"\n"


def _unframe(buf: bytes) -> tuple[list[dict], bytes]:
    """The whole messages in `buf`, and the start of the next one."""
    *lines, rest = buf.split(b"\n")
    return [json.loads(line) for line in lines], rest


class ForkedProc:
    """One child of the fork server, with the part of `subprocess.Popen` the launcher uses."""

    def __init__(self, server: ForkServer, pid: int, args: list[str]):
        self.server, self.pid, self.args = server, pid, args
        self.returncode: int | None = None
        self.lost = ""  # why its end is unknown (the fork server is gone)
        self.done = threading.Event()

    def poll(self) -> int | None:
        return self.returncode

    def wait(self, timeout: float | None = None) -> int:
        if not self.done.wait(timeout):
            raise subprocess.TimeoutExpired(self.args, timeout)
        return self.returncode

    def send_signal(self, sig: int) -> None:
        if self.returncode is None:
            self.server.send({"op": "signal", "pid": self.pid, "sig": int(sig)})

    def terminate(self) -> None:
        self.send_signal(signal.SIGTERM)

    def kill(self) -> None:
        self.send_signal(signal.SIGKILL)

    def _ended(self, returncode: int, lost: str = "") -> None:
        self.returncode, self.lost = returncode, lost
        self.done.set()


class ForkServer:
    """The parent's side: start the server (it imports while the caller goes on), fork
    children from it, close it. Start and close it from the main thread: the server's
    parent-death signal follows the thread that started it."""

    def __init__(self, preload: tuple[str, ...] = PRELOAD):
        ours, theirs = socket.socketpair()
        self.sock = ours
        self.proc = subprocess.Popen(
            [sys.executable, "-P", "-m", "formation_swarm.hosts.forkserver", str(theirs.fileno()), str(os.getpid()), *preload],
            pass_fds=[theirs.fileno()], stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
            start_new_session=True, env=client_env({**os.environ, **SERVER_ENV}),  # a Ctrl-C reaches the launcher only
            umask=RUN_UMASK)  # its children's files: a run's, whenever the server was started
        theirs.close()
        self.pid = self.proc.pid  # the children's parent: their --launcher-pid
        self.children: dict[int, ForkedProc] = {}
        self.pending: list[str] = []  # the command of the start request waiting for its answer
        self.replies: queue.Queue[ForkedProc | str | None] = queue.Queue()
        self.ready = threading.Event()
        self.gone = self.closed = False
        self.send_lock, self.start_lock = threading.Lock(), threading.Lock()
        self.reader = threading.Thread(target=self._read, name="fork-server", daemon=True)
        self.reader.start()

    def send(self, msg: dict) -> None:
        with self.send_lock:
            try:
                self.sock.sendall(_frame(msg))
            except OSError:
                pass  # the server is gone: the reader reports it

    def start(self, module: str, args: list[str], log_path: Path, cwd: Path | None = None) -> ForkedProc:
        """Fork `python -P -m module args` with `log_path` as its stdout and stderr.
        OSError if the log cannot be opened or the server is gone."""
        with self.start_lock:
            if not self.ready.wait(READY_TIMEOUT) or self.gone:
                raise OSError(self._gone_reason())
            self.pending = [sys.executable, "-P", "-m", module, *map(str, args)]
            self.send({"op": "start", "module": module, "args": self.pending[4:], "log": str(log_path),
                       "cwd": str(cwd) if cwd is not None else None})
            try:
                reply = self.replies.get(timeout=REPLY_TIMEOUT)
            except queue.Empty:
                reply = None
            if reply is None:
                raise OSError(self._gone_reason())
            if isinstance(reply, str):
                raise OSError(reply)
            return reply

    def close(self) -> None:
        """Let the server exit (a child still running then gets SIGTERM, bus.lifecycle);
        one still importing has no child and is killed (a run that failed early). Once is
        enough; a second call does nothing."""
        if self.closed:
            return
        self.closed = True
        if not self.ready.is_set():
            self.proc.kill()
        try:
            self.sock.shutdown(socket.SHUT_RDWR)
        except OSError:
            pass
        try:
            self.proc.wait(timeout=CLOSE_TIMEOUT)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        self.reader.join(timeout=CLOSE_TIMEOUT)
        self.sock.close()

    def _gone_reason(self) -> str:
        code = self.proc.poll()
        how = "is not ready" if code is None else f"exited with code {code}"
        return f"the fork server (pid {self.pid}) {how}"

    def _read(self) -> None:
        buf = b""
        while True:
            try:
                data = self.sock.recv(65536)
            except OSError:
                data = b""
            if not data:
                break
            msgs, buf = _unframe(buf + data)
            for msg in msgs:
                if msg["op"] == "ready":
                    self.ready.set()
                elif msg["op"] == "exit":
                    proc = self.children.get(msg["pid"])
                    if proc is not None:
                        proc._ended(os.waitstatus_to_exitcode(msg["status"]))
                elif msg["op"] == "started":  # known here, before its exit report can come
                    proc = self.children[msg["pid"]] = ForkedProc(self, msg["pid"], self.pending)
                    self.replies.put(proc)
                else:  # "error": the answer to the one pending start
                    self.replies.put(msg["error"])
        self.gone = True
        self.ready.set()
        self.replies.put(None)
        for proc in list(self.children.values()):
            if proc.returncode is None:
                proc._ended(1, f"its fork server (pid {self.pid}) is gone, so its exit status is unknown")


# --- the server ----------------------------------------------------------------------------


@dataclass(frozen=True)
class Job:
    """What a freshly forked child runs: `python -m module args`."""
    module: str
    args: list[str]


def serve(fd: int, preload: list[str]) -> Job | None:
    """The server's loop; returns None in the server when its parent closes the socket,
    and the child's Job in a forked child (which then runs it at the top of the stack,
    with no frame of the server's beneath it but `main`)."""
    from formation_swarm import (
        recording,  # here, in the server: not in every CLI command that imports this module (`status`)
    )

    for name in preload:
        importlib.import_module(name)
    recording.warm_up()
    laws.installed()  # the entry-point scan (15 ms) once, not in each child that loads a scenario
    gc.collect()
    gc.freeze()  # the preloaded objects go to a generation the collector never touches: fewer pages copied
    sock = socket.socket(fileno=fd)
    wake_r, wake_w = os.pipe()
    os.set_blocking(wake_w, False)
    signal.signal(signal.SIGCHLD, lambda *_: None)  # a handler, so that SIGCHLD writes the wake-up fd
    signal.set_wakeup_fd(wake_w)
    running: set[int] = set()

    def send(msg: dict) -> bool:
        try:
            sock.sendall(_frame(msg))
            return True
        except OSError:  # the parent closed its end (it is done, or gone): exit quietly
            return False

    if not send({"op": "ready", "pid": os.getpid()}):
        return None
    buf = b""
    while True:
        readable, _, _ = select.select([sock, wake_r], [], [])
        if wake_r in readable:
            os.read(wake_r, 4096)
        while running:
            pid, status = os.waitpid(-1, os.WNOHANG)
            if pid == 0:
                break
            running.discard(pid)
            if not send({"op": "exit", "pid": pid, "status": status}):
                return None
        if sock not in readable:
            continue
        try:
            data = sock.recv(65536)
        except OSError:
            data = b""
        if not data:
            return None
        reqs, buf = _unframe(buf + data)
        for req in reqs:
            if req["op"] == "signal":
                if req["pid"] in running:  # not yet reaped: the pid is still that child's
                    os.kill(req["pid"], req["sig"])
                continue
            try:
                log_fd = open_file(req["log"])  # 0640, never through a symlink
            except OSError as exc:
                if not send({"op": "error", "error": f"cannot open {req['log']}: {exc.strerror}"}):
                    return None
                continue
            sys.stdout.flush()
            sys.stderr.flush()
            pid = os.fork()
            if pid == 0:
                _become_child(log_fd, req["cwd"], (sock.detach(), wake_r, wake_w))
                return Job(req["module"], req["args"])
            os.close(log_fd)
            running.add(pid)
            if not send({"op": "started", "pid": pid}):
                return None


def _become_child(log_fd: int, cwd: str | None, server_fds: tuple[int, ...]) -> None:
    signal.set_wakeup_fd(-1)
    signal.signal(signal.SIGCHLD, signal.SIG_DFL)
    for fd in server_fds:
        os.close(fd)
    os.setsid()  # its own session, as start_new_session=True gives a spawned one
    devnull = os.open(os.devnull, os.O_RDONLY)
    os.dup2(devnull, 0)
    os.dup2(log_fd, 1)
    os.dup2(log_fd, 2)
    os.close(devnull)
    os.close(log_fd)
    if cwd is not None:
        os.chdir(cwd)


def main(argv: list[str]) -> None:
    fd, parent, preload = int(argv[0]), int(argv[1]), argv[2:]
    die_with_launcher(parent)  # the server goes with its parent; its children go with it
    job = serve(fd, preload)
    if job is None:
        return
    # What ps, /proc/PID/cmdline and a check of a pid against its run id see: the command
    # that would have started it (joined by spaces, where exec separates by NULs).
    comm = Path("/proc/self/comm").read_text().strip()
    setproctitle.setproctitle(" ".join([sys.executable, "-P", "-m", job.module, *job.args]))
    setproctitle.setthreadtitle(comm)  # and the name top shows, which setproctitle changes too: as exec set it
    sys.argv = ["-m", *job.args]  # runpy puts the module's path in sys.argv[0]
    runpy.run_module(job.module, run_name="__main__", alter_sys=True)


if __name__ == "__main__":
    main(sys.argv[1:])
