"""Zenoh configurations and the shared transport flags (as in zenoh-python's examples).

Every process but the router is a client of a router: since zenoh 1.9 a router no longer
relays between peers, and later access control needs every flow to pass a router.
Multicast scouting is always off: endpoints are explicit. The admin space is off (it
would tell any client every key and session of the run). A message larger than
`MAX_MESSAGE` is dropped by the receiving link instead of being reassembled (zenoh's
default is 1 GiB), and shared memory is off so that no message goes around that bound;
the access control of a run is added by `bus.access`. The world and the agents run
zenoh's receiving side on one thread (`RUNTIME`, in the environment their fork server is
started with: `client_env`); routers keep zenoh's own runtimes. Building a configuration
changes nothing in the process (no environment variable).
"""

from __future__ import annotations

import argparse
import json
import os
import threading
from collections.abc import Mapping, Sequence
from pathlib import Path

import zenoh

from formation_swarm.bus.access import UNIX_LINK, authenticate, read_credential
from formation_swarm.bus.limits import MAX_MESSAGE
from formation_swarm.bus.processes import free_port
from formation_swarm.bus.tls import read_bundle, use_tls

# The link protocols of zenoh 1.10 (`zenoh-link`); those with a host:port address first.
_HOST_PORT = ("tcp", "udp", "tls", "quic", "ws")
_OTHER = ("unixsock-stream", "unixpipe", "serial", "vsock")


def check_endpoint(endpoint: str, name: str = "endpoint") -> str:
    """`endpoint` if it is a zenoh locator such as tcp/127.0.0.1:7447, else ValueError with
    one line that says what is wrong (zenoh's own error is a Rust source location)."""
    proto, sep, address = str(endpoint).partition("/")
    if not sep or not address:
        raise ValueError(f"{name}: {endpoint!r} is not an endpoint: expected PROTOCOL/ADDRESS, e.g. tcp/127.0.0.1:7447")
    if proto not in _HOST_PORT + _OTHER:
        raise ValueError(f"{name}: {endpoint!r}: unknown protocol {proto!r} "
                         f"(one of {', '.join(_HOST_PORT + _OTHER)})")
    if proto in _HOST_PORT:
        host, colon, port = address.split("#")[0].rpartition(":")
        if not colon or not host or not port.isdigit() or not 0 <= int(port) <= 65535:
            raise ValueError(f"{name}: {endpoint!r}: expected {proto}/HOST:PORT with a port 0-65535")
    return endpoint


# A client's zenoh runtimes (its ZENOH_RUNTIME variable, RON): receiving, accepting, the
# network tasks and the callbacks on one thread; transmitting on its own, as zenoh has it.
# A message crosses fewer threads: formations of 5 to 50 agents ran 5-20 % faster with it
# in the router too, a few % less without (docs/benchmarks.md, items 23 and 25).
# Transmitting stays apart: a put that waits for room in a queue must not wait on the
# thread that empties it (handed over too, a burst of bad messages stalled a run 5 s).
# Not in a router: there the one thread that reads every link also waits when a link's
# queue is full, and an overloaded 100-agent run in real time stalled until zenoh closed
# the world's link (item 25).
RUNTIME = "(rx: (handover: app), acc: (handover: app), net: (handover: app), app: (worker_threads: 1))"


def client_env(env: Mapping[str, str] | None = None) -> dict[str, str]:
    """The environment for a process that opens zenoh clients on `RUNTIME` (the fork server
    of the world and the agents): `env` (default this process's) with ZENOH_RUNTIME set,
    unless it sets one already (the user's is kept).

    Zenoh reads ZENOH_RUNTIME once, when a process opens its first session, and has no
    configuration key for it; so it is given to the process where that process is started,
    never written into this one's environment: a router opened or a launcher started later
    from this process (a test, a notebook running experiments.run) would run on it too, and
    a router on one handover thread stalls on a flood of messages (item 25).
    """
    out = dict(os.environ if env is None else env)
    if not out.get("ZENOH_RUNTIME"):
        out["ZENOH_RUNTIME"] = RUNTIME
    return out


def _base(mode: str) -> zenoh.Config:
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(mode))
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("transport/link/rx/max_message_size", str(MAX_MESSAGE))
    # Off: a payload zenoh moved into shared memory skips the link's reassembly and with
    # it the bound above (seen with zenoh 1.10); the wire's messages are a few KiB.
    conf.insert_json5("transport/shared_memory/enabled", "false")
    return conf


UNIX_PATH_MAX = 107  # bytes in a unix socket's path (Linux sun_path, less its NUL)


def unix_endpoint(folder: Path, name: str = "router.sock") -> str | None:
    """A `unixsock-stream/` endpoint for a socket in `folder` (private to this user), for
    the processes a router serves on its own machine: fewer copies and wake-ups than TCP
    loopback (docs/benchmarks.md). None when the path is too long for a unix socket."""
    path = str(Path(folder).resolve() / name)
    return f"{UNIX_LINK}/{path}" if len(os.fsencode(path)) <= UNIX_PATH_MAX else None


def client_config(connect: list[str]) -> zenoh.Config:
    if not connect:
        raise ValueError("connect: a client needs at least one router endpoint")
    conf = _base("client")
    conf.insert_json5("connect/endpoints", json.dumps(list(connect)))
    return conf


def router_config(listen: Sequence[str], connect: Sequence[str] = ()) -> zenoh.Config:
    """A router on `listen`; `connect` links it to routers on other hosts."""
    if not listen:
        raise ValueError("listen: a router needs at least one endpoint")
    conf = _base("router")
    conf.insert_json5("listen/endpoints", json.dumps(list(listen)))
    if connect:
        conf.insert_json5("connect/endpoints", json.dumps(list(connect)))
    else:  # zenoh.open would wait 0.5 s for links that scouting might make: there are none
        conf.insert_json5("scouting/delay", "0")
    return conf


def free_tcp_endpoint(host: str = "127.0.0.1") -> str:
    """A TCP endpoint on a port that is free now (for a router this process will host)."""
    return f"tcp/{host}:{free_port(host)}"


def add_connect_arg(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--connect", action="append", required=True, metavar="ENDPOINT",
        help="zenoh router endpoint, e.g. tcp/127.0.0.1:7447 (repeatable)",
    )
    parser.add_argument(
        "--credentials", type=Path, metavar="FILE",
        help="this process's user:password file (0600), written by the launcher into the run folder",
    )
    parser.add_argument(
        "--keys", type=Path, metavar="FILE",
        help="this host's key bundle (0600) for tls/ endpoints (formation keys init)",
    )


def client_config_from_args(a: argparse.Namespace) -> zenoh.Config:
    """The client configuration of `--connect`, `--credentials` and `--keys` (OSError,
    ValueError)."""
    conf = client_config(a.connect)
    if a.credentials is not None:
        authenticate(conf, read_credential(a.credentials))
    if a.keys is not None:
        use_tls(conf, read_bundle(a.keys))
    return conf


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


def _matching(entity) -> bool:
    status = entity.matching_status  # zenoh 1.10 gives a MatchingStatus (its stub says bool)
    return bool(getattr(status, "matching", status))


def wait_matched(entity, timeout: float) -> bool:
    """Whether `entity`, a publisher or a querier, has a match on the bus within `timeout`
    s: a subscriber of its key, a queryable. The answer is zenoh's (its matching listener,
    which also reports a match that is there already), not a guess after a sleep: a put or
    a query sent before it would find nobody, and be lost."""
    matched = threading.Event()
    listener = entity.declare_matching_listener(lambda status: matched.set() if status.matching else None)
    try:
        return matched.is_set() or _matching(entity) or matched.wait(max(0.0, timeout))
    finally:
        listener.undeclare()
