"""One swarm over several hosts: network namespaces that the test makes (tests/netns.py),
the launcher in one, a `formation host` daemon in each of the others, linked only by
their veth pairs. The daemons serve one run after another through the whole module."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from formation_swarm import recording
from formation_swarm.bus import access
from formation_swarm.core.reference import run_reference
from formation_swarm.recording.read import read_text_log, read_trajectories
from formation_swarm.rundir.summary import DEGRADED_EXIT
from formation_swarm.scenario import load
from tests.conftest import ROOT, SCENARIOS, grab_session, pid_alive, run_pids, variant
from tests.netns import PORT, HostDaemon, Net, NsLauncher, can_make_namespaces, wait_until

pytestmark = pytest.mark.skipif(can_make_namespaces() is not None, reason=str(can_make_namespaces()))

HOSTS = ["a", "b"]


def _keys(*args) -> None:
    out = subprocess.run([sys.executable, "-m", "formation_swarm", "keys", *map(str, args)], cwd=ROOT,
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr


@pytest.fixture(scope="module")
def net(tmp_path_factory):
    """The namespaces, the swarm's authority (`keys/`, with the launcher's bundle) and one
    daemon per host, linked over mutual TLS."""
    work = tmp_path_factory.mktemp("hosts")
    keys = work / "keys"
    _keys("init", "--dir", keys, "--name", "launcher")
    for h in HOSTS:
        _keys("issue", h, "--out", keys / f"{h}.json", "--dir", keys)
    n = Net(HOSTS)
    daemons: dict[str, HostDaemon] = {}
    try:
        for h in HOSTS:
            daemons[h] = HostDaemon(n, h, work, keys=keys / f"{h}.json")
        n.daemons, n.work, n.keys = daemons, work, keys
        yield n
    finally:
        for d in daemons.values():
            d.stop()
        n.close()


@pytest.fixture
def hosts(net):
    """The module's namespaces, with every daemon running (a test may have killed one)."""
    for d in net.daemons.values():
        if d.proc.poll() is not None:
            d.start(net.work)
    return net


@pytest.fixture
def started(hosts):
    launched: list[NsLauncher] = []

    def start(args, run_dir):
        lz = NsLauncher(hosts, args, run_dir)
        launched.append(lz)
        return lz

    yield start
    for lz in launched:
        lz.cleanup()
        for pid in run_pids(lz.run_dir).values():  # by pid, whichever namespace it is in
            if pid_alive(pid):
                os.kill(pid, signal.SIGKILL)


def _run_args(net: Net, scenario, run_dir, *extra: str) -> list[str]:
    # Mutual TLS on the test's veth links, with the swarm's authority beside the launcher's
    # bundle: the run's credentials and access rules hold as on one machine (docs/security.md).
    return ["run", str(scenario), "--out", str(run_dir), *net.launcher_listen("tls"), "--keys",
            str(net.keys / "launcher.json"), "--startup-timeout", "30", *extra]


def _stepping(tmp_path, hosts, started, duration: str, *extra: str):
    """Fig. 4 for `duration` s with `extra` flags (the placement), once the world steps:
    (its launcher, its run folder)."""
    scenario = variant(SCENARIOS / "paper-fig4.toml", tmp_path / "fig4.toml", duration=duration)
    run_dir = tmp_path / "run"
    lz = started(_run_args(hosts, scenario, run_dir, *extra), run_dir)
    wait_until(lambda: "agents ready" in _read(run_dir / "world.log") or lz.proc.poll() is not None, 60,
               "the world to start stepping")
    return lz, run_dir


def _only_daemons_left(net: Net) -> dict[str, list[int]]:
    """Processes in the namespaces other than the host daemons and their fork servers
    (hosts/forkserver.py), which live as long as their daemon."""
    daemons = {d.proc.pid for d in net.daemons.values()}
    daemons |= {pid for ns in net.ns.values() for pid in net.pids(ns) if _parent(pid) in daemons
                and b"hosts.forkserver" in _cmdline(pid)}
    spaces = {"L": net.launcher_ns, **net.ns}
    return {k: p for k, ns in spaces.items() if (p := [x for x in net.pids(ns) if x not in daemons])}


def _parent(pid: int) -> int | None:
    try:
        return int(next(ln for ln in Path(f"/proc/{pid}/status").read_text().splitlines()
                        if ln.startswith("PPid:")).split()[1])
    except OSError:
        return None


def _cmdline(pid: int) -> bytes:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes()
    except OSError:
        return b""


def test_three_namespaces_give_the_single_host_trajectories(tmp_path, hosts, started):
    scenario = variant(SCENARIOS / "paper-fig4.toml", tmp_path / "fig4.toml", duration="1.5")
    run_dir = tmp_path / "run"
    lz = started(_run_args(hosts, scenario, run_dir, "--place", "a=2,3", "--place", "b=4,5"), run_dir)
    # Where each agent runs, read while they run: /proc/<pid>/ns/net against the namespace.
    wait_until(lambda: len(run_pids(run_dir)) == 6 or lz.proc.poll() is not None, 60, "every process started")
    where = {}
    for role, pid in run_pids(run_dir).items():
        try:
            where[role] = os.stat(f"/proc/{pid}/ns/net").st_ino
        except OSError:
            where[role] = None
    out = lz.wait(120)
    assert out.returncode == 0, out.stderr[-3000:]
    placed = {"world": "L", "agent-1": "L", "agent-2": "a", "agent-3": "a", "agent-4": "b", "agent-5": "b"}
    spaces = {"L": hosts.launcher_ns, **hosts.ns}
    assert where == {role: hosts.inode(spaces[k]) for role, k in placed.items()}
    summary = json.loads((run_dir / "summary.json").read_text())
    assert {r: p["host"] for r, p in summary["processes"].items()} == {
        r: ("local" if k == "L" else k) for r, k in placed.items()}
    assert summary["status"] == "completed" and summary["merge"]["ok"]
    assert summary["hosts"]["b"]["status"] == "ok" and "agent_4.rrd" in summary["hosts"]["b"]["files"]
    assert (run_dir / "agent_4.rrd").stat().st_mode & 0o777 == 0o640  # a host's file, as the launcher's own
    tr = read_trajectories(run_dir)
    np.testing.assert_allclose(tr.s, run_reference(load(scenario)).s, rtol=0, atol=1e-9)
    assert not _only_daemons_left(hosts)
    assert "released" in hosts.daemons["a"].log()  # the host keeps nothing of a finished run
    assert [p.name for p in (hosts.work / "work-a").iterdir()] == ["secrets"]  # the relay socket and its dictionary only
    assert not list((hosts.work / "work-a" / "secrets").glob("run-*.sock"))  # the run's router's socket is gone


def test_a_hosts_run_router_holds_its_agents_and_closes_anyone_else_with_their_credentials(tmp_path, hosts, started):
    """The run's router on host a is a unix socket in the daemon's 0700 secrets folder, and
    its session guard keeps one session per process the daemon's fork server forked: a
    session opened with agent 2's own credential from elsewhere is closed, agent 2 is not."""
    lz, run_dir = _stepping(tmp_path, hosts, started, "60.0", "--place", "a=2")
    run = json.loads((run_dir / "run.json").read_text())["run_id"]
    secrets = hosts.work / "work-a" / "secrets"
    (sock,) = secrets.glob("run-*.sock")
    assert secrets.stat().st_mode & 0o777 == 0o700
    cred = access.read_credential(access.credential_path(hosts.work / "work-a" / run, "agent-2"))
    grabbed = [grab_session([f"unixsock-stream/{sock}"], cred) for _ in range(3)]
    try:
        for _session, closed, _listener in grabbed:
            assert closed.wait(10), "a session beyond agent 2's own process stayed open"
    finally:  # an open session would hold the test process at its exit
        for session, _closed, _listener in grabbed:
            if session is not None:
                session.close()
    time.sleep(0.5)
    lz.proc.send_signal(signal.SIGINT)
    out = lz.wait(60)
    assert out.returncode == 130, out.stderr[-3000:]
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["faults"]["deaths"] == 0 and summary["status"] == "interrupted", summary["faults"]
    assert "sessions closed on its router" in hosts.daemons["a"].log()


def test_a_link_cut_and_a_kill_fault_on_other_hosts_are_survived(tmp_path, hosts, started):
    # Long enough in wall time for the agents beyond the cut to answer again after the link
    # returns (2-3 s here) before the world ends: the late ones do not slow the world down.
    lz, run_dir = _stepping(tmp_path, hosts, started, "8.0", "--place", "a=3", "--place", "b=4,5",
                            "--step-deadline", "0.3")
    # `formation fault` on the launcher's machine kills agent 3 on host a.
    fault = subprocess.run([*hosts.exec_prefix(hosts.launcher_ns), sys.executable, "-m", "formation_swarm", "fault",
                            str(run_dir), "kill", "--agent", "3"],
                           cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert fault.returncode == 0, fault.stderr
    hosts.link("b", up=False)
    try:
        time.sleep(1.0)
    finally:
        hosts.link("b", up=True)
    out = lz.wait(120)
    # Survived, and not a plain `completed`: deadlines were missed and agent 3 is gone for good.
    assert out.returncode == DEGRADED_EXIT, out.stderr[-3000:]
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["status"] == "degraded", summary["failure"]
    assert any(r.startswith("agents missed ") for r in summary["degraded"]), summary["degraded"]
    faults = summary["faults"]
    assert faults["deadline_misses"] >= 1 and faults["resumed"] >= 1, faults
    events = read_text_log(run_dir / "recording.rrd", "log/world")  # the world's recording says so
    late = {i for i in range(1, 6) if any(e.startswith(f"agent {i}: no command for step") for e in events)}
    assert late and late <= {4, 5}, events  # only those beyond the cut
    assert all(any(e.startswith(f"agent {i} answered again") for e in events) for i in late), events
    assert summary["hosts"]["b"]["status"] == "ok"
    assert faults["killed_by_fault"] == ["agent-3"] and faults["kills"] == 1
    assert summary["processes"]["agent-3"]["exit_code"] == -signal.SIGKILL
    assert "agent_3.rrd" in summary["hosts"]["a"]["files"]  # what it flushed before the kill
    assert recording.verify(run_dir / "recording.rrd").returncode == 0


def test_a_sigkilled_host_daemon_leaves_a_run_that_ends_on_its_own(tmp_path, hosts, started):
    lz, run_dir = _stepping(tmp_path, hosts, started, "2.0", "--place", "a=2,3", "--place", "b=4,5")
    hosts.daemons["b"].proc.kill()
    hosts.daemons["b"].proc.wait()
    out = lz.wait(120)
    assert out.returncode == DEGRADED_EXIT, out.stderr[-3000:]  # it ends on its own, without agents 4 and 5
    assert "warning: host b is gone; lost agent-4, agent-5" in out.stderr
    # Its fork server and agents go with it (SIGTERM from the kernel, bus.lifecycle); an
    # agent may still be flushing its recording when the launcher is done.
    wait_until(lambda: not hosts.pids(hosts.ns["b"]), 30, "host b's processes to go with its daemon")
    assert not _only_daemons_left(hosts)
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["status"] == "degraded" and "never readmitted: agent-4" in " ".join(summary["degraded"])
    assert summary["hosts"]["b"] == {"agents": [4, 5], "status": "lost", "lost": ["agent-4", "agent-5"], "files": []}
    assert summary["hosts"]["a"]["status"] == "ok" and "agent_2.rrd" in summary["hosts"]["a"]["files"]
    assert "lost with host b" in summary["processes"]["agent-4"]["lost"]
    assert summary["faults"]["deaths"] == 2  # the world saw their tokens go and stopped them in place
    assert recording.verify(run_dir / "recording.rrd").returncode == 0


def test_ctrl_c_on_the_launcher_stops_every_host_and_keeps_one_recording(tmp_path, hosts, started):
    lz, run_dir = _stepping(tmp_path, hosts, started, "30.0", "--place", "a=2,3", "--place", "b=4,5")
    time.sleep(0.3)
    lz.proc.send_signal(signal.SIGINT)
    out = lz.wait(120)
    assert out.returncode == 130, out.stderr[-3000:]
    assert not _only_daemons_left(hosts)
    assert all(d.proc.poll() is None for d in hosts.daemons.values())  # they survive the run
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["status"] == "interrupted"
    for h, ids in (("a", (2, 3)), ("b", (4, 5))):
        assert summary["hosts"][h]["status"] == "ok"
        assert {f"agent_{i}.rrd" for i in ids} <= set(summary["hosts"][h]["files"])
        for i in ids:
            assert summary["processes"][f"agent-{i}"]["stopped_by"] == "SIGTERM"
    assert recording.verify(run_dir / "recording.rrd").returncode == 0


def test_sigterm_on_a_host_daemon_stops_its_agents_and_the_run_goes_on(tmp_path, hosts, started):
    lz, run_dir = _stepping(tmp_path, hosts, started, "30.0", "--place", "b=4,5")
    daemon = hosts.daemons["b"].proc
    daemon.send_signal(signal.SIGTERM)
    assert daemon.wait(timeout=30) == 0
    assert not hosts.pids(hosts.ns["b"])
    wait_until(lambda: "agent 5 died" in _read(run_dir / "world.log") or lz.proc.poll() is not None, 30,
               "the world to see host b's agents go")
    if lz.proc.poll() is not None:  # the run goes on without them
        pytest.fail(f"the launcher exited with {lz.proc.returncode}: {lz.wait(10).stderr[-3000:]}")
    lz.proc.send_signal(signal.SIGINT)
    out = lz.wait(120)
    assert out.returncode == 130, out.stderr[-3000:]
    assert "warning: host b is gone" in out.stderr
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["hosts"]["b"]["status"] == "lost"
    assert {summary["processes"][f"agent-{i}"]["exit_code"] for i in (4, 5)} == {0}  # they stopped cleanly
    assert not _only_daemons_left(hosts)


def test_a_host_stops_the_agents_of_a_launcher_that_died(tmp_path, hosts, started):
    lz, run_dir = _stepping(tmp_path, hosts, started, "30.0", "--place", "b=4,5")
    run_id = json.loads((run_dir / "run.json").read_text())["run_id"]
    lz.proc.kill()  # the launcher, and the router in it
    lz.proc.wait()
    wait_until(lambda: f"run {run_id}: the launcher is gone" in hosts.daemons["b"].log(), 30,
               "host b to see the launcher go")
    wait_until(lambda: not _only_daemons_left(hosts).get("b"), 30, "host b to stop the run's agents")
    assert hosts.daemons["b"].proc.poll() is None  # and it serves on
    kept = hosts.work / "work-b" / run_id
    assert (kept / "agent_4.rrd").is_file()  # nobody collected them: they stay on the host


def _read(path) -> str:
    try:
        return path.read_text(errors="replace")
    except OSError:
        return ""


def test_hosts_over_mutual_tls_and_a_host_the_swarm_did_not_certify_cannot_join(tmp_path, hosts, started):
    """With the swarm's authority beside the launcher's bundle, a run with hosts is enforced
    as one on a single machine (credentials, access rules) and its links are mutual TLS."""
    swarm, stranger = tmp_path / "keys", tmp_path / "other-keys"
    _keys("init", "--dir", swarm, "--name", "launcher")
    _keys("issue", "sa", "--out", swarm / "sa.json", "--dir", swarm)
    _keys("init", "--dir", stranger, "--name", "x")  # another authority
    _keys("issue", "sb", "--out", stranger / "sb.json", "--dir", stranger)
    port = PORT + 1  # beside the module's plain daemons, in the same namespaces
    daemons = [HostDaemon(hosts, "sa", hosts.work, where="a", keys=swarm / "sa.json", port=port),
               HostDaemon(hosts, "sb", hosts.work, where="b", keys=stranger / "sb.json", port=port)]
    try:
        scenario = variant(SCENARIOS / "paper-fig4.toml", tmp_path / "fig4.toml", duration="1.0")
        listen = [x for h in hosts.ns for x in ("--listen", hosts.launcher_endpoint(h, "tls", port))]
        common = ["run", str(scenario), *listen, "--keys", str(swarm / "launcher.json")]
        run_dir = tmp_path / "run"
        out = started([*common, "--out", str(run_dir), "--startup-timeout", "30", "--place", "sa=2,3"], run_dir).wait(120)
        assert out.returncode == 0, out.stderr[-3000:]
        # Enforced: the host proved itself with the password its bundle holds, and the
        # router's rules let its user carry its run and its own keys only.
        assert "enforces no credentials" not in out.stderr
        rules = json.loads((run_dir / "access.json").read_text())
        host_rule = next(r for r in rules["rules"] if r["id"] == "hosts")
        assert host_rule["key_exprs"][1:] == ["formation/host/sa/**"] and rules["default_permission"] == "deny"
        summary = json.loads((run_dir / "summary.json").read_text())
        assert {r: p["host"] for r, p in summary["processes"].items() if r in ("agent-2", "agent-3")} == {
            "agent-2": "sa", "agent-3": "sa"}
        np.testing.assert_allclose(read_trajectories(run_dir).s, run_reference(load(scenario)).s, rtol=0, atol=1e-9)
        # A host whose certificate another authority signed never links: the run says so.
        refused = tmp_path / "refused"
        out = started([*common, "--out", str(refused), "--startup-timeout", "5", "--place", "sb=4"], refused).wait(60)
        assert out.returncode == 1, out.stderr[-3000:]
        assert "error: host(s) sb did not answer within 5 s" in out.stderr
    finally:
        for d in daemons:
            d.stop()
