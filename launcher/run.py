"""`formation run`: host the router, start the world and one process per agent, show
progress, stop everything cleanly, merge the recordings and write `summary.json`.

A `Run` has the phases as methods: `start` (the folder, the router, the processes),
`watch` (until the world is done, a signal or a stop request), `stop` (every process, by
pid), `close` (what start took, even after an error) and `summarise` (summary.json and the
exit code). `launch` runs them in order; `LaunchOptions` holds every option in one place.
The summary's builders are launcher/summarise.py.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import queue
import shutil
import signal
import subprocess
import sys
import tempfile
import time
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from typing import TextIO

import zenoh

from formation_swarm.bus import access, keys, wire
from formation_swarm.bus.processes import stop_processes
from formation_swarm.bus.session import free_tcp_endpoint, router_config, unix_endpoint
from formation_swarm.hosts.forkserver import ForkServer
from formation_swarm.hosts.placement import Hosts, PlacementError
from formation_swarm.launcher import summarise as summaries
from formation_swarm.launcher.actions import FaultActions
from formation_swarm.launcher.live import LiveView
from formation_swarm.rundir.folder import (
    PROGRESS_FILE,
    RUN_JSON_TMP,
    RUN_UMASK,
    SCENARIO_FILE,
    STOP_SENDER,
    UserError,
    launcher_identity,
    prepare_out,
    run_files,
)
from formation_swarm.rundir.progress import keep, progress_line
from formation_swarm.rundir.summary import EXIT_CODE, SUMMARY_FILE, Status
from formation_swarm.rundir.verdict import judge
from formation_swarm.scenario import dumps
from formation_swarm.scenario.modes import AGENT_OPTIONS, WORLD_OPTIONS, RunOptions, option_flags
from formation_swarm.security.guard import SessionGuard
from formation_swarm.security.runaccess import RunAccess

GRACE = 10.0  # s a process gets to exit after SIGTERM before SIGKILL
BRIDGE_LEAVE = 2.0  # s a bridge gets to see the launcher's token go (it looks every 0.2 s) before SIGTERM
AGENT_EXIT = 15.0  # s the agents get to exit after the world is done


@dataclass
class Child:
    role: str  # "world" or "agent-<i>"
    proc: object  # a spawn.ForkedProc, or a placement.RemoteProc: the part of subprocess.Popen used here
    log_path: Path
    returncode: int | None = None
    stopped_by: str | None = None  # "SIGTERM"/"SIGKILL" when the launcher had to stop it
    killed_by_fault: bool = False  # a `kill` fault: its end is no failure
    host: str = "local"  # or the `formation host` it runs on

    def poll(self) -> int | None:
        if self.returncode is None:
            self.returncode = self.proc.poll()
        return self.returncode

    def describe_exit(self) -> str:
        """How the process ended, with the last error line of its log if it wrote one."""
        code = self.returncode
        if getattr(self.proc, "lost", ""):
            return f"{self.role} on host {self.host}: {self.proc.lost}"
        if code is not None and code < 0:
            how = f"{self.role} was killed by {signal.Signals(-code).name}"
        else:
            how = f"{self.role} exited with code {code}"
        try:
            lines = self.log_path.read_text(errors="replace").splitlines()
        except OSError:
            lines = []
        errors = [ln.strip() for ln in lines if " ERROR " in ln or ln.startswith("error:") or "Error:" in ln]
        return f"{how}: {errors[-1]}" if errors else how


@dataclass
class ProgressDisplay:
    stream: TextIO
    name: str
    tty: bool = field(init=False)
    last_line: float = 0.0
    latest: wire.Progress | None = None
    keep: Path | None = None  # where the latest one is kept: `formation status` reads it, not waits

    def __post_init__(self) -> None:
        self.tty = self.stream.isatty()

    def on_sample(self, sample: zenoh.Sample, dim: int) -> None:
        payload = sample.payload.to_bytes()
        try:
            self.latest = wire.decode(payload, wire.Progress, dim, "world")
        except wire.WireError:
            return
        if self.keep is not None:
            keep(self.keep, self.latest)

    def show(self, final: bool = False) -> None:
        p = self.latest
        if p is None:
            return
        now = time.monotonic()
        if not self.tty and not final and now - self.last_line < 5.0:
            return
        self.last_line = now
        line = progress_line(self.name, p, final)
        if self.tty:  # one line, rewritten in place ("\x1b[K" clears what a longer line left)
            self.stream.write("\r" + line + "\x1b[K" + ("\n" if final else ""))
        else:
            self.stream.write(line + "\n")
        self.stream.flush()


@dataclass(frozen=True)
class LaunchOptions:
    """How `formation run` runs a scenario, beside the scenario itself (`RunOptions`: mode,
    rate, timeouts, log level, as the children get them)."""

    run: RunOptions = RunOptions()
    listen: tuple[str, ...] = ()  # the router's endpoints for hosts and `formation fault/stop` (default: a free TCP port)
    connect: tuple[str, ...] = ()  # routers this one connects to
    live: LiveView | None = None  # every process also streams to a live view (--view, --serve)
    tls_keys: Path | None = None  # this host's TLS bundle (`formation keys`)
    places: dict[str, tuple[int, ...]] | None = None  # {host: agent ids} on `formation host` daemons
    ros2: bool = False  # a ROS 2 bridge joins the run (`formation bridge ros2`), DIR/bridge.log
    stream: TextIO | None = None  # progress and the summary's lines (default: sys.stderr when the run starts)


def launch(scenario, run_dir: Path, options: LaunchOptions = LaunchOptions(), spawner: ForkServer | None = None) -> int:
    """Run the scenario (already at `options.run.rate`) as a distributed swarm; returns the
    exit code for the CLI. `spawner`: a fork server started already (`formation run` starts
    it first, so that the children's imports run beside its own); it is closed here either way."""
    # Every file of the run (the children's and rerun's too) is 0640 at most, whatever
    # the user's umask; the folder itself is 0700 (prepare_out).
    umask = os.umask(RUN_UMASK)
    spawner = spawner or ForkServer()  # it imports while the run folder is set up and the router opens
    try:
        run = Run(scenario, Path(run_dir), options, spawner)
        try:
            code = run.start()
            if code is not None:
                return code
            run.watch()
            run.stop()
        finally:
            run.close()
        return run.summarise()
    finally:
        spawner.close()
        os.umask(umask)


class Run:
    """One run of a scenario, from its folder to its summary (see the module's docstring)."""

    def __init__(self, sc, run_dir: Path, options: LaunchOptions, spawner: ForkServer):
        self.sc, self.run_dir, self.options, self.spawner = sc, run_dir, options, spawner
        self.opts = options.run
        self.stream = options.stream or sys.stderr
        self.listen = list(options.listen) or [free_tcp_endpoint()]
        self.run_id = uuid.uuid4().hex
        self.t_launch = time.time()
        self.children: list[Child] = []
        self.lost: set[str] = set()  # agents that died with no fault to kill them
        self.interrupted: list[int | str] = []  # signals, or the reason of a StopRequest
        self.failure: str | None = None
        self.live_info: dict = {}
        self.sessions_closed: dict[str, int] = {}
        self.progress = ProgressDisplay(self.stream, sc.run.name, keep=run_dir / PROGRESS_FILE)
        self.hosts: Hosts | None = None
        self.bridge: Child | None = None
        self.socket_dir: Path | None = None
        self.run_access: RunAccess | None = None
        self.router: zenoh.Session | None = None
        self.guard: SessionGuard | None = None
        self.declared: list = []  # subscribers and the launcher's token, undeclared by stop()
        self.notices: queue.Queue = queue.Queue()
        self.old_handlers: dict = {}

    # --- start -----------------------------------------------------------------------

    def start(self) -> int | None:
        """Set the folder up and start every process; an exit code if the run cannot go on
        (a host that never came), else None."""
        sc, run_dir, opts = self.sc, self.run_dir, self.opts
        prepare_out(run_dir)  # UserError (exit 2) for a folder that is not the user's own, or not an earlier run's
        self.scenario_path = run_dir / SCENARIO_FILE
        self.text = dumps(sc)
        access.write_file(self.scenario_path, self.text)
        # Each child gets the hash beside the path and refuses a file that does not match.
        self.scenario_sha256 = hashlib.sha256(self.text.encode()).hexdigest()
        self.write_run_json()  # the folder is a run's from here on
        live = self.options.live
        if live is not None:
            self.opts = opts = dataclasses.replace(opts, stream=live.start(run_dir, self.stream))
            self.live_info = {"stream": opts.stream, "live_processes": live.pids(),
                              **({"web_viewer": live.web} if live.web else {})}
            self.write_run_json()
        self.old_handlers = {s: signal.signal(s, self._on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
        places = self.options.places
        self.run_access = RunAccess.for_run(run_dir, sc, self.run_id, tuple(places or ()), self.options.tls_keys,
                                            self.stream)
        # This machine's children reach the router over a unix socket in a folder only this
        # user can enter (the run's secrets, removed at the end; a short temporary one when
        # that path is too long for a socket); hosts, `formation fault`/`stop` over `listen`.
        local = unix_endpoint(access.private_dir(access.credentials_dir(run_dir)))
        if local is None:
            self.socket_dir = Path(tempfile.mkdtemp(prefix="formation-"))
            local = unix_endpoint(self.socket_dir)
        self.endpoint = local or self.listen[0]
        self.live_info["fork_server"] = self.spawner.pid  # the children's parent
        try:
            self.router = zenoh.open(self.run_access.router(router_config(self.listen + ([local] if local else []),
                                                                          list(self.options.connect))))
        except zenoh.ZError as exc:  # e.g. the port is taken: zenoh's message ends in a source location
            raise UserError(f"cannot host the router on {', '.join(self.listen)}: {str(exc).split(' at /')[0]}") \
                from None
        router = self.router
        # Each user holds at most the sessions its part needs (security/guard.py).
        if self.run_access.enforce:
            self.guard = SessionGuard(router, local.split("/", 1)[1] if local else None, self.spawner.pid,
                                      access.session_zids(self.run_access.creds))
        # The launcher's token: `formation status`/`stop` look for it, and a child on
        # another host stops when it goes (bus.lifecycle).
        self.declared.append(router.liveliness().declare_token(keys.alive_launcher(self.run_id)))
        self.declared.append(router.declare_subscriber(keys.control_stop(self.run_id), self._on_stop_request))
        if places:
            self.hosts = Hosts(router, self.run_id, places, self.text, opts, self.stream, sc.control.resolved)
            try:
                self.hosts.wait(opts.startup_timeout, stop=lambda: bool(self.interrupted))
            except PlacementError as exc:
                self.stream.write(f"error: {exc}\n")
                return EXIT_CODE[Status.INTERRUPTED] if self.interrupted else EXIT_CODE[Status.FAILED]
        self.declared.append(router.declare_subscriber(keys.progress(self.run_id),
                                                       lambda s: self.progress.on_sample(s, sc.run.dim)))
        self.declared.append(router.declare_subscriber(keys.faults(self.run_id),
                                                       lambda s: self.notices.put(s.payload.to_bytes())))
        self._spawn("world", "formation_swarm.world", [*self._common(), *option_flags(opts, WORLD_OPTIONS)])
        try:
            for i in sc.ids:
                self.spawn_agent(i)
        except PlacementError as exc:
            self.failure = str(exc)
        if self.options.ros2 and not self.failure:
            log_path = run_dir / "bridge.log"
            self.bridge = Child("bridge", self.spawner.start("formation_swarm.bridge", [
                "ros2", "--scenario", str(self.scenario_path), "--run-id", self.run_id, "--connect", self.endpoint,
                "--launcher-pid", str(self.spawner.pid), "--log-level", opts.log_level,
                *self.run_access.child_args("bridge")], log_path), log_path)
            self.live_info["bridge"] = self.bridge.proc.pid
        self.write_run_json()
        return None

    def _common(self) -> list[str]:
        return ["--scenario", str(self.scenario_path), "--scenario-sha256", self.scenario_sha256, "--run-id",
                self.run_id, "--run-dir", str(self.run_dir), "--connect", self.endpoint,
                "--launcher-pid", str(self.spawner.pid)]  # their parent

    def _spawn(self, role: str, module: str, args: list[str]) -> Child:
        # Forked, each in its own session: a Ctrl-C on the terminal reaches the launcher
        # only, which then stops the children in order (hosts/forkserver.py).
        # --credentials: a file only this user can read; never the secret itself.
        log_path = self.run_dir / f"{role}.log"
        child = Child(role, self.spawner.start(module, [*args, *self.run_access.child_args(role)], log_path), log_path)
        self.children.append(child)
        return child

    def spawn_agent(self, i: int, n: int = 0) -> Child:
        """Agent i's process (its nth restart), here or on the host it is placed on."""
        role = keys.sender_name(i) + (f".r{n}" if n else "")
        if self.hosts is not None and self.hosts.placed(i):
            child = Child(role, self.hosts.start(i, n), self.run_dir / f"{role}.log", host=self.hosts.placed(i))
            self.children.append(child)
            return child
        return self._spawn(role, "formation_swarm.agents", [*self._common(), *option_flags(self.opts, AGENT_OPTIONS),
                                                            "--id", str(i)] + (["--restart", str(n)] if n else []))

    def _on_signal(self, signum, _frame) -> None:
        self.interrupted.append(signum)

    def _on_stop_request(self, sample: zenoh.Sample) -> None:
        try:
            msg = wire.decode(sample.payload.to_bytes(), wire.StopRequest, self.sc.run.dim, STOP_SENDER)
        except wire.WireError:
            return
        self.stream.write(f"stopping: {msg.reason} (from {msg.sender})\n")
        self.interrupted.append(msg.reason)

    # --- watch -----------------------------------------------------------------------

    def watch(self) -> None:
        """Until every process has exited, the world failed, or a signal or stop request came;
        carries out kill faults and reports agents that died."""
        if self.failure:
            return
        children = self.children
        actions = FaultActions(self.sc, children, self.spawn_agent, self.stream)
        world = children[0]
        world_done_at = None
        while not (self.interrupted or self.failure):
            self.progress.show()
            while not self.notices.empty():
                try:
                    if actions.on_notice(self.notices.get(), stopping=world.poll() is not None):
                        self.write_run_json()
                except PlacementError as exc:  # a restart on a host that is gone
                    self.stream.write(f"warning: {exc}\n")
            codes = [c.poll() for c in children]
            if world.returncode not in (None, 0):
                self.failure = world.describe_exit()
                break
            for c in children[1:]:
                # An agent that dies is no run failure: the world stops it in place and
                # goes on (docs/faults.md). The summary lists the ones no fault killed.
                if c.returncode not in (None, 0) and not c.killed_by_fault and c.role not in self.lost:
                    self.lost.add(c.role)
                    self.stream.write(f"warning: {c.describe_exit()}; the swarm goes on without it\n")
            if world.returncode == 0 and world_done_at is None:
                world_done_at = time.monotonic()
            if all(code is not None for code in codes):
                break
            if world_done_at is not None and time.monotonic() - world_done_at > AGENT_EXIT:
                late = [c.role for c in children if c.returncode is None]
                self.failure = f"{', '.join(late)} did not exit within {AGENT_EXIT:g} s after the world finished"
                break
            time.sleep(0.05)  # the processes' exits have no event here: poll them

    # --- stop ------------------------------------------------------------------------

    def stop(self) -> None:
        """Stop every process, take the hosts' files, and let the bridge see the run end."""
        if self.progress.latest is not None:
            self.progress.show(final=True)
        _stop_all(self.children)
        if self.hosts is not None:
            self.hosts.collect(self.run_dir)
        for d in reversed(self.declared):
            d.undeclare()
        self.declared.clear()
        if self.guard is not None:
            self.guard.close()
            self.sessions_closed = self.guard.closed
        if self.bridge is not None:  # it stops when the token goes; SIGTERM if it has not yet
            try:
                self.bridge.proc.wait(timeout=BRIDGE_LEAVE)
            except subprocess.TimeoutExpired:
                pass
            _stop_all([self.bridge])

    def close(self) -> None:
        """Give back what start took, whatever happened (each step even if one before failed)."""
        _stop_all(self.children)
        if self.router is not None:
            self.router.close()
        self.spawner.close()
        if self.socket_dir is not None:
            shutil.rmtree(self.socket_dir, ignore_errors=True)
        if self.options.live is not None:
            self.options.live.stop(self.stream, self.run_dir)  # after the children: each has flushed its stream
        if self.run_access is not None:
            self.run_access.close()
        if self.hosts is not None:
            self.hosts.close()
        for s, handler in self.old_handlers.items():
            signal.signal(s, handler)

    # --- summarise -------------------------------------------------------------------

    def summarise(self) -> int:
        """Merge the recordings, write summary.json, print it; the exit code."""
        run_dir, children = self.run_dir, self.children
        merged = summaries.merge(run_dir, self.stream)
        summary = summaries.build(self.sc, run_dir, self.run_id, children, self.t_launch, self.interrupted,
                                  self.failure, merged)
        summary["faults"] = summaries.fault_summary(run_dir, children, self.lost)
        summary["agreement"] = summaries.agreement(self.sc, run_dir)
        summary["sessions_closed"] = self.sessions_closed  # by the session guard: beyond a user's quota, or no user's
        if self.hosts is not None:
            self.hosts.annotate(summary)
        judge(summary)
        access.write_file(run_dir / SUMMARY_FILE, json.dumps(summary, indent=2))
        summaries.print_summary(summary, run_dir, self.stream)
        if self.interrupted:
            return EXIT_CODE[Status.INTERRUPTED]
        if self.failure or not Status(summary["status"]).ran_to_the_end:
            return EXIT_CODE[Status.FAILED]
        return EXIT_CODE[Status(summary["status"])]

    def write_run_json(self) -> None:
        _write_run_json(self.run_dir, self.sc, self.run_id, self.listen, self.children, self.t_launch, self.live_info)


def _write_run_json(run_dir: Path, sc, run_id: str, listen: list[str], children: list[Child], t_launch: float,
                    extra: dict | None = None) -> None:
    info = {
        **launcher_identity(),
        "run_id": run_id,
        "scenario": sc.run.name,
        "scenario_path": str((run_dir / SCENARIO_FILE).resolve()),
        "scenario_source": sc.source,
        "router": listen,
        "launched": t_launch,
        "processes": {c.role: c.proc.pid for c in children},
        "files": run_files([c.role for c in children]),  # what a later run here may delete
        **(extra or {}),
        "hosts": {c.role: c.host for c in children},
    }
    # Whole or not at all: other commands read it while the run goes on.
    tmp = run_dir / RUN_JSON_TMP
    access.write_file(tmp, json.dumps(info, indent=2))
    os.replace(tmp, run_dir / "run.json")


def _stop_all(children: list[Child]) -> None:
    """SIGTERM whatever still runs, wait up to GRACE, then SIGKILL. Never by name: by pid."""
    running = [c for c in children if c.poll() is None]
    for c, how in zip(running, stop_processes([c.proc for c in running], GRACE)):
        c.stopped_by = how or c.stopped_by
        c.returncode = c.proc.returncode
