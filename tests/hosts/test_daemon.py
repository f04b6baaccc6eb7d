"""`formation host` refuses a start it cannot trust before it touches anything."""

import dataclasses
import hashlib

import pytest

from formation_swarm.bus import wire
from formation_swarm.hosts.daemon import UNIX_PATH_MAX, Host, agent_args, relay_endpoint
from formation_swarm.scenario import dumps, load, registry as laws
from tests.conftest import SCENARIOS


def _start(text: str, sha256: str | None = None, agents=(2,), run: str = "r1") -> wire.HostStart:
    digest = sha256 or hashlib.sha256(text.encode()).hexdigest()
    law = laws.get("eq7")  # paper-fig4's
    return wire.HostStart("launcher", 1, 0.0, run, text, digest, tuple(agents), 0, "lockstep", 5.0, "WARNING", 0.05, "",
                          law.name, law.dist, law.version)


@pytest.fixture
def host(tmp_path):
    return Host("a", tmp_path / "work", "tcp/127.0.0.1:7447")


def test_a_scenario_that_does_not_match_its_hash_is_refused(host, tmp_path):
    text = dumps(load(SCENARIOS / "paper-fig4.toml"))
    with pytest.raises(ValueError, match="does not match its hash"):
        host.start(None, _start(text, sha256="0" * 64))
    assert not (tmp_path / "work").exists()


def test_a_bad_scenario_or_an_unknown_agent_is_refused(host, tmp_path):
    with pytest.raises(ValueError, match="run r1: scenario: "):
        host.start(None, _start("[run]\nname = 3\n"))
    with pytest.raises(ValueError, match=r"no agent\(s\) \[9\] in the scenario"):
        host.start(None, _start(dumps(load(SCENARIOS / "paper-fig4.toml")), agents=(2, 9)))
    assert not (tmp_path / "work").exists() and host.runs == {}


@pytest.mark.parametrize("run", ["..", "a/b", "", "x" * 65, "r.1"])
def test_a_run_id_that_is_not_one_folder_name_is_refused(host, tmp_path, run):
    with pytest.raises(ValueError, match="run id"):
        host.start(None, _start(dumps(load(SCENARIOS / "paper-fig4.toml")), run=run))
    assert not (tmp_path / "work").exists() and not (tmp_path / "scenario.toml").exists()


def test_a_bad_mode_or_timeout_is_refused(host):
    text = dumps(load(SCENARIOS / "paper-fig4.toml"))
    good = _start(text)
    for bad, reason in ((dataclasses.replace(good, mode="--restart"), "mode"),
                        (dataclasses.replace(good, startup_timeout=0.0), "startup-timeout"),
                        (dataclasses.replace(good, restart=-1), "restart")):
        with pytest.raises(ValueError, match=reason):
            host.start(None, bad)
    assert host.runs == {}


def test_the_relay_is_a_unix_socket_in_the_work_folders_secrets_and_a_too_long_path_is_refused(tmp_path):
    assert relay_endpoint(tmp_path) == f"unixsock-stream/{tmp_path}/secrets/relay.sock"
    deep = tmp_path / ("d" * (UNIX_PATH_MAX - len(str(tmp_path))))
    with pytest.raises(ValueError, match=r"--work .*: too long for the unix socket"):
        relay_endpoint(deep)


def test_a_hosted_agent_gets_the_runs_options_as_a_local_one_does(tmp_path):
    import argparse

    from formation_swarm.bus.lifecycle import add_launcher_arg
    from formation_swarm.bus.session import add_connect_arg
    from formation_swarm.scenario.modes import AGENT_OPTIONS, add_option_args, options_from_args

    msg = dataclasses.replace(_start("x"), log_level="WARNING", command_max_age=0.2, stream="rerun+http://h:9876/proxy",
                              restart=2)
    args = agent_args(msg, 3, tmp_path, "tcp/127.0.0.1:7447", 4242)
    p = argparse.ArgumentParser()
    for flag in ("--scenario", "--scenario-sha256", "--id", "--run-id", "--run-dir", "--restart"):
        p.add_argument(flag)
    add_option_args(p, AGENT_OPTIONS)
    add_connect_arg(p)
    add_launcher_arg(p)
    parsed = p.parse_args(args)
    assert parsed.launcher_pid == 4242  # it dies with the daemon that started it
    opts = options_from_args(parsed)
    assert (opts.log_level, opts.command_max_age, opts.stream) == ("WARNING", 0.2, "rerun+http://h:9876/proxy")


def test_a_start_for_another_version_of_the_law_or_one_not_installed_is_refused_naming_it(host, tmp_path):
    good = _start(dumps(load(SCENARIOS / "paper-fig4.toml")))
    own = laws.get("eq7").version
    with pytest.raises(ValueError, match=rf"law eq7 is formation-swarm {own} here, the run's is formation-swarm 9\.9"):
        host.start(None, dataclasses.replace(good, law_version="9.9"))
    with pytest.raises(ValueError, match=r"law mine \(formation-mine 1\.0\) is not usable here: no installed law"):
        host.check_law(wire.HostCheck("launcher", 1, 0.0, "r1", "mine", "formation-mine", "1.0"))
    with pytest.raises(ValueError, match="the scenario's law is eq7, the request's eq6"):
        host.start(None, dataclasses.replace(good, law="eq6"))
    assert not (tmp_path / "work").exists() and host.runs == {}
