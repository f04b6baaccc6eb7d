"""The floors: what the bus allows for the lockstep step's message pattern, with no work.

A fan-out round: one process (as the world) sends each of n processes (as the agents) the
`Sensing` the world sends it at the start of a benchmark formation, msgpack-encoded by
`bus.wire`, and waits for all n replies; each replier decodes the sensing (`wire.decode`)
and answers a `Command` from its zenoh callback, and the sender decodes every reply as the
world does. Every process is a zenoh client of a router hosted in the benchmark's own
process as `formation run` hosts it: the same configuration (`bus.session`), the same
publishers, per-run credentials and the access control generated from the scenario
(`bus.access`). The 2-process round trip is the same round with one replier.

The messages are encoded once: the floor measures the bus and the decode, not the work of
a step. `fanout()` runs a round set and returns its numbers; the processes are

`python -m bench.rtt agent --connect E --credentials F --run R --agent I --dim M`
`python -m bench.rtt world --connect E --credentials F --run R --scenario PATH [--agents I ...]`
(the second prints JSON: rounds per second and per-round times).
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import threading
import time
import uuid
from pathlib import Path

import numpy as np
import zenoh

from formation_swarm.bus import access, keys, wire
from formation_swarm.bus.session import (
    add_connect_arg,
    client_config_from_args,
    client_env,
    free_tcp_endpoint,
    publisher,
    router_config,
    unix_endpoint,
)
from formation_swarm.scenario import load

ROOT = Path(__file__).resolve().parents[1]
STOP = b"stop"  # not a wire message: tells a replier to leave
REPLY_TIMEOUT = 10.0  # s a round waits for its replies before the floor fails
LIFETIME = 900.0  # s a replier stays at most, should its sender never say stop and the benchmark live on


class _Unsent:
    def put(self, payload: bytes) -> None:
        pass


def sensing_payloads(sc, step: int = 0) -> dict[int, bytes]:
    """agent id -> the `Sensing` the world publishes to it at step `step` with every agent
    at its start: `World.publish_sensing` itself, on publishers that send nothing."""
    # Imported here: the repliers, one process per agent, need neither rerun nor the world.
    from formation_swarm.scenario.modes import RunOptions
    from formation_swarm.world.node import World

    world = World(sc, "bench", Path("."), RunOptions())
    world.pubs = {i: _Unsent() for i in sc.ids}
    world.publish_sensing(step, sc.start)
    return dict(world.sent_sensing)


def command_payload(agent: int, dim: int, step: int = 0) -> bytes:
    return wire.encode(wire.Command(keys.sender_name(agent), 1, step * 0.001, step, np.ones(dim)))


# --- the processes -------------------------------------------------------------------


def agent(conf: zenoh.Config, run: str, agent_id: int, dim: int, lifetime: float = LIFETIME) -> int:
    """Answer every sensing of `agent_id` with a command, from the zenoh callback."""
    stop = threading.Event()
    with zenoh.open(conf) as session:
        pub = publisher(session, keys.command(run, agent_id))
        reply = command_payload(agent_id, dim)

        def on_sensing(sample: zenoh.Sample) -> None:
            raw = sample.payload.to_bytes()
            if raw == STOP:
                stop.set()
                return
            wire.decode(raw, wire.Sensing, dim, "world")  # raises, and so never replies, on a bad message
            pub.put(reply)

        sub = session.declare_subscriber(keys.sensing(run, agent_id), on_sensing)
        token = session.liveliness().declare_token(keys.alive_agent(run, agent_id))
        parent, deadline = os.getppid(), time.monotonic() + lifetime
        while not stop.wait(1.0) and os.getppid() == parent and time.monotonic() < deadline:
            pass  # a benchmark killed outright leaves no replier behind for long
        token.undeclare()
        del sub
    return 0


def world(conf: zenoh.Config, run: str, sc, agents: list[int], rounds: int, warmup: int, max_seconds: float,
          startup_timeout: float) -> dict:
    """Fan-out rounds to `agents` after `warmup` rounds: `rounds` of them or as many as
    `max_seconds` of measuring hold. Returns the numbers (an "error" key on failure)."""
    payloads = sensing_payloads(sc)
    dim, want = sc.run.dim, set(agents)
    lock, done, alive_changed = threading.Lock(), threading.Event(), threading.Event()
    got: set[int] = set()
    alive: set[int] = set()
    decoded = [0]

    def on_command(sample: zenoh.Sample) -> None:
        a = keys.agent_of(str(sample.key_expr))
        wire.decode(sample.payload.to_bytes(), wire.Command, dim, keys.sender_name(a))
        with lock:
            decoded[0] += 1
            got.add(a)
            if len(got) == len(want):
                done.set()

    def on_alive(sample: zenoh.Sample) -> None:
        if sample.kind == zenoh.SampleKind.PUT:
            alive.add(keys.agent_of(str(sample.key_expr)))
            alive_changed.set()

    with zenoh.open(conf) as session:
        pubs = [(publisher(session, keys.sensing(run, i), drop_when_congested=True), payloads[i]) for i in agents]
        sub = session.declare_subscriber(keys.all_commands(run), on_command)
        live = session.liveliness().declare_subscriber(keys.alive_agents(run), on_alive, history=True)
        deadline = time.monotonic() + startup_timeout
        while not want <= alive:
            if time.monotonic() > deadline:
                return {"error": f"agent(s) {sorted(want - alive)} not ready within {startup_timeout:g} s"}
            alive_changed.wait(0.1)
            alive_changed.clear()
        time.sleep(0.2)  # the repliers' subscriptions reach the router before their tokens; some slack
        times = []
        t_measure = None
        try:
            for k in range(warmup + rounds):
                if k == warmup:
                    t_measure = time.perf_counter()
                elif k > warmup and time.perf_counter() - t_measure > max_seconds:
                    break
                with lock:
                    got.clear()
                    done.clear()
                t0 = time.perf_counter()
                for pub, payload in pubs:
                    pub.put(payload)
                if not done.wait(REPLY_TIMEOUT):
                    with lock:
                        missing = sorted(want - got)
                    return {"error": f"round {k}: no reply from agent(s) {missing} within {REPLY_TIMEOUT:g} s"}
                if k >= warmup:
                    times.append(time.perf_counter() - t0)
            total = time.perf_counter() - t_measure
        finally:
            for pub, _ in pubs:
                pub.put(STOP)
            time.sleep(0.1)
            del sub, live
    us = np.array(times) * 1e6
    sizes = [len(payloads[i]) for i in agents]
    return {"n": len(agents), "rounds": len(times), "warmup": warmup, "seconds": total,
            "replies_decoded": decoded[0], "replies_expected": (warmup + len(times)) * len(agents),
            "bytes_out": {"min": min(sizes), "max": max(sizes), "mean": float(np.mean(sizes))},
            "bytes_back": len(command_payload(agents[0], dim)),
            "rate_hz": len(times) / total, "median_rate_hz": float(1e6 / np.median(us)),
            "median_us": float(np.median(us)), "p99_us": float(np.percentile(us, 99)), "mean_us": float(us.mean())}


# --- the benchmark's side --------------------------------------------------------------


def stop(proc: subprocess.Popen, grace: float = 10.0) -> None:
    """SIGTERM `proc` (by its pid), then SIGKILL after `grace` seconds."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(grace)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def fanout(scenario_path: Path, folder: Path, agents: list[int] | None = None, rounds: int = 3000,
           warmup: int = 200, max_seconds: float = 10.0) -> dict:
    """Host the router, start one replier process per agent of the scenario (`agents`,
    default all) and the sender, and return the sender's numbers. `folder` holds the run's
    credentials while it lasts. Every process is stopped by its pid."""
    sc = load(scenario_path)
    agents = list(sc.ids) if agents is None else list(agents)
    run = uuid.uuid4().hex
    folder.mkdir(parents=True, exist_ok=True)
    # As `formation run` serves its own machine's processes: a unix socket (TCP loopback
    # when the folder's path is too long for one).
    endpoint = unix_endpoint(folder, f"router-{run[:8]}.sock") or free_tcp_endpoint()
    dictionary = access.write_credentials(folder, access.make_credentials(sc))
    startup_timeout = 60.0 + 2.0 * len(agents)  # the repliers start at once: n imports on the machine's cores
    conf = access.enforce(router_config([endpoint]), dictionary, access.access_rules(sc, run), access.max_sessions(sc))
    cmd = [sys.executable, "-m", "bench.rtt"]

    def common(user: str) -> list[str]:
        return ["--connect", endpoint, "--credentials", str(access.credential_path(folder, user)), "--run", run]

    procs: list[subprocess.Popen] = []
    try:
        with zenoh.open(conf):
            try:
                # All at once, the sender first: it waits for the repliers' tokens.
                sender = subprocess.Popen(
                    [*cmd, "world", *common(access.WORLD), "--scenario", str(scenario_path),
                     "--agents", *map(str, agents), "--rounds", str(rounds), "--warmup", str(warmup),
                     "--max-seconds", str(max_seconds), "--startup-timeout", str(startup_timeout)],
                    cwd=ROOT, stdout=subprocess.PIPE, text=True, env=client_env())
                procs.append(sender)
                for i in agents:
                    procs.append(subprocess.Popen(
                        [*cmd, "agent", *common(access.agent_user(i)), "--agent", str(i), "--dim", str(sc.run.dim)],
                        cwd=ROOT, env=client_env()))
                out, _ = sender.communicate(timeout=startup_timeout + max_seconds + (warmup + 10) * REPLY_TIMEOUT)
            finally:
                for p in procs:
                    stop(p)
    finally:
        access.remove_credentials(folder)
    lines = out.strip().splitlines()
    res = json.loads(lines[-1]) if lines else {"error": f"the sender exited with {sender.returncode} and no result"}
    if "error" in res:
        raise RuntimeError(f"fan-out floor, {scenario_path.name}: {res['error']}")
    res["pids"] = [p.pid for p in procs]  # all stopped by now
    return res


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m bench.rtt")
    sub = p.add_subparsers(dest="role", required=True)
    a_ = sub.add_parser("agent", help="answer each sensing with a command")
    w_ = sub.add_parser("world", help="fan-out rounds; prints JSON")
    for s in (a_, w_):
        add_connect_arg(s)
        s.add_argument("--run", required=True)
    a_.add_argument("--agent", type=int, required=True)
    a_.add_argument("--dim", type=int, default=2)
    w_.add_argument("--scenario", type=Path, required=True)
    w_.add_argument("--agents", type=int, nargs="+", help="default: every agent of the scenario")
    w_.add_argument("--rounds", type=int, default=3000)
    w_.add_argument("--warmup", type=int, default=200)
    w_.add_argument("--max-seconds", type=float, default=10.0, help="stop measuring after this long")
    w_.add_argument("--startup-timeout", type=float, default=60.0)
    a = p.parse_args(argv)
    conf = client_config_from_args(a)
    if a.role == "agent":
        return agent(conf, a.run, a.agent, a.dim)
    sc = load(a.scenario)
    res = world(conf, a.run, sc, a.agents or list(sc.ids), a.rounds, a.warmup, a.max_seconds, a.startup_timeout)
    print(json.dumps(res), flush=True)
    return 1 if "error" in res else 0


if __name__ == "__main__":
    sys.exit(main())
