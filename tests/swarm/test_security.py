"""A swarm under attack (issue 12): while it runs, an outsider without credentials keeps
trying to open a session, and an insider holding agent 2's credentials forges what the
other processes would say (commands of the other agents, a neighbour's offset, a kill
request, the world's fault notice) at every step and listens to the whole run. The run
still equals the in-process reference, and the insider heard only agent 2's share. The
same holds inside a `formation host` daemon, among the agents placed on it."""

import json
import os
import shutil
import signal
import stat
import subprocess
import sys
import threading
import time
from pathlib import Path

import msgpack
import numpy as np
import zenoh

from formation_swarm.bus import access, keys, wire
from formation_swarm.bus.session import client_config, free_tcp_endpoint
from formation_swarm.core.reference import run_reference
from formation_swarm.recording.read import read_trajectories
from formation_swarm.scenario import load, parse_fault
from formation_swarm.security import authority as swarm_keys
from tests.conftest import ROOT, SCENARIOS, run_pids, run_scenario, variant


def _forger(session, rid, sc, forged: list, stop: threading.Event, me: int = 2):
    """Agent `me`'s credentials, used against the others at each step it learns of."""
    kill1 = parse_fault({"kind": "kill", "at": 0.0, "agent": 1}, "fault")
    kill3 = parse_fault({"kind": "kill", "at": 0.0, "agent": 3, "duration": 0.01, "restart": True}, "fault")
    others = [i for i in sc.ids if i != me]
    pubs = {k: session.declare_publisher(k) for k in
            [keys.command(rid, i) for i in others] + [keys.status(rid, 1), keys.control_fault(rid), keys.faults(rid)]}

    def on_sensing(sample):
        if stop.is_set():
            return
        msg = wire.decode(sample.payload.to_bytes(), (wire.Sensing, wire.Stop), sc.run.dim, "world")
        if isinstance(msg, wire.Stop):
            return
        for i in others:
            pubs[keys.command(rid, i)].put(wire.encode(wire.Command(keys.sender_name(i), 10**6 + msg.step, msg.t,
                                                                    msg.step, np.full(sc.run.dim, 5.0))))
        pubs[keys.status(rid, 1)].put(wire.encode(wire.Status("agent-1", 10**6, msg.t, np.full(sc.run.dim, 3.0))))
        if msg.step % 100 == 0:
            pubs[keys.control_fault(rid)].put(wire.encode(wire.FaultRequest("formation-fault", msg.step, 0.0, kill1)))
            pubs[keys.faults(rid)].put(wire.encode(wire.FaultNotice("world", msg.step, msg.t, msg.step, "start",
                                                                    msg.step, kill3)))
        forged.append(msg.step)

    return [session.declare_subscriber(keys.sensing(rid, me), on_sensing)]


def test_a_swarm_under_forged_commands_and_strangers_equals_the_reference(tmp_path, launcher):
    path = variant(SCENARIOS / "paper-fig4.toml", tmp_path / "attacked.toml", duration="2.0")
    sc = load(path)
    run_dir = tmp_path / "run"
    lz = launcher(["run", str(path), "--out", str(run_dir)], run_dir)
    lz.wait_for(lambda: (run_dir / "run.json").exists(), 60, "run.json")
    info = json.loads((run_dir / "run.json").read_text())
    rid, router = info["run_id"], info["router"]
    stop = threading.Event()
    refused, opened = [], []

    def outsider():
        while not stop.is_set():
            try:
                zenoh.open(client_config(router)).close()
                opened.append(1)
            except zenoh.ZError:
                refused.append(1)
            stop.wait(0.05)

    stranger = threading.Thread(target=outsider, daemon=True)
    stranger.start()
    # `formation fault` from a folder that has the run's endpoint and id but not the
    # launcher's credentials is refused before it touches the bus.
    copy = tmp_path / "copy"
    copy.mkdir()
    shutil.copy(run_dir / "run.json", copy / "run.json")
    denied = subprocess.run([sys.executable, "-m", "formation_swarm", "fault", str(copy), "kill", "--agent", "1"],
                            cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert denied.returncode == 2 and "no control credentials" in denied.stderr, denied.stderr
    heard, forged = [], []
    cred = access.read_credential(access.credential_path(run_dir, "agent-2"))
    try:
        # Two sessions: one's own puts would reach its own wildcard subscriber locally.
        # Agent 2's two session slots over TCP (security/guard.py closes any other zid).
        with zenoh.open(access.authenticate(client_config(router), cred, slot=0)) as session, \
                zenoh.open(access.authenticate(client_config(router), cred, slot=1)) as listener:
            declared = _forger(session, rid, sc, forged, stop)
            declared.append(listener.declare_subscriber(keys.run_space(rid), lambda s: heard.append(str(s.key_expr))))
            out = lz.wait(180)
            stop.set()
            del declared
    finally:
        stop.set()
        stranger.join(timeout=10)
    assert out.returncode == 0, out.stderr[-2000:]
    assert refused and not opened, "a session without credentials opened"
    assert len(forged) > 100, "the insider heard too few steps to attack them"
    tr = read_trajectories(run_dir)
    assert np.abs(tr.s - run_reference(sc).s).max() <= 1e-9
    s = json.loads((run_dir / "summary.json").read_text())
    assert s["faults"]["live"] == 0 and s["faults"]["restarted"] == [] and s["faults"]["killed_by_fault"] == []
    # Agent 2's share: its own sensing, its sensed neighbours' status and evasion notices,
    # its communication neighbours' rounds, the world's fault notices; nobody senses 2.
    share = ({keys.sensing(rid, 2), keys.faults(rid)}
             | {k(rid, j) for j in sc.out_neighbours(2) for k in (keys.status, keys.evasion)}
             | {keys.round_(rid, j) for j in sc.comm_neighbours(2)})
    assert set(heard) <= share, sorted(set(heard) - share)
    assert not (run_dir / access.SECRETS_DIR).exists(), "the run's secrets outlived it"


def test_a_swarm_over_tls_on_loopback_equals_the_reference(tmp_path):
    bundle = swarm_keys.init(tmp_path / "keys", "alpha")
    path = variant(SCENARIOS / "paper-fig4.toml", tmp_path / "tls.toml", duration="0.5")
    endpoint = "tls/" + free_tcp_endpoint().split("/", 1)[1]
    run_dir = tmp_path / "run"
    out = run_scenario(path, run_dir, "--listen", endpoint, "--keys", str(bundle), timeout=180)
    assert out.returncode == 0, out.stderr[-2000:]
    tr = read_trajectories(run_dir)
    assert np.abs(tr.s - run_reference(load(path)).s).max() <= 1e-9


def _every_key(rid, sc) -> list[str]:
    """Every data key of a run (the control keys and each agent's and the world's)."""
    per_agent = (keys.sensing, keys.command, keys.status, keys.round_, keys.evasion, keys.ack)
    return ([k(rid, i) for i in sc.ids for k in per_agent]
            + [keys.progress(rid), keys.faults(rid), keys.control_fault(rid), keys.control_stop(rid)])


def _leaks(samples, sc, tr, me: int = 3) -> list[tuple[str, str, str]]:
    """The samples agent `me`'s share does not explain, judged by what each message is, not
    by the key it came under (zenoh can deliver under a wrong key when sessions churn:
    docs/security.md): the world's sensing of `me` (its relative positions are `me`'s at
    that step of the recorded trajectories), the world's fault notices and stops, and what
    the neighbours `me` senses or talks to send it."""
    name = keys.sender_name
    others = ({("status", name(j)) for j in sc.out_neighbours(me)} | {("evasion", name(j)) for j in sc.out_neighbours(me)}
              | {(t, name(j)) for j in sc.comm_neighbours(me) for t in ("round", "agreed")}
              | {("ack", name(j)) for j in sc.in_neighbours(me)} | {("fault", "world"), ("stop", "world")})
    out = []
    for key, payload in samples:
        body = msgpack.unpackb(payload)
        kind = (str(body.get("type")), str(body.get("sender")))
        if kind == ("sensing", "world"):
            m = wire.decode(payload, wire.Sensing, sc.run.dim, "world")
            s = tr.s[m.step]
            rel = s[[sc.index(j) for j in m.neighbours]] - s[sc.index(me)]
            if m.neighbours == tuple(sc.out_neighbours(me)) and np.allclose(m.rel_neighbours, rel, rtol=0, atol=1e-9):
                continue
        elif kind in others:
            continue
        out.append((key, *kind))
    return out


def _insider(endpoint: str, cred, timeout: float = 10.0) -> zenoh.Session:
    """A session on a guarded router: the guard may close it while it opens (zenoh.open
    then fails); once open, zenoh reopens it by itself each time it is closed."""
    deadline = time.monotonic() + timeout
    while True:
        try:
            return zenoh.open(access.authenticate(client_config([endpoint]), cred))
        except zenoh.ZError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.01)


def test_inside_a_host_an_agents_credentials_act_and_hear_only_as_that_agent(tmp_path, launcher):
    """A `formation host` daemon (on loopback here: the same code as on another machine)
    runs agents 2 and 3 of paper-fig4. A process holding agent 3's credentials, the file the
    host wrote for it, on the router the host opened for the run, forges agent 2's command
    (an agent of the same host), the other agents' commands, agent 1's offset, kill requests
    and fault notices at every step it hears, and subscribes to every key of the run. The
    session guard closes its sessions (it is no child of the daemon's fork server); zenoh
    reopens them at once, and in those moments the run's rules hold: the run equals the
    in-process reference, and it hears only what agent 3 needs, nothing of agent 2's."""
    authority = tmp_path / "keys"
    swarm_keys.init(authority, "launcher")
    swarm_keys.issue("h1", authority / "h1.json", authority)
    link = "tls/" + free_tcp_endpoint().split("/", 1)[1]
    work = tmp_path / "work"
    with open(tmp_path / "host.log", "wb") as log:
        daemon = subprocess.Popen([sys.executable, "-m", "formation_swarm", "host", "--name", "h1", "--connect", link,
                                   "--keys", str(authority / "h1.json"), "--work", str(work)],
                                  cwd=ROOT, stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)
    try:
        # 3 s: the guard closes the insider's sessions again and again, and zenoh reopens
        # them; a 2 s run once ended (1 in about 10 in the full suite) before the listener
        # had heard a thing, which says nothing of what it may hear.
        path = variant(SCENARIOS / "paper-fig4.toml", tmp_path / "hosted.toml", duration="3.0")
        sc = load(path)
        run_dir = tmp_path / "run"
        lz = launcher(["run", str(path), "--out", str(run_dir), "--listen", link, "--keys",
                       str(authority / "launcher.json"), "--place", "h1=2,3", "--startup-timeout", "30"], run_dir)
        lz.wait_for(lambda: "agent-3" in run_pids(run_dir), 60, "agent 3 to start on the host")
        rid = json.loads((run_dir / "run.json").read_text())["run_id"]
        # A forked child's command line (setproctitle) is one space-joined string.
        argv = Path(f"/proc/{run_pids(run_dir)['agent-3']}/cmdline").read_bytes().decode().replace("\0", " ").split()
        endpoint, cred_file = argv[argv.index("--connect") + 1], Path(argv[argv.index("--credentials") + 1])
        assert cred_file == work / rid / access.SECRETS_DIR / "agent-3.cred"
        assert stat.S_IMODE(cred_file.stat().st_mode) == 0o600
        assert stat.S_IMODE(cred_file.parent.stat().st_mode) == 0o700
        cred = access.read_credential(cred_file)
        assert cred.password not in " ".join(argv)  # a path on its command line, never the secret
        samples: list[tuple[str, bytes]] = []  # (key, payload) of all it heard
        forged: list[int] = []
        stop = threading.Event()
        try:
            # Two sessions: one's own puts would reach its own subscribers locally.
            with _insider(endpoint, cred) as session, _insider(endpoint, cred) as listener:
                declared = _forger(session, rid, sc, forged, stop, me=3)
                declared += [listener.declare_subscriber(k, lambda s: samples.append((str(s.key_expr),
                                                                                       s.payload.to_bytes())))
                             for k in _every_key(rid, sc)]
                out = lz.wait(180)
                stop.set()
                del declared
        finally:
            stop.set()
        assert out.returncode == 0, out.stderr[-2000:]
        assert "enforces no credentials" not in out.stderr
        assert forged, "the insider never heard a step to attack"
        assert "sessions closed on its router" in (tmp_path / "host.log").read_text()
        np.testing.assert_allclose(read_trajectories(run_dir).s, run_reference(sc).s, rtol=0, atol=1e-9)
        s = json.loads((run_dir / "summary.json").read_text())
        assert s["faults"]["live"] == 0 and s["faults"]["restarted"] == [] and s["faults"]["killed_by_fault"] == []
        assert {r: p["host"] for r, p in s["processes"].items() if r in ("agent-2", "agent-3")} == {
            "agent-2": "h1", "agent-3": "h1"}
        # Agent 3 senses 1, talks to 2 and 4, and agent 2 senses it: nothing else, by content.
        assert keys.sensing(rid, 3) in {k for k, _ in samples}
        leaks = _leaks(samples, sc, read_trajectories(run_dir))
        assert leaks == [], leaks[:5]
        assert not (work / rid).exists(), "the host kept the run's folder (and its secrets)"
    finally:
        if daemon.poll() is None:
            daemon.send_signal(signal.SIGINT)
            try:
                daemon.wait(timeout=20)
            except subprocess.TimeoutExpired:
                os.kill(daemon.pid, signal.SIGKILL)
                daemon.wait()
