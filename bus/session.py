"""Zenoh configurations and the shared transport flags (as in zenoh-python's examples).

Every process but the router is a client of a router: since zenoh 1.9 a router no longer
relays between peers, and later access control needs every flow to pass a router.
Multicast scouting is always off: endpoints are explicit.
"""

from __future__ import annotations

import argparse
import json
import socket

import zenoh


def _base(mode: str) -> zenoh.Config:
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(mode))
    conf.insert_json5("scouting/multicast/enabled", "false")
    return conf


def client_config(connect: list[str]) -> zenoh.Config:
    if not connect:
        raise ValueError("connect: a client needs at least one router endpoint")
    conf = _base("client")
    conf.insert_json5("connect/endpoints", json.dumps(list(connect)))
    return conf


def router_config(listen: list[str], connect: list[str] = ()) -> zenoh.Config:
    """A router on `listen`; `connect` links it to routers on other hosts."""
    if not listen:
        raise ValueError("listen: a router needs at least one endpoint")
    conf = _base("router")
    conf.insert_json5("listen/endpoints", json.dumps(list(listen)))
    if connect:
        conf.insert_json5("connect/endpoints", json.dumps(list(connect)))
    conf.insert_json5("adminspace/enabled", "true")
    return conf


def free_tcp_endpoint(host: str = "127.0.0.1") -> str:
    """A TCP endpoint on a port that is free now (for a router this process will host)."""
    with socket.socket() as sock:
        sock.bind((host, 0))
        return f"tcp/{host}:{sock.getsockname()[1]}"


def add_connect_arg(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--connect", action="append", required=True, metavar="ENDPOINT",
        help="zenoh router endpoint, e.g. tcp/127.0.0.1:7447 (repeatable)",
    )


def publisher(session: zenoh.Session, key: str, drop_when_congested: bool = False) -> zenoh.Publisher:
    """A publisher for lockstep traffic: reliable, never dropped under congestion.

    With `drop_when_congested` (the world's sensing), a message that finds a link's queue
    full is dropped instead of blocking: a router blocked on the full queue of one link
    (another host's, cut off) would hold every message behind it, the local agents' too.
    Under lockstep a queue holds at most a step's messages, so nothing is dropped unless a
    link is down; the agent beyond it misses that step, and the step deadline covers it.

    Not `express`: an express put writes to the socket before it returns (about 26 µs of
    the caller's time here), a plain put queues for zenoh's transmit task (about 1.5 µs) and
    back-to-back puts (the world's sensing fan-out) share a batch. Zenoh 1.10 sends a batch
    as soon as the task runs, so the round trip is the same (docs/benchmarks.md).
    """
    return session.declare_publisher(
        key, congestion_control=zenoh.CongestionControl.DROP if drop_when_congested else zenoh.CongestionControl.BLOCK,
        express=False,
    )

