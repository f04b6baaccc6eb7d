"""The life of a run seen from outside: `formation status` and `formation stop` from
another process, `--out` into an earlier run's folder that also holds the user's files,
`-q` reaching every child, and no child outliving a SIGKILLed launcher."""

from __future__ import annotations

import json
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

from formation_swarm import recording
from formation_swarm.bus.session import free_tcp_endpoint
from tests.conftest import ROOT, SCENARIOS, pid_alive, run_pids, run_scenario, variant


def _formation(*args: str, timeout: float = 90) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "formation_swarm", *args], cwd=ROOT, capture_output=True, text=True,
                          timeout=timeout)


def _survivors(pids: dict[str, int], within: float) -> list[str]:
    """The roles still alive after waiting up to `within` seconds for all to go."""
    deadline = time.monotonic() + within
    while True:
        alive = [role for role, pid in pids.items() if pid_alive(pid)]
        if not alive or time.monotonic() > deadline:
            return alive
        time.sleep(0.1)


def _parent(pid: int) -> int:
    status = Path(f"/proc/{pid}/status").read_text().splitlines()
    return int(next(ln for ln in status if ln.startswith("PPid:")).split()[1])


def _run_id(run_dir: Path) -> str | None:
    try:
        return json.loads((run_dir / "run.json").read_text())["run_id"]
    except (OSError, ValueError, KeyError):
        return None


def _stepping(run_dir: Path, not_run: str | None = None):
    """Whether the run in `run_dir` (another than `not_run`) has all its processes and
    has recorded its first steps."""
    def ready() -> bool:
        rrd = run_dir / "world.rrd"
        return (_run_id(run_dir) not in (None, not_run) and len(run_pids(run_dir)) == 6
                and rrd.exists() and rrd.stat().st_size > 100_000)
    return ready


def test_no_child_outlives_a_sigkilled_launcher_and_each_recording_is_complete(tmp_path, launcher):
    scenario = variant(SCENARIOS / "paper-fig4.toml", tmp_path / "long.toml", duration="60.0")
    run_dir = tmp_path / "run"
    lz = launcher(["run", str(scenario), "--out", str(run_dir), "--listen", free_tcp_endpoint()], run_dir)
    lz.wait_for(_stepping(run_dir), 120, "the first recorded steps")
    pids = run_pids(run_dir)
    server = json.loads((run_dir / "run.json").read_text())["fork_server"]
    # Forked from the launcher's fork server, not started by the launcher itself, and
    # showing their own command line.
    assert _parent(server) == lz.proc.pid
    for role, pid in pids.items():
        assert _parent(pid) == server, role
        assert b" -P -m formation_swarm." + (b"world" if role == "world" else b"agents") in Path(f"/proc/{pid}/cmdline").read_bytes()
    lz.proc.send_signal(signal.SIGKILL)
    lz.proc.wait(10)
    # A bounded wait, not a timing claim: the fork server gets SIGTERM from the kernel when
    # the launcher dies, and the children when the server goes (they also see the
    # launcher's token go); they stop as on Ctrl-C.
    assert _survivors({**pids, "fork server": server}, within=60) == []
    for role in pids:
        path = run_dir / (role.replace("agent-", "agent_") + ".rrd")
        result = recording.verify(path)
        assert result.returncode == 0, (path.name, result.stderr)
    world = json.loads((run_dir / "world.json").read_text())
    assert world["status"] == "interrupted" and 0 < world["steps_done"] < 60000


def test_status_and_stop_from_another_terminal_keep_the_users_files(tmp_path, launcher):
    run_dir = tmp_path / "run"
    short = variant(SCENARIOS / "paper-fig4.toml", tmp_path / "short.toml", duration="0.3")
    first = run_scenario(short, run_dir, "--listen", free_tcp_endpoint())
    assert first.returncode == 0, first.stderr
    assert " INFO " in (run_dir / "agent-1.log").read_text()  # the default level
    # The user's own files in the earlier run's folder, some named like a run's.
    mine = {"notes.txt": "mine", "agent_7.rrd": "not a run's", "world.log.bak": "kept"}
    for name, text in mine.items():
        (run_dir / name).write_text(text)

    scenario = variant(SCENARIOS / "paper-fig4.toml", tmp_path / "long.toml", duration="60.0")
    earlier = _run_id(run_dir)
    lz = launcher(["-q", "run", str(scenario), "--out", str(run_dir), "--listen", free_tcp_endpoint()], run_dir)
    lz.wait_for(_stepping(run_dir, not_run=earlier), 120, "the first recorded steps")
    pids = run_pids(run_dir)
    assert b"WARNING" in Path(f"/proc/{pids['world']}/cmdline").read_bytes()  # -q reached the children

    status = _formation("status", str(run_dir))
    assert status.returncode == 0, status.stderr
    assert f"{run_dir}: running" in status.stdout
    assert "agents alive 5/5: 1 2 3 4 5" in status.stdout and "world: alive" in status.stdout
    assert "steps/s" in status.stdout and "/60000" in status.stdout
    roles = "launcher, world, agent 1, agent 2, agent 3, agent 4, agent 5"
    assert f"  hosts: {socket.gethostname()} ({roles}); router tcp/127.0.0.1:" in status.stdout

    stop = _formation("stop", str(run_dir))
    assert stop.returncode == 0, stop.stderr
    assert stop.stdout.startswith(f"{run_dir}: stopped (interrupted")
    out = lz.wait(60)
    assert out.returncode == 130, out.stderr
    assert "stopping: formation stop" in out.stderr
    assert _survivors(pids, within=10) == []
    s = json.loads((run_dir / "summary.json").read_text())
    assert s["status"] == "interrupted" and 0 < s["steps"] < 60000
    assert s["failure"] == "interrupted by a stop request: formation stop"
    assert recording.verify(run_dir / "recording.rrd").returncode == 0

    for name, text in mine.items():
        assert (run_dir / name).read_text() == text
    for role in pids:  # -q: the children logged warnings and errors only
        assert " INFO " not in (run_dir / f"{role}.log").read_text(), role

    again = _formation("status", str(run_dir))
    assert again.returncode == 3 and again.stdout == f"{run_dir}: not running: it has finished (interrupted)\n"
    late = _formation("stop", str(run_dir))
    assert late.returncode == 2
    assert late.stderr == f"error: {run_dir}: the run is not running: it has finished (interrupted)\n"


def test_a_child_on_another_host_stops_when_the_launchers_token_goes(tmp_path):
    """No parent to watch there (no --launcher-pid): the world and an agent stop, and
    close their recordings, when the launcher's liveliness token goes away."""
    import zenoh

    from formation_swarm.bus import keys
    from formation_swarm.bus.session import client_config, router_config

    endpoint, run_id = free_tcp_endpoint(), "lifecycle0token"
    common = ["--scenario", str(SCENARIOS / "paper-fig4.toml"), "--run-id", run_id, "--run-dir", str(tmp_path),
              "--connect", endpoint, "--startup-timeout", "120"]
    procs: list[subprocess.Popen] = []
    try:
        with zenoh.open(router_config([endpoint])) as router, zenoh.open(client_config([endpoint])) as probe:
            token = router.liveliness().declare_token(keys.alive_launcher(run_id))
            for args in (["-m", "formation_swarm.world", *common], ["-m", "formation_swarm.agents", *common, "--id", "1"]):
                with open(tmp_path / f"{args[1].rsplit('.', 1)[-1]}.log", "wb") as log:
                    procs.append(subprocess.Popen([sys.executable, "-P", *args], cwd=ROOT, stdout=log,
                                                  stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL))

            def tokens(key):
                return [r for r in probe.liveliness().get(key, timeout=1.0) if r.ok is not None]

            # Each declares its own token after it watches the launcher's.
            deadline = time.monotonic() + 120
            while not (tokens(keys.alive_world(run_id)) and tokens(keys.alive_agent_processes(run_id, 1))):
                assert time.monotonic() < deadline and all(p.poll() is None for p in procs), "never came up"
                time.sleep(0.2)
            token.undeclare()
            codes = [p.wait(timeout=60) for p in procs]
        assert codes == [130, 0], (tmp_path / "world.log").read_text()[-2000:]
        world = json.loads((tmp_path / "world.json").read_text())
        assert world["status"] == "interrupted" and "the launcher is gone" in world["reason"]
        assert "the launcher is gone" in (tmp_path / "agents.log").read_text()
        for name in ("world.rrd", "agent_1.rrd"):
            assert recording.verify(tmp_path / name).returncode == 0, name
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.wait()
