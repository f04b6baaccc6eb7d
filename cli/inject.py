"""`formation fault RUN_DIR KIND ...`: inject a fault into a running swarm by publishing it
on the run's control key. The world validates it, gives it an absolute start (`--in`
seconds after its next step) and announces it; the agents apply comm faults, the world
sensing faults, and the launcher kills (launcher/actions.py).
"""

from __future__ import annotations

import json
import sys
import threading
import time
from pathlib import Path
from typing import TextIO

import zenoh

from formation_swarm.bus import keys, wire
from formation_swarm.bus.session import wait_matched
from formation_swarm.cli.running import join
from formation_swarm.rundir.folder import read_run
from formation_swarm.scenario import FAULT_KINDS, LAYERS, ScenarioError, check_fault, load, parse_fault


def add_arguments(p) -> None:
    p.add_argument("run_dir", type=Path, help="the folder of a running `formation run`")
    p.add_argument("kind", choices=FAULT_KINDS)
    p.add_argument("--in", dest="after", type=float, default=0.0, metavar="S",
                   help="start this many simulated seconds after the world's next step (default 0)")
    p.add_argument("--duration", type=float, metavar="S", help="simulated seconds (a kill without --restart: forever)")
    p.add_argument("--link", type=int, nargs=2, metavar=("I", "J"), help="drop-link: agent I loses what comes from J")
    p.add_argument("--layer", choices=LAYERS, help="drop-link, partition: comm, sensing or both (default both)")
    p.add_argument("--directed", action="store_true", help="drop-link: one way only (I loses J)")
    p.add_argument("--links", type=int, nargs=2, action="append", metavar=("I", "J"),
                   help="loss, delay: a link (repeatable; default every link)")
    p.add_argument("--probability", type=float, help="loss: probability that a message is lost")
    p.add_argument("--seconds", type=float, help="delay: how much later messages arrive")
    p.add_argument("--commands", action="store_true",
                   help="delay: hold the agents' commands to the world too (wall seconds; a slow link to the world)")
    p.add_argument("--agent", type=int, help="kill: the agent")
    p.add_argument("--restart", action="store_true", help="kill: start a fresh process after --duration")
    p.add_argument("--agents", type=int, nargs="+", help="partition: the agents cut off from the rest")
    p.add_argument("--timeout", type=float, default=10.0, metavar="S", help="seconds to wait for the world to accept it")


def table_from_args(a) -> dict:
    t: dict = {"kind": a.kind, "at": a.after}
    for name in ("duration", "layer", "probability", "seconds", "agent"):
        if getattr(a, name) is not None:
            t[name] = getattr(a, name)
    if a.link:
        t["link"] = list(a.link)
    if a.links:
        t["links"] = [list(x) for x in a.links]
    if a.agents:
        t["agents"] = list(a.agents)
    if a.directed:
        t["directed"] = True
    if a.restart:
        t["restart"] = True
    if a.commands:
        t["commands"] = True
    return t


def inject(run_dir: Path, table: dict, timeout: float = 10.0, stream: TextIO = sys.stdout) -> int:
    """Validate `table` against the run's scenario, publish it, wait for the world's notice."""
    info = read_run(run_dir)  # UserError: not a run folder
    sc = load(info.scenario_path)  # ScenarioError: e.g. the file is gone
    try:
        fault = parse_fault(table, "fault")
        check_fault(fault, "fault", set(sc.ids))
    except ScenarioError as exc:  # the CLI prints it in one line, exit code 2
        raise ScenarioError(f"{run_dir}: {exc}") from None
    run_id = info.run_id
    got: list[wire.FaultNotice] = []
    accepted = threading.Event()

    def on_notice(sample: zenoh.Sample) -> None:
        try:
            msg = wire.decode(sample.payload.to_bytes(), wire.FaultNotice, sc.run.dim, "world")
        except wire.WireError:
            return
        if msg.phase == "added":
            got.append(msg)
            accepted.set()

    with join(info) as session:  # NotRunning: a fault to a run that is not running
        deadline = time.monotonic() + timeout
        # Declared before the request leaves on the same link (zenoh sends a session's
        # declarations no later than its data after them), so the router holds this
        # subscription before it routes the request, and the world's answer to it.
        sub = session.declare_subscriber(keys.faults(run_id), on_notice)
        pub = session.declare_publisher(keys.control_fault(run_id))
        # The world's subscriber to requests, as the bus reports it: a request put before
        # the world subscribes (while it starts) would reach nobody.
        if wait_matched(pub, timeout):
            pub.put(wire.encode(wire.FaultRequest("formation-fault", 1, 0.0, fault)))
            accepted.wait(max(0.0, deadline - time.monotonic()))
        pub.undeclare()
        sub.undeclare()
    if not got:
        print(f"error: {run_dir}: the world did not accept the fault within {timeout:g} s "
              f"(is the run still going?)", file=sys.stderr)
        return 1
    msg = got[0]
    stream.write(f"fault #{msg.index} added at step {msg.step}: {json.dumps(msg.fault.as_table())}\n")
    return 0
