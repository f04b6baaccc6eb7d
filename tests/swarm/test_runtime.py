"""The world and the agents receive on one zenoh thread (`bus.session.RUNTIME`), the router
on zenoh's own: read from the threads of the live processes, which zenoh names after its
runtimes."""

import os
from pathlib import Path

from formation_swarm.bus import session
from tests.conftest import SCENARIOS, run_pids, variant


def _runtimes(pid: int) -> set[str]:
    """The zenoh runtimes that have threads in process `pid` ("app", "rx", "tx", ...)."""
    names = set()
    for task in Path(f"/proc/{pid}/task").iterdir():
        try:
            names.add((task / "comm").read_text().strip())
        except OSError:  # the thread ended
            pass
    return {n.rsplit("-", 1)[0] for n in names if n.rsplit("-", 1)[-1].isdigit()}


def test_a_clients_environment_asks_for_the_runtime_unless_the_user_chose_one():
    assert session.client_env({"PATH": "/bin"}) == {"PATH": "/bin", "ZENOH_RUNTIME": session.RUNTIME}
    assert session.client_env({"ZENOH_RUNTIME": ""})["ZENOH_RUNTIME"] == session.RUNTIME
    mine = "(app: (worker_threads: 2))"
    given = {"ZENOH_RUNTIME": mine}
    assert session.client_env(given) == {"ZENOH_RUNTIME": mine}  # the user's, kept
    assert given == {"ZENOH_RUNTIME": mine}  # a copy: what it was given stays as it was
    before = dict(os.environ)
    assert session.client_env()["PATH"] == os.environ["PATH"]  # this process's, by default
    assert dict(os.environ) == before


def test_the_world_and_agents_receive_on_one_thread_and_the_router_on_zenohs(tmp_path, launcher, monkeypatch):
    monkeypatch.delenv("ZENOH_RUNTIME", raising=False)  # as on a user's machine
    path = variant(SCENARIOS / "paper-fig4.toml", tmp_path / "fig4.toml", duration="30.0")
    run_dir = tmp_path / "run"
    lz = launcher(["run", str(path), "--out", str(run_dir)], run_dir)
    lz.wait_for(lambda: (run_dir / "world.rrd").exists() and (run_dir / "world.rrd").stat().st_size > 50_000,
                90, "the first recorded steps")
    pids = {"launcher (router)": lz.proc.pid} | run_pids(run_dir)
    assert set(pids) == {"launcher (router)", "world", *(f"agent-{i}" for i in range(1, 6))}
    for role, pid in pids.items():
        got = _runtimes(pid)
        if role.startswith("launcher"):
            # One thread that reads every link and also waits for a full queue of one of
            # them would stall them all (docs/benchmarks.md, item 25).
            assert {"rx", "tx", "app"} <= got, (role, got)
        else:
            assert {"app", "tx"} <= got and not got & {"rx", "acc", "net"}, (role, got)
