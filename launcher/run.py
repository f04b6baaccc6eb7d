"""`formation run`: host the router, start the world and one process per agent, show
progress, stop everything cleanly, merge the recordings and write `summary.json`.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import queue
import signal
import shutil
import subprocess
import sys
import tempfile
import time
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from typing import TextIO

import zenoh

from formation_swarm import recording
from formation_swarm.bus import access, keys, wire
from formation_swarm.bus.processes import stop_processes
from formation_swarm.bus.session import free_tcp_endpoint, router_config, unix_endpoint
from formation_swarm.core.disagreement import summarize as agreement_summary
from formation_swarm.launcher.actions import FaultActions
from formation_swarm.launcher.live import LiveView
from formation_swarm.rundir.progress import keep, progress_line
from formation_swarm.rundir.folder import (PROGRESS_FILE, RUN_JSON_TMP, RUN_UMASK, SCENARIO_FILE, STOP_SENDER, UserError,
                             launcher_identity, prepare_out, run_files)
from formation_swarm.security.runaccess import RunAccess
from formation_swarm.security.guard import SessionGuard
from formation_swarm.rundir.summary import EXIT_CODE, SUMMARY_FILE, Status
from formation_swarm.rundir.verdict import entered_band, judge, stiffness_summary
from formation_swarm.hosts.forkserver import ForkServer
from formation_swarm.hosts.placement import Hosts, PlacementError
from formation_swarm.scenario import dumps
from formation_swarm.scenario.modes import AGENT_OPTIONS, WORLD_OPTIONS, RunOptions, option_flags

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
class Progress:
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


def launch(scenario, run_dir: Path, opts: RunOptions = RunOptions(), listen: list[str] | None = None,
           connect: list[str] = (), stream: TextIO = sys.stderr, live: LiveView | None = None,
           tls_keys: Path | None = None, places: dict[str, tuple[int, ...]] | None = None, ros2: bool = False,
           spawner: ForkServer | None = None) -> int:
    """Run the scenario (already at `opts.rate`) as a distributed swarm; returns the exit
    code for the CLI. With `live`, every process also streams to a live view. `places`
    ({host: agent ids}, hosts/placement.py) puts agents on `formation host` daemons. With
    `ros2`, a ROS 2 bridge (`formation bridge ros2`) joins the run too, forked as a child of its
    own that no step waits for (DIR/bridge.log). `spawner`: a fork server started already
    (`formation run` starts it first, so that the children's imports run beside its own);
    it is closed here either way."""
    # Every file of the run (the children's and rerun's too) is 0640 at most, whatever
    # the user's umask; the folder itself is 0700 (prepare_out).
    umask = os.umask(RUN_UMASK)
    spawner = spawner or ForkServer()  # it imports while the run folder is set up and the router opens
    try:
        return _launch(scenario, Path(run_dir), opts, listen, connect, stream, live, tls_keys, places, ros2,
                       spawner)
    finally:
        spawner.close()
        os.umask(umask)


def _launch(sc, run_dir: Path, opts: RunOptions, listen: list[str] | None, connect, stream: TextIO,
            live: LiveView | None, tls_keys: Path | None, places: dict[str, tuple[int, ...]] | None,
            ros2: bool, spawner: ForkServer) -> int:
    prepare_out(run_dir)  # UserError (exit 2) for a folder that is not the user's own, or not an earlier run's
    scenario_path = run_dir / SCENARIO_FILE
    text = dumps(sc)
    access.write_file(scenario_path, text)
    # Each child gets the hash beside the path and refuses a file that does not match.
    scenario_sha256 = hashlib.sha256(text.encode()).hexdigest()
    listen = list(listen) if listen else [free_tcp_endpoint()]
    run_id = uuid.uuid4().hex
    t_launch = time.time()
    _write_run_json(run_dir, sc, run_id, listen, [], t_launch)  # the folder is a run's from here on
    if live is not None:
        opts = dataclasses.replace(opts, stream=live.start(run_dir, stream))
        live_info = {"stream": opts.stream, "live_processes": live.pids(),
                     **({"web_viewer": live.web} if live.web else {})}
        _write_run_json(run_dir, sc, run_id, listen, [], t_launch, live_info)
    else:
        live_info = {}
    interrupted: list[int | str] = []  # signals, or the reason of a StopRequest

    def on_signal(signum, _frame):
        interrupted.append(signum)

    def on_stop_request(sample: zenoh.Sample, dim: int) -> None:
        try:
            msg = wire.decode(sample.payload.to_bytes(), wire.StopRequest, dim, STOP_SENDER)
        except wire.WireError:
            return
        stream.write(f"stopping: {msg.reason} (from {msg.sender})\n")
        interrupted.append(msg.reason)

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    children: list[Child] = []
    lost: set[str] = set()  # agents that died with no fault to kill them
    progress = Progress(stream, sc.run.name, keep=run_dir / PROGRESS_FILE)
    failure: str | None = None
    run_access = RunAccess.for_run(run_dir, sc, run_id, tuple(places or ()), tls_keys, stream)
    hosts: Hosts | None = None
    # This machine's children reach the router over a unix socket in a folder only this
    # user can enter (the run's secrets, removed at the end; a short temporary one when
    # that path is too long for a socket); hosts, `formation fault`/`stop` over `listen`.
    socket_dir = None
    local = unix_endpoint(access.private_dir(access.credentials_dir(run_dir)))
    if local is None:
        socket_dir = Path(tempfile.mkdtemp(prefix="formation-"))
        local = unix_endpoint(socket_dir)
    endpoint = local or listen[0]
    sessions_closed: dict[str, int] = {}
    live_info["fork_server"] = spawner.pid  # the children's parent
    try:
        try:
            router_session = zenoh.open(run_access.router(router_config(listen + ([local] if local else []),
                                                                        list(connect))))
        except zenoh.ZError as exc:  # e.g. the port is taken: zenoh's message ends in a source location
            raise UserError(f"cannot host the router on {', '.join(listen)}: {str(exc).split(' at /')[0]}") from None
        with router_session as router:
            # Each user holds at most the sessions its part needs (security/guard.py).
            guard = SessionGuard(router, local.split("/", 1)[1] if local else None, spawner.pid,
                                 access.session_zids(run_access.creds)) if run_access.enforce else None
            # The launcher's token: `formation status`/`stop` look for it, and a child on
            # another host stops when it goes (bus.lifecycle).
            token = router.liveliness().declare_token(keys.alive_launcher(run_id))
            stop_sub = router.declare_subscriber(keys.control_stop(run_id), lambda s: on_stop_request(s, sc.run.dim))
            if places:
                hosts = Hosts(router, run_id, places, text, opts, stream, sc.control.resolved)
                try:
                    hosts.wait(opts.startup_timeout, stop=lambda: bool(interrupted))
                except PlacementError as exc:
                    stream.write(f"error: {exc}\n")
                    return 130 if interrupted else 1
            sub = router.declare_subscriber(keys.progress(run_id), lambda s: progress.on_sample(s, sc.run.dim))
            notices: queue.Queue = queue.Queue()
            fault_sub = router.declare_subscriber(keys.faults(run_id), lambda s: notices.put(s.payload.to_bytes()))
            common = ["--scenario", str(scenario_path), "--scenario-sha256", scenario_sha256, "--run-id", run_id, "--run-dir", str(run_dir),
                      "--connect", endpoint, "--launcher-pid", str(spawner.pid)]  # their parent

            def spawn(role: str, module: str, args: list[str]) -> Child:
                # Forked, each in its own session: a Ctrl-C on the terminal reaches the
                # launcher only, which then stops the children in order (hosts/forkserver.py).
                # --credentials: a file only this user can read; never the secret itself.
                log_path = run_dir / f"{role}.log"
                child = Child(role, spawner.start(module, [*args, *run_access.child_args(role)], log_path), log_path)
                children.append(child)
                return child

            def spawn_agent(i: int, n: int = 0) -> Child:
                role = keys.sender_name(i) + (f".r{n}" if n else "")
                if hosts is not None and hosts.placed(i):
                    child = Child(role, hosts.start(i, n), run_dir / f"{role}.log", host=hosts.placed(i))
                    children.append(child)
                    return child
                return spawn(role, "formation_swarm.agents", [*common, *option_flags(opts, AGENT_OPTIONS), "--id", str(i)]
                             + (["--restart", str(n)] if n else []))

            spawn("world", "formation_swarm.world", [*common, *option_flags(opts, WORLD_OPTIONS)])
            try:
                for i in sc.ids:
                    spawn_agent(i)
            except PlacementError as exc:
                failure = str(exc)
            bridge = None
            if ros2 and not failure:
                log_path = run_dir / "bridge.log"
                bridge = Child("bridge", spawner.start("formation_swarm.bridge", [
                    "ros2", "--scenario", str(scenario_path), "--run-id", run_id, "--connect", endpoint,
                    "--launcher-pid", str(spawner.pid), "--log-level", opts.log_level,
                    *run_access.child_args("bridge")], log_path), log_path)
                live_info["bridge"] = bridge.proc.pid
            _write_run_json(run_dir, sc, run_id, listen, children, t_launch, live_info)
            actions = FaultActions(sc, children, spawn_agent, stream)
            world = children[0]
            world_done_at = None
            while True:
                if interrupted or failure:
                    break
                progress.show()
                while not notices.empty():
                    try:
                        if actions.on_notice(notices.get(), stopping=world.poll() is not None):
                            _write_run_json(run_dir, sc, run_id, listen, children, t_launch, live_info)
                    except PlacementError as exc:  # a restart on a host that is gone
                        stream.write(f"warning: {exc}\n")
                codes = [c.poll() for c in children]
                if world.returncode not in (None, 0):
                    failure = world.describe_exit()
                    break
                for c in children[1:]:
                    # An agent that dies is no run failure: the world stops it in place and
                    # goes on (docs/faults.md). The summary lists the ones no fault killed.
                    if c.returncode not in (None, 0) and not c.killed_by_fault and c.role not in lost:
                        lost.add(c.role)
                        stream.write(f"warning: {c.describe_exit()}; the swarm goes on without it\n")
                if world.returncode == 0 and world_done_at is None:
                    world_done_at = time.monotonic()
                if all(code is not None for code in codes):
                    break
                if world_done_at is not None and time.monotonic() - world_done_at > AGENT_EXIT:
                    late = [c.role for c in children if c.returncode is None]
                    failure = f"{', '.join(late)} did not exit within {AGENT_EXIT:g} s after the world finished"
                    break
                time.sleep(0.05)
            if progress.latest is not None:
                progress.show(final=True)
            _stop_all(children)
            if hosts is not None:
                hosts.collect(run_dir)
            sub.undeclare()
            fault_sub.undeclare()
            stop_sub.undeclare()
            token.undeclare()
            if guard is not None:
                guard.close()
                sessions_closed = guard.closed
            if bridge is not None:  # it stops when the token goes; SIGTERM if it has not yet
                try:
                    bridge.proc.wait(timeout=BRIDGE_LEAVE)
                except subprocess.TimeoutExpired:
                    pass
                _stop_all([bridge])
    finally:
        _stop_all(children)
        spawner.close()
        if socket_dir is not None:
            shutil.rmtree(socket_dir, ignore_errors=True)
        if live is not None:
            live.stop(stream, run_dir)  # after the children: each has flushed its stream
        run_access.close()
        if hosts is not None:
            hosts.close()
        for s, handler in old.items():
            signal.signal(s, handler)

    merged = _merge(run_dir, stream)
    summary = _summary(sc, run_dir, run_id, children, t_launch, interrupted, failure, merged)
    summary["faults"] = _fault_summary(run_dir, children, lost)
    summary["agreement"] = _agreement(sc, run_dir)
    summary["sessions_closed"] = sessions_closed  # by the session guard: beyond a user's quota, or no user's
    if hosts is not None:
        hosts.annotate(summary)
    judge(summary)
    access.write_file(run_dir / SUMMARY_FILE, json.dumps(summary, indent=2))
    _print_summary(summary, run_dir, stream)
    if interrupted:
        return EXIT_CODE[Status.INTERRUPTED]
    if failure or not Status(summary["status"]).ran_to_the_end:
        return EXIT_CODE[Status.FAILED]
    return EXIT_CODE[Status(summary["status"])]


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


def _merge(run_dir: Path, stream: TextIO) -> dict:
    parts = sorted(p for p in run_dir.glob("*.rrd") if p.name != "recording.rrd")
    out = run_dir / "recording.rrd"
    if not parts:
        return {"ok": False, "error": "no recordings were written"}
    try:
        result = recording.merge(parts, out)
    except (OSError, subprocess.SubprocessError) as exc:
        return {"ok": False, "error": str(exc), "parts": [p.name for p in parts]}
    if result.returncode != 0:
        stream.write(f"warning: rerun rrd merge failed: {result.stderr.strip()[-500:]}\n")
        return {"ok": False, "error": result.stderr.strip()[-2000:], "parts": [p.name for p in parts]}
    return {"ok": True, "parts": [p.name for p in parts]}


def interruption(cause: int | str) -> str:
    """summary.json's `failure` of an interrupted run: a signal to the launcher, or the
    reason a stop request gave (`formation stop`)."""
    if cause == signal.SIGINT:
        return "interrupted by Ctrl-C (SIGINT to the launcher)"
    if isinstance(cause, int):
        return f"interrupted by {signal.Signals(cause).name} to the launcher"
    return f"interrupted by a stop request: {cause}"


def _summary(sc, run_dir: Path, run_id: str, children: list[Child], t_launch: float,
             interrupted: list[int | str], failure: str | None, merged: dict) -> dict:
    try:
        world = json.loads((run_dir / "world.json").read_text())
    except (OSError, ValueError):
        world = {}
    status = world.get("status", Status.FAILED.value)
    if status not in set(Status):
        status = Status.FAILED.value
    if interrupted:
        status = Status.INTERRUPTED.value
    elif failure:
        status = Status.FAILED.value
    first = world.get("wall_first_step")
    summary = {
        "scenario": sc.run.name,
        "run_id": run_id,
        "status": status,
        # The launcher's own reason first: the world only saw the SIGTERM it was stopped with.
        "failure": interruption(interrupted[0]) if interrupted else failure or world.get("reason"),
        "steps": world.get("steps_done", 0),
        "sim_time": world.get("sim_time", 0.0),
        "wall_time": time.time() - t_launch,
        "startup_seconds": (first - t_launch) if first else None,
        "steps_per_second": world.get("steps_per_second"),
        "mode": world.get("mode"),
        "min_distance": world.get("min_distance"),
        "final_formation_error": world.get("final_formation_error"),
        "convergence_time": world.get("convergence_time"),
        "formation_error_band": world.get("formation_error_band"),
        "remark2_bound": world.get("remark2_bound"),
        "max_step_displacement": world.get("max_step_displacement"),
        "min_obstacle_distance": world.get("min_obstacle_distance"),
        "inside_obstacle": world.get("inside_obstacle"),
        "stiffness": stiffness_summary(sc, world.get("overshoot_band")),
        "unsafe": world.get("unsafe", []),
        "collisions": world.get("collisions"),
        "max_speed": world.get("max_speed"),
        "speed_limit": world.get("speed_limit"),
        "diverged": world.get("diverged"),
        "divergence_limit": world.get("divergence_limit"),
        "bad_messages": world.get("bad_messages", {}),
        "assumptions": world.get("assumptions"),
        "agreed_pairs": world.get("agreed_pairs"),
        "recording": "recording.rrd" if merged.get("ok") else None,
        "merge": merged,
        "processes": {
            c.role: {"pid": c.proc.pid, "exit_code": c.returncode, "stopped_by": c.stopped_by, "host": c.host}
            for c in children
        },
    }
    if "realtime" in world:
        summary["realtime"] = world["realtime"]
        stale = 0
        for f in run_dir.glob("agent_*.json"):
            try:
                stale += json.loads(f.read_text()).get("stale_sensing", 0)
            except (OSError, ValueError):
                pass
        summary["realtime"]["stale_sensing"] = stale  # sensing the agents did not act on (too old): each got a stop
    return summary


def _agreement(sc, run_dir: Path) -> dict | None:
    """Algorithm 1 in this run, one entry per instance (core.disagreement.summarize): from
    the world's intervals of disagreement and what each agent process wrote of each
    instance; None for a scenario without passages (nothing starts an instance)."""
    try:
        world = json.loads((run_dir / "world.json").read_text()).get("agreement")
    except (OSError, ValueError):
        world = None
    if world is None:
        return None
    records: dict[int, list[dict]] = {i: [] for i in sc.ids}
    # agent_<i>.json, then its restarts' agent_<i>.r<n>.json in order
    files = sorted(run_dir.glob("agent_*.json"), key=lambda f: (f.stem.split(".")[0], len(f.stem), f.stem))
    for f in files:
        try:
            i = int(f.stem.split(".")[0].split("_")[1])
            records.setdefault(i, []).extend(json.loads(f.read_text()).get("algorithm1_instances", []))
        except (OSError, ValueError, IndexError):
            continue
    return agreement_summary(sc.ids, records, world["intervals"], world["bound_steps"], sc.run.dt)


def _fault_summary(run_dir: Path, children: list[Child], lost: set[str]) -> dict:
    """The world's fault counters, the agents' lost/delayed messages, and the agents that
    died with no fault to kill them."""
    try:
        out = dict(json.loads((run_dir / "world.json").read_text()).get("faults", {}))
    except (OSError, ValueError):
        out = {}
    links = {"lost": 0, "delayed": 0}
    agent_bad: dict[str, int] = {}
    by_sender: dict[str, dict[str, int]] = {}  # whose messages the agents dropped, by kind
    unsure: dict[str, int] = {}
    for f in sorted(run_dir.glob("agent_*.json")):
        try:
            data = json.loads(f.read_text())
        except (OSError, ValueError):
            continue
        for k, v in data.get("links", {}).items():
            links[k] = links.get(k, 0) + v
        for k, v in data.get("bad_messages", {}).items():
            agent_bad[k] = agent_bad.get(k, 0) + v
        for sender, kinds in data.get("bad_senders", {}).items():
            mine = by_sender.setdefault(sender, {})
            for k, v in kinds.items():
                mine[k] = mine.get(k, 0) + v
        if data.get("agreement_warnings"):
            unsure[f.stem] = data["agreement_warnings"]
    out["messages"] = links
    out["agreement_warnings"] = unsure  # agent -> Algorithm 1 instances it could not be sure of
    out["agent_bad_messages"] = agent_bad | ({"by_sender": by_sender} if by_sender else {})
    out["killed_by_fault"] = sorted(c.role for c in children if c.killed_by_fault)
    out["restarted"] = sorted(c.role for c in children if ".r" in c.role)
    out["unexpected_exits"] = {c.role: c.returncode for c in children if c.role in lost}
    return out


def _print_summary(s: dict, run_dir: Path, stream: TextIO) -> None:
    w = stream.write
    w(f"{s['scenario']}: {s['status']}" + (f" ({s['failure']})" if s["failure"] else "") + "\n")
    for reason in s.get("degraded", []):
        w(f"  DEGRADED: {reason}\n")
    for agent, reason in ((s.get("faults") or {}).get("law_failures") or {}).items():
        w(f"  law failure: agent {agent}: {reason}\n")
    w(f"  steps {s['steps']}, simulated {s['sim_time']:.3f} s, wall {s['wall_time']:.1f} s")
    if s["steps_per_second"]:
        w(f", {s['steps_per_second']:,.0f} steps/s")
    w("\n")
    rt = s.get("realtime")
    if rt and rt["commands"]:
        lat, jit = rt["command_latency_ms"], rt["step_jitter_ms"]
        w(f"  real time at {rt['rate_hz']:g} Hz: deadline misses {rt['deadline_misses']} of {rt['commands']} commands "
          f"({100 * rt['deadline_miss_rate']:.2f} %), command latency median {lat['median']:.2f} ms, "
          f"p99 {lat['p99']:.2f} ms; step jitter p99 {jit['p99']:.2f} ms\n")
        wd, ov = rt.get("watchdog"), rt.get("overload")
        if wd is not None:
            w(f"  command watchdog ({rt['command_max_age']:g} s): {wd['stops']} stop(s), {wd['resumes']} resume(s), "
              f"{wd['steps']} agent-step(s) stopped; agents skipped {rt.get('stale_sensing', 0)} stale sensing(s)\n")
        if ov is not None:
            if ov["intervals"]:
                first = ov["intervals"][0]
                w(f"  OVERLOAD: {len(ov['intervals'])} interval(s), the first at t = {first['start']:.3f} s "
                  f"(peak {100 * first['peak_miss_rate']:.0f} % misses); on-overload {ov['on_overload']}")
                if ov["slowdowns"]:
                    settled = ov["settled_miss_rate"]
                    w(f"; slowed down {len(ov['slowdowns'])} time(s) to {ov['slowdown']:.3g} x slower than real time"
                      + (f", {100 * settled:.1f} % misses since" if settled is not None else ""))
                w("\n")
            else:
                w("  overload: none\n")
        if rt.get("real_time_factor"):
            w(f"  simulated time ran at {rt['real_time_factor']:.3g} x the wall clock\n")
    if s["min_distance"]:
        md = s["min_distance"]
        w(f"  minimum inter-agent distance {md['value']:.4f} m at t = {md['t']:.3f} s (agents {md['pair'][0]}, {md['pair'][1]})\n")
    c, top, lim = s.get("collisions"), s.get("max_speed"), s.get("speed_limit") or {}
    if c is not None:
        if c["pairs"]:
            first = c["first"][0]
            w(f"  COLLISIONS: {c['pairs']} pair(s) closer than {c['distance']:g} m; first agents {first['pair'][0]}, "
              f"{first['pair'][1]} at t = {first['t']:.3f} s (closest {first['closest']:.4f} m)\n")
        else:
            w(f"  collisions: none (no pair closer than {c['distance']:g} m)\n")
    band = entered_band(s)
    if band:
        w(f"  warning: {band}\n")
    mo, inside = s.get("min_obstacle_distance"), s.get("inside_obstacle")
    if mo:
        w(f"  minimum agent-obstacle distance {mo['value']:.4f} m at t = {mo['t']:.3f} s "
          f"(agent {mo['agent']}, obstacle {mo['obstacle']})\n")
    if inside and inside["steps"]:
        first = inside["first"]
        w(f"  INSIDE AN OBSTACLE: agent {first['agent']} in obstacle {first['obstacle']} at t = {first['t']:.3f} s; "
          f"an agent inside one at {inside['steps']} step(s)\n")
    if top is not None:
        w(f"  largest speed {top['value']:.3f} m/s (agent {top['agent']}, t = {top['t']:.3f} s)")
        if lim.get("max_speed") is not None:
            w(f"; max_speed {lim['max_speed']:g} m/s clipped {lim['clipped']} agent-step(s)")
        w("\n")
    if s.get("diverged"):
        w(f"  DIVERGED: final formation error above {s['divergence_limit']:.4g} m\n")
    if s["final_formation_error"] is not None:
        conv = s["convergence_time"]
        w(f"  final formation error {s['final_formation_error']:.4f} m, converged "
          + (f"at t = {conv:.3f} s" if conv is not None else "never") + "\n")
    f = s.get("faults") or {}
    if f.get("scheduled") or f.get("live") or f.get("deaths") or f.get("deadline_misses"):
        w(f"  faults: {f.get('scheduled', 0)} scheduled, {f.get('live', 0)} live; agents died {f.get('deaths', 0)}, "
          f"rejoined {f.get('rejoins', 0)}, late {f.get('deadline_misses', 0)}; messages lost "
          f"{f['messages']['lost']}, delayed {f['messages']['delayed']}\n")
    a = s.get("agreement")
    if a is not None:
        worst = a["longest"]
        w(f"  agreement: {len(a['instances'])} instance(s); agents held different (sigma, theta) for "
          f"{a['disagreement_steps']} step(s)"
          + (f", the longest {worst['steps']} from t = {worst['t']:.3f} s (agents {worst['agents']}"
             + (", to the end" if worst["to"] is None else "") + ")" if worst else "")
          + f"; bound {a['bound_steps']} steps\n")
    if s["recording"]:
        w(f"  recording: {run_dir / s['recording']}   (view: rerun {run_dir / s['recording']})\n")
    else:
        w(f"  recording: merge failed, per-process files are in {run_dir}\n")
    w(f"  summary:   {run_dir / 'summary.json'}\n")
    stream.flush()
