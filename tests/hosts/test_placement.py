"""`formation run --place`: every malformed value is refused in one line with exit 2
before anything starts, and a host that does not answer fails the run in one line that
names it, with exit 1 and nothing left running."""

import dataclasses
import io
import signal
import subprocess
import sys
import time
import types

import pytest

from formation_swarm.bus.session import free_tcp_endpoint
from formation_swarm.cli.main import main
from formation_swarm.hosts.placement import Hosts, PlacementError, parse_places
from formation_swarm.scenario.modes import RunOptions
from tests.conftest import ROOT, SCENARIOS, not_warnings, run_pids, variant

IDS = (1, 2, 3, 4, 5)


def test_places_map_hosts_to_their_agents():
    assert parse_places(["a=2,3", "b-2=4", "c_3=5, 1"], IDS) == {"a": (2, 3), "b-2": (4,), "c_3": (5, 1)}
    assert parse_places([], IDS) == {}


@pytest.mark.parametrize("value, reason", [
    ("a", "expected NAME=ID,ID"),
    ("a:2", "expected NAME=ID,ID"),
    ("=2", "host name"),
    ("a/b=2", "host name"),
    ("a*=2", "host name"),
    ("a=", "agent ids separated by commas"),
    ("a=2,", "agent ids separated by commas"),
    ("a=x", "agent ids separated by commas"),
    ("a=-1", "agent ids separated by commas"),
    ("a=2.5", "agent ids separated by commas"),
    ("a=9", "no agent 9 in the scenario"),
    ("a=2,2", "agent 2 is placed twice"),
])
def test_a_malformed_place_is_refused(value, reason):
    with pytest.raises(ValueError, match=reason):
        parse_places([value], IDS)


def test_an_agent_or_a_host_placed_twice_is_refused():
    with pytest.raises(ValueError, match=r"agent 3 is placed twice \(also on a\)"):
        parse_places(["a=2,3", "b=3"], IDS)
    with pytest.raises(ValueError, match="host a is placed twice"):
        parse_places(["a=2", "a=3"], IDS)


@pytest.mark.parametrize("places", [["a"], ["a=9"], ["a=2", "b=2"], ["a=2", "a=3"], ["=1"], ["a=1;2"]])
def test_formation_run_refuses_a_bad_place_with_exit_2_before_anything_starts(tmp_path, capsys, places):
    out = tmp_path / "run"
    args = ["run", str(SCENARIOS / "paper-fig4.toml"), "--out", str(out), "--listen", "tcp/127.0.0.1:7447"]
    for p in places:
        args += ["--place", p]
    assert main(args) == 2
    err = [line for line in capsys.readouterr().err.splitlines() if not line.startswith("warning: ")]
    assert len(err) == 1 and err[0].startswith("error: --place "), err
    assert not out.exists()


def test_a_place_needs_an_endpoint_the_hosts_can_reach(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["run", str(SCENARIOS / "paper-fig4.toml"), "--out", str(out), "--place", "a=2"]) == 2
    err = [line for line in capsys.readouterr().err.splitlines() if not line.startswith("warning: ")]
    assert err == ["error: --place: give the router an endpoint the hosts connect to, with --listen ENDPOINT"]
    assert not out.exists()


def test_a_host_that_does_not_answer_fails_the_run_naming_it(tmp_path):
    scenario = variant(SCENARIOS / "paper-fig4.toml", tmp_path / "short.toml", duration="0.2")
    run_dir = tmp_path / "run"
    proc = subprocess.run([sys.executable, "-m", "formation_swarm", "run", str(scenario), "--out", str(run_dir),
                           "--listen", free_tcp_endpoint(), "--place", "ghost=2,3", "--startup-timeout", "1"],
                          cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 1, proc.stderr
    err = not_warnings(proc.stderr)
    assert len(err) == 1 and err[0].startswith("error: host(s) ghost did not answer within 1 s"), proc.stderr
    assert run_pids(run_dir) == {}  # nothing was started


class _Declared:
    def undeclare(self):
        pass


class _Querier(_Declared):
    """A querier whose key has a queryable: its matching listener says so when declared, as zenoh's does."""

    matching_status = types.SimpleNamespace(matching=True)

    def declare_matching_listener(self, callback):
        callback(self.matching_status)
        return _Declared()


class _FakeSession:
    """Enough of a zenoh session for `Hosts`: every request is answered by `repliers`."""

    def __init__(self, repliers):
        self.repliers = repliers

    def liveliness(self):
        return self

    def declare_token(self, key):
        return _Declared()

    def declare_subscriber(self, key, handler, history=False):
        return _Declared()

    def declare_querier(self, key):
        return _Querier()

    def get(self, key, payload, timeout, consolidation):
        return [types.SimpleNamespace(replier_id=r, ok=None, err=types.SimpleNamespace(
            payload=types.SimpleNamespace(to_string=lambda: "run r1: not on host a"))) for r in self.repliers]


def test_two_daemons_answering_to_one_name_are_refused():
    hosts = Hosts(_FakeSession(["zid-1", "zid-2"]), "r1", {"a": (2,)}, "[run]\n", RunOptions(), io.StringIO())
    hosts.present.add("a")
    with pytest.raises(PlacementError, match=r"^host a: 2 daemons answer to this name \(give each machine"):
        hosts.wait(1.0)
    with pytest.raises(PlacementError, match="2 daemons answer"):
        hosts.start(2)
    one = Hosts(_FakeSession(["zid-1"]), "r1", {"a": (2,)}, "[run]\n", RunOptions(), io.StringIO())
    one.present.add("a")
    one.wait(1.0)  # one daemon: its error answer ("no such run yet") is the sign of life


def test_ctrl_c_while_waiting_for_hosts_ends_the_wait(tmp_path):
    scenario = variant(SCENARIOS / "paper-fig4.toml", tmp_path / "short.toml", duration="0.2")
    proc = subprocess.Popen([sys.executable, "-m", "formation_swarm", "run", str(scenario), "--out", str(tmp_path / "run"),
                             "--listen", free_tcp_endpoint(), "--place", "ghost=2", "--startup-timeout", "120"],
                            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 60
        while not (tmp_path / "run" / "scenario.toml").exists() and time.monotonic() < deadline:
            time.sleep(0.05)
        time.sleep(0.5)  # the router is up and the wait has begun
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 130, err
    assert not_warnings(err) == ["error: interrupted while waiting for host(s) ghost"], err


class _Bridge(_FakeSession):
    """A session whose requests a real `formation host` (`launcher.host.Host`) answers in-process."""

    def __init__(self, host):
        self.host = host

    def get(self, key, payload, timeout, consolidation):
        replies = []

        def ok(_key, data):
            replies.append(types.SimpleNamespace(replier_id="zid-1", err=None,
                                                 ok=types.SimpleNamespace(payload=types.SimpleNamespace(
                                                     to_bytes=lambda: data))))

        def err(text):
            replies.append(types.SimpleNamespace(replier_id="zid-1", ok=None,
                                                 err=types.SimpleNamespace(payload=types.SimpleNamespace(
                                                     to_string=lambda: text))))

        self.host.handle(None, types.SimpleNamespace(payload=types.SimpleNamespace(to_bytes=lambda: payload),
                                                     key_expr=key, reply=ok, reply_err=err))
        return replies


def test_a_host_without_the_runs_law_or_with_another_version_fails_the_run_naming_both(tmp_path):
    from formation_swarm.hosts.daemon import Host
    from formation_swarm.scenario import registry as laws

    host = Host("b", tmp_path / "work", "tcp/127.0.0.1:7447")
    eq7 = laws.get("eq7")
    for law, reason in ((dataclasses.replace(eq7, version="9.9"),
                         rf"^host b: run r1: law eq7 is formation-swarm {eq7.version} here, the run's is "
                         r"formation-swarm 9\.9$"),
                        (dataclasses.replace(eq7, name="mine", dist="formation-mine"),
                         r"^host b: run r1: law mine \(formation-mine .*\) is not usable here: no installed law 'mine'")):
        hosts = Hosts(_Bridge(host), "r1", {"b": (2,)}, "[run]\n", RunOptions(), io.StringIO(), law)
        hosts.present.add("b")
        with pytest.raises(PlacementError, match=reason):
            hosts.wait(1.0)  # what `formation run --place` does before it starts the world or any agent
    same = Hosts(_Bridge(host), "r1", {"b": (2,)}, "[run]\n", RunOptions(), io.StringIO(), eq7)
    same.present.add("b")
    same.wait(1.0)
    assert host.runs == {} and not (tmp_path / "work" / "r1").exists()
