"""What one compromised agent, or another user of the machine, could still do to a run
(issue 29, attacks 1, 3, 5 and 6), each tried against a live run and refused:

- a scenario.toml changed under the run (another user's edit, or a swap by `mv`): every
  child is given the SHA-256 of the scenario its launcher wrote and refuses another file;
  the run folder and its files are the user's alone, at umask 000 too;
- a process holding agent 3's credentials opens more sessions than agent 3 needs, over
  TCP and over the run's unix socket: they are closed, while `formation status`,
  `formation fault` and `formation stop` work and a restarted agent 3 rejoins;
- the same process holds a second liveliness token under agent 3's key while agent 3 is
  killed and restarted: the world sees the death and admits the restart;
- a run that does not end clean ends `degraded` (exit 4), with the reasons.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import stat
import subprocess
import sys
import threading
import time

import pytest
import zenoh

from formation_swarm.bus import access, keys
from formation_swarm.bus.session import client_config
from formation_swarm.rundir.summary import DEGRADED_EXIT
from tests.conftest import ROOT, SCENARIOS, grab_session, variant

NOBODY = 65534
KILL_3 = '\n[[fault]]\nat = {at}\nduration = 0.2\nkind = "kill"\nagent = 3\nrestart = true\n'


def _ready(run_dir):
    log = run_dir / "world.log"
    return lambda: log.exists() and "agents ready" in log.read_text()


def _cli(*args) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "formation_swarm", *map(str, args)], cwd=ROOT, capture_output=True,
                          text=True, timeout=60)


def _modes(run_dir) -> dict[str, str]:
    """Every file of the run folder whose mode lets its group write or anyone else in."""
    return {p.name: stat.filemode(p.stat().st_mode) for p in run_dir.iterdir()
            if p.is_file() and stat.S_IMODE(p.stat().st_mode) & 0o037}


def _can_enter_as_nobody(folder) -> bool:
    """Whether another user (nobody) can list `folder`: tried in a forked child."""
    pid = os.fork()
    if pid == 0:  # the child: become nobody, try, report by exit code
        try:
            os.setgid(NOBODY)
            os.setuid(NOBODY)
            os.listdir(folder)
            os._exit(0)
        except PermissionError:
            os._exit(1)
        except BaseException:
            os._exit(2)
    _, status = os.waitpid(pid, 0)
    code = os.waitstatus_to_exitcode(status)
    assert code in (0, 1), code
    return code == 0


@pytest.mark.parametrize("module", ["world", "agents"])
def test_a_child_refuses_a_scenario_that_is_not_the_one_its_launcher_wrote(tmp_path, capsys, module):
    path = tmp_path / "scenario.toml"
    path.write_text((SCENARIOS / "paper-fig4.toml").read_text())
    wrote = hashlib.sha256(path.read_bytes().replace(b"[1.0, 1.0]", b"[4.0, 4.0]")).hexdigest()
    main = __import__(f"formation_swarm.{module}.__main__", fromlist=["main"]).main
    argv = ["--scenario", str(path), "--scenario-sha256", wrote, "--run-id", "r", "--run-dir", str(tmp_path),
            "--connect", "tcp/127.0.0.1:9"] + (["--id", "3"] if module == "agents" else [])
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "not the run's scenario" in err[0] and "refused" in err[0], err


def test_at_umask_000_the_run_is_the_users_alone_and_a_swapped_scenario_is_refused(tmp_path, launcher):
    path = variant(SCENARIOS / "paper-fig4.toml", tmp_path / "swap.toml", duration="1.2")
    path.write_text(path.read_text() + KILL_3.format(at=0.8))
    run_dir = tmp_path / "run"
    old = os.umask(0)
    try:
        lz = launcher(["run", str(path), "--out", str(run_dir)], run_dir)
    finally:
        os.umask(old)
    lz.wait_for(_ready(run_dir), 90, "the agents to be ready")
    assert stat.S_IMODE(run_dir.stat().st_mode) == 0o700
    assert _modes(run_dir) == {}
    if os.getuid() == 0:
        assert not _can_enter_as_nobody(run_dir)
    # What another user did in a folder it could write: swap the scenario by `mv` before the
    # restart of agent 3 (at t = 1.0 s) loads it, with agent 3's offset at (4, 4).
    scenario = run_dir / "scenario.toml"
    text = scenario.read_text()
    assert text.count("offset = [1.0, 1.0]") == 1
    swapped = run_dir / ".swap"
    with os.fdopen(os.open(swapped, os.O_WRONLY | os.O_CREAT, 0o640), "w") as f:
        f.write(text.replace("offset = [1.0, 1.0]", "offset = [4.0, 4.0]"))
    os.replace(swapped, scenario)
    out = lz.wait(180)
    assert out.returncode == DEGRADED_EXIT, out.stderr[-3000:]
    s = json.loads((run_dir / "summary.json").read_text())
    assert s["status"] == "degraded" and s["steps"] == 1200
    # The restart refused the file: it never ran with the changed offset, and the summary says so.
    log = (run_dir / "agent-3.r1.log").read_text()
    assert "not the run's scenario" in log and "refused" in log, log
    assert s["faults"]["restarted"] == ["agent-3.r1"] and s["faults"]["rejoins"] == 0
    assert s["faults"]["unexpected_exits"] == {"agent-3.r1": 2}
    assert any("never readmitted: agent-3.r1 (exit 2)" in r for r in s["degraded"]), s["degraded"]
    assert not (run_dir / "agent_3.r1.rrd").exists()
    # Every file the run wrote (the recordings rerun wrote, the merge, the summary) is 0640 at most.
    assert _modes(run_dir) == {}
    assert {"recording.rrd", "summary.json", "world.rrd", "agent_3.rrd", "agent-3.r1.log"} <= {
        p.name for p in run_dir.iterdir()}
    assert not (run_dir / access.SECRETS_DIR).exists()


def test_an_insider_neither_starves_the_router_nor_hides_a_death(tmp_path, launcher):
    path = variant(SCENARIOS / "paper-fig4.toml", tmp_path / "insider.toml", duration="60.0")
    run_dir = tmp_path / "run"
    lz = launcher(["run", str(path), "--out", str(run_dir)], run_dir)
    lz.wait_for(_ready(run_dir), 90, "the agents to be ready")
    info = json.loads((run_dir / "run.json").read_text())
    rid, router = info["run_id"], info["router"]
    cred = access.read_credential(access.credential_path(run_dir, "agent-3"))
    unix = [f"unixsock-stream/{run_dir / access.SECRETS_DIR / 'router.sock'}"]
    stop, grabbed = threading.Event(), []

    def regrab():
        # The attack: more sessions than the router's old slack (16), over TCP and
        # over the run's unix socket, each taken again as soon as it is closed (a zenoh
        # client would reconnect by itself, as fast as it can: here at most every 50 ms).
        while not stop.is_set():
            held = [grab_session(e, cred) for e in [router] * 17 + [unix] * 3]
            for session, closed, listener in held:
                assert closed.wait(10), "a session beyond agent 3's quota stayed open"
                if session is not None:
                    listener.undeclare()
                    session.close()
            grabbed.append(len(held))
            stop.wait(0.05)

    with contextlib.ExitStack() as stack:
        # Agent 3's own quota over TCP: two sessions (its part, and a restart's).
        own = [stack.enter_context(zenoh.open(access.authenticate(client_config(router), cred, slot=k)))
               for k in range(access.session_quota("agent-3"))]
        with pytest.raises(zenoh.ZError):  # a third in a slot that is taken: zenoh refuses the zid
            zenoh.open(access.authenticate(client_config(router), cred, slot=0))
        # A second token under agent 3's key, held all along.
        token = own[0].liveliness().declare_token(keys.alive_agent(rid, 3, "insider"))
        attacker = threading.Thread(target=regrab, daemon=True)
        attacker.start()
        try:
            status = _cli("status", run_dir)
            assert status.returncode == 0 and "agents alive 5/5" in status.stdout, status.stdout + status.stderr
            fault = _cli("fault", run_dir, "kill", "--agent", "3", "--restart", "--duration", "0.2")
            assert fault.returncode == 0, fault.stderr
            lz.wait_for(lambda: "agent 3 rejoined at step" in (run_dir / "world.log").read_text(), 60,
                        "the restarted agent 3 to rejoin")
            assert all(s.info.routers_zid() for s in own), "agent 3's own sessions were closed"
            time.sleep(1.0)  # the restarted agent 3 back in its place
            stop_cli = _cli("stop", run_dir)
            assert stop_cli.returncode == 0, stop_cli.stderr
        finally:
            stop.set()
            attacker.join(timeout=30)
        assert grabbed, "the attacker never had its sessions closed"
        del token
    out = lz.wait(120)
    assert out.returncode == 130, out.stderr[-3000:]
    s = json.loads((run_dir / "summary.json").read_text())
    f = s["faults"]
    log = (run_dir / "world.log").read_text()
    assert "agent 3 died at step" in log  # the death was seen, though the insider's token stayed
    assert f["deaths"] == 1 and f["rejoins"] == 1 and f["restarted"] == ["agent-3.r1"]
    assert f["second_tokens"] >= 1
    assert s["sessions_closed"]["zid"] >= 17 and s["sessions_closed"]["unix"] >= 3, s["sessions_closed"]
    assert s["final_formation_error"] <= s["formation_error_band"], s["final_formation_error"]
