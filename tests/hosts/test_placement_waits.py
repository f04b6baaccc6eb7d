"""The launcher's side of the hosts (`hosts.placement.Hosts`) waits on the bus's answers: a
host's token (its liveliness subscriber), its queryable (a querier's matching status), its
loss; never a sleep between requests that find nobody.

A router and a stand-in for a host daemon's session live in this test process; endpoints
are explicit TCP ports, multicast off.
"""

from __future__ import annotations

import io
import threading
import time

import pytest
import zenoh

from formation_swarm.bus import keys, wire
from formation_swarm.bus.session import client_config, free_tcp_endpoint, router_config
from formation_swarm.hosts import placement
from formation_swarm.hosts.placement import Hosts, PlacementError
from formation_swarm.scenario.modes import RunOptions


@pytest.fixture
def router():
    endpoint = free_tcp_endpoint()
    with zenoh.open(router_config([endpoint])) as session:
        yield endpoint, session


class _Daemon:
    """A host daemon's session: its token, and `late` s later its queryable (as right after
    the routers link up), which answers every request as a daemon that has no such run."""

    def __init__(self, endpoint: str, name: str, late: float | None):
        self.session = zenoh.open(client_config([endpoint]))
        self.name = name
        self.asked = 0
        self.token = self.session.liveliness().declare_token(keys.host_alive(name))
        self.queryable = None
        self.timer = threading.Timer(late, self._serve) if late is not None else None
        if self.timer:
            self.timer.start()

    def _serve(self) -> None:
        self.queryable = self.session.declare_queryable(keys.host_request(self.name), self._on_query)

    def _on_query(self, query: zenoh.Query) -> None:
        self.asked += 1
        query.reply_err("run r1: not on this host")

    def close(self) -> None:
        if self.timer:
            self.timer.cancel()
            self.timer.join()
        self.session.close()


def _hosts(session) -> Hosts:
    return Hosts(session, "r1", {"a": (2,)}, "[run]\n", RunOptions(), io.StringIO())


def test_a_host_whose_queryable_comes_after_its_token_is_asked_once_it_is_there(router):
    endpoint, session = router
    hosts = _hosts(session)
    daemon = _Daemon(endpoint, "a", late=0.5)
    try:
        t0 = time.monotonic()
        hosts.wait(10.0)
        assert 0.4 < time.monotonic() - t0 < 5.0
        assert daemon.asked == 1  # asked when the bus reported its queryable, not before and again
        with pytest.raises(PlacementError, match=r"^host a: run r1: not on this host$"):
            hosts._ask("a", b"x", 5.0, wire.ProcessState)  # its answer, at once
        assert daemon.asked == 2
    finally:
        hosts.close()
        daemon.close()


def test_a_host_that_never_serves_fails_after_the_timeout_and_one_that_goes_at_once(router, monkeypatch):
    endpoint, session = router
    monkeypatch.setattr(placement, "REQUEST_TIMEOUT", 1.0)
    hosts = _hosts(session)
    daemon = _Daemon(endpoint, "a", late=None)  # its token, never its queryable
    try:
        t0 = time.monotonic()
        with pytest.raises(PlacementError, match=r"^host a did not answer within 1 s$"):
            hosts.wait(0.5)
        assert time.monotonic() - t0 < 4.0
        # A request waiting for it ends when its token goes, not at its timeout.
        threading.Timer(0.3, daemon.token.undeclare).start()
        t0 = time.monotonic()
        with pytest.raises(PlacementError, match=r"^host a did not answer within 30 s$"):
            hosts._ask("a", b"x", 30.0, wire.ProcessState)
        assert time.monotonic() - t0 < 5.0
        assert hosts.lost == {"a": "host a is gone"}
    finally:
        hosts.close()
        daemon.close()


def test_waiting_for_hosts_wakes_on_a_token_and_on_the_stop_flag(router):
    endpoint, session = router
    hosts = _hosts(session)
    stop = threading.Event()
    try:
        threading.Timer(0.3, stop.set).start()
        t0 = time.monotonic()
        with pytest.raises(PlacementError, match=r"^interrupted while waiting for host\(s\) a$"):
            hosts.wait(30.0, stop=stop.is_set)
        assert time.monotonic() - t0 < 3.0
        daemon = _Daemon(endpoint, "a", late=0.0)
        try:
            hosts.wait(10.0)
            assert daemon.asked == 1
        finally:
            daemon.close()
    finally:
        hosts.close()
    nobody = Hosts(session, "r1", {"b": (3,)}, "[run]\n", RunOptions(), io.StringIO())
    try:
        with pytest.raises(PlacementError, match=r"^host\(s\) b did not answer within 0.2 s"):
            nobody.wait(0.2)
    finally:
        nobody.close()
