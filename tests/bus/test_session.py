"""Building a zenoh configuration changes nothing in the process: ZENOH_RUNTIME reaches the
world and the agents through the environment they are started with (`client_env`), never
through this process's, which a router opened or a launcher started from here later would
inherit (a router on the clients' one handover thread stalls on a flood of messages)."""

import argparse
import os

import pytest
import zenoh

from formation_swarm.bus import session


@pytest.mark.parametrize("preset", [None, "", session.RUNTIME, "(app: (worker_threads: 2))"])
def test_building_configs_leaves_the_environment_as_it_was(monkeypatch, preset):
    if preset is None:
        monkeypatch.delenv("ZENOH_RUNTIME", raising=False)
    else:
        monkeypatch.setenv("ZENOH_RUNTIME", preset)
    before = dict(os.environ)
    session.client_config(["tcp/127.0.0.1:7447"])
    session.router_config(["tcp/127.0.0.1:7447"])
    session.router_config(["tcp/127.0.0.1:7448"], ["tcp/127.0.0.1:7447"])
    session.client_config_from_args(argparse.Namespace(connect=["tcp/127.0.0.1:7447"], credentials=None, keys=None))
    session.client_env()
    assert dict(os.environ) == before


def test_a_process_that_opened_a_client_leaves_no_runtime_for_what_it_starts(monkeypatch):
    """The bug of 965ee2f: a test or a notebook opened a client, and the launcher it then
    started ran its router on the clients' runtime."""
    monkeypatch.delenv("ZENOH_RUNTIME", raising=False)
    endpoint = session.free_tcp_endpoint()
    with zenoh.open(session.router_config([endpoint])), zenoh.open(session.client_config([endpoint])):
        assert "ZENOH_RUNTIME" not in os.environ
