"""Faults in real swarms: each kind scheduled in the scenario, kill and restart, a frozen
agent caught by the step deadline, live injection with `formation fault`, and garbage on
every key. Assertions read what the run produced: the merged recording and summary.json."""

import contextlib
import json
import os
import signal
import subprocess
import sys
import time

import msgpack
import numpy as np
import pytest
import zenoh

from formation_swarm import recording
from formation_swarm.bus import access, keys, wire
from formation_swarm.bus.session import client_config
from formation_swarm.core import metrics
from formation_swarm.core.reference import run_reference
from formation_swarm.recording.read import read_scalars, read_text_log, read_trajectories
from formation_swarm.rundir.summary import DEGRADED_EXIT
from formation_swarm.scenario import Fault, load
from tests.conftest import ROOT, SCENARIOS, pid_alive, run_pids, run_scenario, variant

FAULTS = """
[[fault]]
at = 0.3
duration = 0.7
kind = "drop-link"
link = [2, 1]
layer = "sensing"

[[fault]]
at = 0.5
duration = 0.5
kind = "partition"
agents = [4, 5]

[[fault]]
at = 0.2
duration = 1.0
kind = "loss"
probability = 0.5

[[fault]]
at = 0.2
duration = 1.0
kind = "delay"
links = [[2, 3]]
seconds = 0.01

[[fault]]
at = 0.1
duration = 0.5
kind = "drop-link"
link = [2, 3]
layer = "comm"
directed = true

[[fault]]
at = 2.0
kind = "kill"
agent = 3
"""


def _scenario(tmp_path, name, duration, faults=""):
    path = variant(SCENARIOS / "paper-fig4.toml", tmp_path / f"{name}.toml", duration=duration)
    path.write_text(path.read_text() + faults)
    return path


def _wait_recorded(run_dir, size=200_000):
    return lambda: (run_dir / "world.rrd").exists() and (run_dir / "world.rrd").stat().st_size > size


def _no_orphans(run_dir):
    return [role for role, pid in run_pids(run_dir).items() if pid_alive(pid)]


@pytest.fixture(scope="module")
def scheduled(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("scheduled")
    path = _scenario(tmp, "faults", "3.0", FAULTS)
    out = run_scenario(path, tmp / "run")
    return path, tmp / "run", out


def test_scheduled_faults_run_to_the_end_and_equal_the_reference(scheduled):
    path, run_dir, out = scheduled
    # Agent 3 is killed for good at t = 2 s: the formation cannot converge, and the run says so.
    assert out.returncode == DEGRADED_EXIT, out.stderr
    sc = load(path)
    tr = read_trajectories(run_dir)
    ref = run_reference(sc)  # applies the sensing cuts and the kill window as the world does
    assert np.abs(tr.s - ref.s).max() <= 1e-9
    fault_free = run_reference(load(SCENARIOS / "paper-fig4.toml"), steps=sc.run.steps)
    assert not np.array_equal(tr.s, fault_free.s)  # the sensing faults did act
    assert min(metrics.min_distance(s)[0] for s in tr.s) > 0.3  # and nobody collided
    k = 2000  # agent 3 is killed at t = 2 s and stands still from there
    assert (tr.s[k:, 2] == tr.s[k, 2]).all() and not (tr.s[k - 1, 2] == tr.s[k, 2]).all()


def test_every_fault_start_end_and_death_is_in_the_recording_and_the_summary(scheduled):
    _, run_dir, _ = scheduled
    s = json.loads((run_dir / "summary.json").read_text())
    f = s["faults"]
    assert s["status"] == "degraded" and s["steps"] == 3000
    assert [r.split(":")[0] for r in s["degraded"]] == ["the formation never converged"]
    assert f["scheduled"] == 6 and f["started"] == {"drop-link": 2, "partition": 1, "loss": 1, "delay": 1, "kill": 1}
    assert f["ended"] == {"drop-link": 2, "partition": 1, "loss": 1, "delay": 1}
    assert f["kills"] == 1 and f["deaths"] == 1 and f["killed_by_fault"] == ["agent-3"]
    assert f["unexpected_exits"] == {} and f["deadline_misses"] == 0
    assert s["processes"]["agent-3"]["exit_code"] == -signal.SIGKILL
    events = read_text_log(run_dir / "recording.rrd", "log/world")
    for n, kind in enumerate(["drop-link", "partition", "loss", "delay", "drop-link"]):
        assert any(e.startswith(f"fault #{n} {kind} starts") for e in events)
        assert any(e.startswith(f"fault #{n} {kind} ends") for e in events)
    assert any(e.startswith("fault #5 kill starts") for e in events)
    assert any(e.startswith("agent 3 killed at step 2000") for e in events)
    assert any(e.startswith("agent 3 died at step") for e in events)
    assert any(e.startswith("faults: ") for e in events)
    assert not _no_orphans(run_dir)


def test_a_killed_agents_recording_keeps_a_prefix_and_the_merge_verifies(scheduled):
    _, run_dir, _ = scheduled
    assert recording.verify(run_dir / "recording.rrd").returncode == 0
    steps, _ = read_scalars(run_dir / "recording.rrd", "agents/3/law")["/agents/3/law/v"]
    # Everything up to its last flush (every FLUSH_EVERY steps or 1 s of wall time) is
    # there: it was killed at step 2000.
    assert len(steps) >= 2000 - recording.FLUSH_EVERY and np.array_equal(steps, np.arange(len(steps)))
    # A cut sensing link is recorded as NaN in the agent's view: agent 2 lost the leader.
    sensed = read_scalars(run_dir / "recording.rrd", "agents/2/sensed")["/agents/2/sensed/1"][1]
    assert np.isnan(sensed[300:1000]).all() and np.isfinite(sensed[:300]).all() and np.isfinite(sensed[1000:]).all()


def test_a_killed_agent_restarts_and_rejoins(tmp_path):
    # Agent 5 senses the leader only; agent 4 senses 5 and so gets the status message a
    # restarted 5 puts when ready. A comm drop (4 loses 5) loses that message.
    path = _scenario(tmp_path, "restart", "12.0", """
[[fault]]
at = 1.0
duration = 0.5
kind = "kill"
agent = 5
restart = true

[[fault]]
at = 0.5
duration = 11.0
kind = "drop-link"
link = [4, 5]
layer = "comm"
directed = true
""")
    run_dir = tmp_path / "run"
    out = run_scenario(path, run_dir)
    assert out.returncode == 0, out.stderr
    assert "restarted agent 5 as agent-5.r1" in out.stderr
    s = json.loads((run_dir / "summary.json").read_text())
    f = s["faults"]
    assert s["status"] == "completed" and f["rejoins"] == 1 and f["restarted"] == ["agent-5.r1"]
    assert s["processes"]["agent-5.r1"]["exit_code"] == 0
    events = read_text_log(run_dir / "recording.rrd", "log/world")
    rejoin = next(e for e in events if e.startswith("agent 5 rejoined at step "))
    k = int(rejoin.split("step ")[1].split()[0])
    tr = read_trajectories(run_dir)
    assert 1500 <= k < 12000
    assert (tr.s[1000:k + 1, 4] == tr.s[1000, 4]).all()  # stopped while dead
    assert not (tr.s[-1, 4] == tr.s[k, 4]).all()  # moving again after the rejoin
    # The restarted process records from where it rejoined, in its own file.
    steps, _ = read_scalars(run_dir / "recording.rrd", "agents/5/law")["/agents/5/law/v"]
    assert steps[-1] == 11999 and k in steps
    # Its status message to agent 4 was lost on the dropped link, and counted.
    assert f["messages"]["lost"] == 1
    assert json.loads((run_dir / "agent_4.json").read_text())["links"]["lost"] == 1
    assert recording.verify(run_dir / "recording.rrd").returncode == 0
    assert not _no_orphans(run_dir)


def test_a_frozen_agent_is_caught_by_the_step_deadline_and_resumes(tmp_path, launcher):
    path = _scenario(tmp_path, "frozen", "6.0")
    run_dir = tmp_path / "run"
    lz = launcher(["run", str(path), "--out", str(run_dir), "--step-deadline", "0.3"], run_dir)
    lz.wait_for(_wait_recorded(run_dir), 90, "the first recorded steps")
    pid = run_pids(run_dir)["agent-4"]
    os.kill(pid, signal.SIGSTOP)  # its token stays for the lease: only the deadline sees it
    try:
        time.sleep(1.5)
    finally:
        os.kill(pid, signal.SIGCONT)
    out = lz.wait(180)
    assert out.returncode == DEGRADED_EXIT, out.stderr  # missed deadlines: not a plain `completed`
    s = json.loads((run_dir / "summary.json").read_text())
    f = s["faults"]
    assert s["status"] == "degraded" and s["steps"] == 6000
    assert any(r.startswith(f"agents missed {f['deadline_misses']} step deadline(s)") for r in s["degraded"])
    assert f["deadline_misses"] >= 1 and f["missed_commands"] >= 1 and f["resumed"] >= 1
    events = read_text_log(run_dir / "recording.rrd", "log/world")
    assert any(e.startswith("agent 4: no command for step") for e in events)
    assert any(e.startswith("agent 4 answered again at step") for e in events)
    assert not _no_orphans(run_dir)


def _fault_cli(run_dir, *args):
    return subprocess.run([sys.executable, "-m", "formation_swarm", "fault", str(run_dir), *args],
                          cwd=ROOT, capture_output=True, text=True, timeout=60)


def test_live_faults_are_injected_without_a_restart(tmp_path, launcher):
    path = _scenario(tmp_path, "live", "12.0")
    run_dir = tmp_path / "run"
    lz = launcher(["run", str(path), "--out", str(run_dir)], run_dir)
    lz.wait_for(_wait_recorded(run_dir), 90, "the first recorded steps")
    bad = _fault_cli(run_dir, "kill", "--agent", "9")
    assert bad.returncode == 2 and bad.stderr.strip().splitlines() == [f"error: {run_dir}: fault.agent: no agent 9"]
    drop = _fault_cli(run_dir, "drop-link", "--link", "2", "1", "--layer", "sensing", "--duration", "1.0")
    assert drop.returncode == 0, drop.stderr
    assert drop.stdout.startswith("fault #0 added at step ")
    kill = _fault_cli(run_dir, "kill", "--agent", "5", "--in", "0.5")
    assert kill.returncode == 0, kill.stderr
    out = lz.wait(180)
    assert out.returncode == DEGRADED_EXIT, out.stderr  # agent 5 is gone for good: the formation is not whole
    s = json.loads((run_dir / "summary.json").read_text())
    f = s["faults"]
    assert f["live"] == 2 and f["started"] == {"drop-link": 1, "kill": 1} and f["ended"] == {"drop-link": 1}
    assert f["killed_by_fault"] == ["agent-5"] and f["deaths"] == 1 and f["unexpected_exits"] == {}
    assert s["status"] == "degraded" and [r.split(":")[0] for r in s["degraded"]] == ["the formation never converged"]
    events = read_text_log(run_dir / "recording.rrd", "log/world")
    added = next(e for e in events if e.startswith("live fault #0 added"))
    k0 = int(round(json.loads(added.split(": ", 1)[1])["at"] / 0.001))
    assert k0 + 1000 < 12000
    sensed = read_scalars(run_dir / "recording.rrd", "agents/2/sensed")["/agents/2/sensed/1"][1]
    assert np.isnan(sensed[k0:k0 + 1000]).all() and np.isfinite(sensed[k0 + 1000:]).all()
    assert not _no_orphans(run_dir)


# --- garbage on the bus -----------------------------------------------------------------


def _templates(rid, sc):
    """A well-formed message of the right type for each key; only mutated copies are sent."""
    m, z = sc.run.dim, np.zeros((1, sc.run.dim))
    none = np.zeros((0, m))
    out = {keys.sensing(rid, i): wire.Sensing("world", 1, 0.0, 0, (), none, (9,), z, none, none, np.zeros(0), none,
                                              np.zeros((0, 8)))
           for i in sc.ids}
    out |= {keys.status(rid, i): wire.Status(keys.sender_name(i), 1, 0.0, np.zeros(m)) for i in sc.ids}
    out |= {keys.round_(rid, i): wire.Round(keys.sender_name(i), 1, 0.0, 0, 1, 9.0, 0.0) for i in sc.ids}
    out |= {keys.evasion(rid, i): wire.Evasion(keys.sender_name(i), 1, 0.0, 0, 1) for i in sc.ids}
    out |= {keys.ack(rid, i): wire.Ack(keys.sender_name(i), 1, 0.0, 0, 1) for i in sc.ids}
    out[keys.command(rid, 2)] = wire.Command("agent-2", 1, 0.0, 0, np.zeros(m))
    harmless = Fault("loss", at=0.0, duration=0.01, probability=0.0)
    out[keys.faults(rid)] = wire.FaultNotice("world", 1, 0.0, 0, "added", 0, harmless)
    out[keys.control_fault(rid)] = wire.FaultRequest("x", 1, 0.0, harmless)
    out[keys.control_stop(rid)] = wire.StopRequest("formation-stop", 1, 0.0, "garbage")  # the launcher's
    return out


def _owner(key):
    """The user that may put on `key`."""
    if "/world/" in key:
        return access.WORLD
    if "/control/" in key:
        return access.CONTROL
    return access.agent_user(keys.agent_of(key))


def _garbage(msg, dim):
    """Each kind of bad message, made from a well-formed one."""
    body = msgpack.unpackb(wire.encode(msg))
    arrays = [k for k, v in body.items() if isinstance(v, list) and len(v) == 3 and isinstance(v[2], bytes)]
    out = {
        "not-msgpack": b"\xc1\xff garbage",
        "schema": msgpack.packb(dict(body, schema=99)),
        "sender": msgpack.packb(dict(body, sender="agent-99")),
        "oversized": msgpack.packb(dict(body, pad=b"\x00" * (wire.MAX_PAYLOAD + 1))),
        "type": msgpack.packb(dict(body, type="status" if body["type"] != "status" else "command")),
    }
    if "fault" in body:  # a fault table the scenario's parser refuses
        out["fault"] = msgpack.packb(dict(body, fault={"kind": "loss", "at": -1.0, "probability": 2.0}))
    if arrays:
        a = arrays[-1]
        out["shape"] = msgpack.packb(dict(body, **{a: [1, dim + 1, np.zeros(dim + 1).tobytes()]}))
        out["non-finite"] = msgpack.packb(dict(body, **{a: [1, dim, np.full(dim, np.nan).tobytes()]}))
    return out


def test_garbage_on_every_key_is_dropped_counted_and_changes_nothing(tmp_path, launcher):
    path = _scenario(tmp_path, "garbage", "4.0")
    sc = load(path)
    run_dir = tmp_path / "run"
    lz = launcher(["run", str(path), "--out", str(run_dir)], run_dir)
    lz.wait_for(lambda: run_pids(run_dir), 60, "the processes in run.json")
    info = json.loads((run_dir / "run.json").read_text())
    rid = info["run_id"]
    # Every key an agent listens to, and the world's.
    templates = _templates(rid, sc)
    lz.wait_for(_wait_recorded(run_dir, 50_000), 90, "the first recorded steps")
    # An insider's garbage: each key's own user sends it (the access control drops anyone
    # else's, tests/bus/test_access.py).
    with contextlib.ExitStack() as stack:
        sessions = {}
        for user in {_owner(k) for k in templates}:
            conf = access.authenticate(client_config(info["router"]),
                                       access.read_credential(access.credential_path(run_dir, user)), slot=0)
            sessions[user] = stack.enter_context(zenoh.open(conf))
        pubs = {k: sessions[_owner(k)].declare_publisher(k) for k in templates}
        for _ in range(3):
            for key, msg in templates.items():
                for payload in _garbage(msg, sc.run.dim).values():
                    pubs[key].put(payload)
            time.sleep(0.2)
        for pub in pubs.values():
            pub.undeclare()
    out = lz.wait(120)
    assert out.returncode == 0, out.stderr
    s = json.loads((run_dir / "summary.json").read_text())
    assert s["status"] == "completed" and s["steps"] == 4000
    for kind in ("not-msgpack", "schema", "sender", "oversized", "type", "shape", "non-finite"):
        assert s["faults"]["agent_bad_messages"].get(kind, 0) > 0, kind
        assert s["bad_messages"].get(kind, 0) > 0, kind
    tr = read_trajectories(run_dir)
    assert np.abs(tr.s - run_reference(sc).s).max() <= 1e-9
    assert not _no_orphans(run_dir)


def test_report_shades_each_fault_interval_the_world_recorded(scheduled):
    path, run_dir, _ = scheduled
    sc = load(path)
    intervals = json.loads((run_dir / "world.json").read_text())["fault_intervals"]
    assert sorted((iv["kind"], iv["start"]) for iv in intervals) == sorted((f.kind, f.at) for f in sc.faults)
    for iv in intervals:
        f = next(f for f in sc.faults if (f.kind, f.at) == (iv["kind"], iv["start"]))
        assert iv["end"] == (None if f.kind == "kill" and not f.restart else pytest.approx(f.at + f.duration))
    from formation_swarm.cli.main import main

    assert main(["report", str(run_dir), "--scenario", str(path)]) == 0
    assert (run_dir / "report" / "overview.png").stat().st_size > 20_000
