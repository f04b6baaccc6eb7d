"""A swarm under attack (issue 12): while it runs, an outsider without credentials keeps
trying to open a session, and an insider holding agent 2's credentials forges what the
other processes would say (commands of the other agents, a neighbour's offset, a kill
request, the world's fault notice) at every step and listens to the whole run. The run
still equals the in-process reference, and the insider heard only agent 2's share."""

import json
import shutil
import subprocess
import sys
import threading

import numpy as np
import zenoh

from bus import access, keys, wire
from bus.session import client_config, free_tcp_endpoint
from core.reference import run_reference
from recording.read import read_trajectories
from launcher import keys as swarm_keys
from scenario import load, parse_fault
from tests.conftest import ROOT, SCENARIOS, run_scenario, variant


def _forger(session, rid, sc, forged: list, stop: threading.Event):
    """Agent 2's credentials, used against the others at each step it learns of."""
    kill1 = parse_fault({"kind": "kill", "at": 0.0, "agent": 1}, "fault")
    kill3 = parse_fault({"kind": "kill", "at": 0.0, "agent": 3, "duration": 0.01, "restart": True}, "fault")
    others = [i for i in sc.ids if i != 2]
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

    return [session.declare_subscriber(keys.sensing(rid, 2), on_sensing)]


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
    denied = subprocess.run([sys.executable, "-m", "launcher", "fault", str(copy), "kill", "--agent", "1"],
                            cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert denied.returncode == 2 and "no control credentials" in denied.stderr, denied.stderr
    heard, forged = [], []
    cred = access.read_credential(access.credential_path(run_dir, "agent-2"))
    try:
        # Two sessions: one's own puts would reach its own wildcard subscriber locally.
        with zenoh.open(access.authenticate(client_config(router), cred)) as session, \
                zenoh.open(access.authenticate(client_config(router), cred)) as listener:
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
