"""The floor: a zenoh round trip between two processes through one router, with the
messages the lockstep loop sends (a 5-agent Sensing out, a Command back, msgpack-encoded
by `bus.wire`, on publishers set up as the nodes set them up).

`python -m bench.rtt pong --connect E --run R`  echoes a Command for every Sensing;
`python -m bench.rtt ping --connect E --run R --count N`  prints JSON: round trips in µs.
"""

from __future__ import annotations

import argparse
import json
import sys
import threading
import time

import numpy as np
import zenoh

from bus import keys, wire
from bus.session import client_config, publisher


def sensing_payload(n: int = 5, dim: int = 2, neighbours: int = 2) -> bytes:
    rel = np.arange(neighbours * dim, dtype=float).reshape(neighbours, dim) * 0.1
    prox = np.arange(dim, dtype=float).reshape(1, dim)
    none = np.zeros((0, dim))
    return wire.encode(wire.Sensing("world", 1, 0.001, 1, tuple(range(2, 2 + neighbours)), rel,
                                    (2,), prox, none, none, np.zeros(0), none, np.zeros((0, 8))))


def command_payload(dim: int = 2) -> bytes:
    return wire.encode(wire.Command(keys.sender_name(2), 1, 0.001, 1, np.ones(dim)))


def pong(conf: zenoh.Config, run: str) -> int:
    stop = threading.Event()
    with zenoh.open(conf) as session:
        pub = publisher(session, keys.command(run, 2))
        reply = command_payload()

        def on_ping(sample: zenoh.Sample) -> None:
            raw = sample.payload.to_bytes()
            if raw == b"stop":
                stop.set()
                return
            wire.decode(raw, wire.Sensing, 2, "world")
            pub.put(reply)

        sub = session.declare_subscriber(keys.sensing(run, 2), on_ping)
        token = session.liveliness().declare_token(keys.alive_agent(run, 2))
        stop.wait(120.0)
        token.undeclare()
        del sub
    return 0


def ping(conf: zenoh.Config, run: str, count: int, warmup: int = 500) -> int:
    got = threading.Event()
    ready = threading.Event()
    with zenoh.open(conf) as session:
        pub = publisher(session, keys.sensing(run, 2))

        def on_pong(sample: zenoh.Sample) -> None:
            wire.decode(sample.payload.to_bytes(), wire.Command, 2, keys.sender_name(2))
            got.set()

        sub = session.declare_subscriber(keys.all_commands(run), on_pong)
        live = session.liveliness().declare_subscriber(keys.alive_agents(run), lambda s: ready.set(), history=True)
        if not ready.wait(30.0):
            print(json.dumps({"error": "no pong process"}))
            return 1
        time.sleep(0.2)
        payload = sensing_payload()
        rtt = np.empty(count)
        for k in range(warmup + count):
            got.clear()
            t0 = time.perf_counter()
            pub.put(payload)
            if not got.wait(5.0):
                print(json.dumps({"error": f"no reply to ping {k}"}))
                return 1
            if k >= warmup:
                rtt[k - warmup] = time.perf_counter() - t0
        pub.put(b"stop")
        time.sleep(0.1)
        del sub, live
    us = rtt * 1e6
    print(json.dumps({"count": count, "bytes_out": len(payload), "bytes_back": len(command_payload()),
                      "median_us": float(np.median(us)), "p99_us": float(np.percentile(us, 99)),
                      "mean_us": float(us.mean())}))
    return 0


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m bench.rtt")
    p.add_argument("role", choices=["ping", "pong"])
    p.add_argument("--connect", required=True)
    p.add_argument("--run", required=True)
    p.add_argument("--count", type=int, default=5000)
    a = p.parse_args(argv)
    conf = client_config([a.connect])
    return ping(conf, a.run, a.count) if a.role == "ping" else pong(conf, a.run)


if __name__ == "__main__":
    sys.exit(main())
