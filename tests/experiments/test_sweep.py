"""A whole sweep on this machine: its tables, figure and record, resuming, a changed spec,
Ctrl-C, and a run reproduced from its own scenario.toml."""

from __future__ import annotations

import json
import signal
import time

import numpy as np

from formation_swarm.experiments.results import read_csv
from formation_swarm.recording.read import read_trajectories
from formation_swarm.scenario import load
from tests.conftest import SCENARIOS, pid_alive, run_pids, run_scenario

RUNS = ["p000-r00", "p000-r01", "p001-r00", "p001-r01"]
TIMING = {"wall_time", "steps_per_second"}


def _run_ids(out) -> dict[str, str]:
    return {r.name: json.loads((r / "summary.json").read_text())["run_id"] for r in sorted((out / "runs").iterdir())
            if (r / "summary.json").exists()}


def test_a_local_sweep_writes_its_tables_figure_and_record(local_sweep):
    rows = local_sweep.rows
    assert list(rows[0]) == ["run", "point", "repeat", "seed", "control.d", "status", "min_distance", "collisions",
                             "min_obstacle_distance", "final_formation_error", "convergence_time", "agreements",
                             "agreement_warnings", "wall_time", "steps_per_second", "failure"]
    assert [r["run"] for r in rows] == RUNS
    assert [(r["point"], r["repeat"], r["control.d"]) for r in rows] == [(0, 0, 0.45), (0, 1, 0.45), (1, 0, 0.5),
                                                                         (1, 1, 0.5)]
    for r in rows:  # each row is its run folder's summary
        s = json.loads((local_sweep.out / "runs" / r["run"] / "summary.json").read_text())
        assert r["status"] == s["status"] == "completed" and r["min_distance"] == s["min_distance"]["value"]
        assert r["collisions"] == 0 and r["agreements"] == 0 and r["agreement_warnings"] == 0
        assert r["wall_time"] == s["wall_time"] and r["min_obstacle_distance"] is None
        assert load(local_sweep.out / "runs" / r["run"] / "scenario.toml").run.seed == r["seed"]
    assert len({r["seed"] for r in rows}) == 4
    points = read_csv(local_sweep.out / "points.csv")
    assert [(p["point"], p["control.d"], p["runs"], p["safe"]) for p in points] == [(0, 0.45, 2, 2), (1, 0.5, 2, 2)]
    for p in points:
        assert p["success_rate"] == 1.0 and 0.3 < p["success_rate_low"] < 0.4 and p["success_rate_high"] == 1.0
        mine = [r["min_distance"] for r in rows if r["point"] == p["point"]]
        assert p["min_distance_min"] == min(mine) and p["min_distance_median"] == np.median(mine)
    png = (local_sweep.out / "report.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 20_000
    record = json.loads((local_sweep.out / "sweep.json").read_text())
    assert len(record["spec_sha256"]) == 64 and record["version"] and record["axes"] == ["control.d"]
    for name in RUNS:
        assert record["runs"][name]["started"] < record["runs"][name]["ended"]
    assert "4/4 done, 0 failed, 0 unsafe" in local_sweep.stderr


def test_a_resumed_sweep_runs_only_what_is_missing(local_sweep, sweeping):
    before = _run_ids(local_sweep.out)
    again = sweeping([local_sweep.spec], local_sweep.out).wait()
    assert again.returncode == 0, again.stderr
    assert "4 of 4 runs already finished, running 0" in again.stderr and _run_ids(local_sweep.out) == before
    (local_sweep.out / "runs" / "p001-r00" / "summary.json").unlink()
    again = sweeping([local_sweep.spec], local_sweep.out).wait()
    assert again.returncode == 0, again.stderr
    after = _run_ids(local_sweep.out)
    assert [n for n in RUNS if after[n] != before.get(n)] == ["p001-r00"]
    # The same seed and scenario: the same row, timing aside.
    strip = [{k: v for k, v in r.items() if k not in TIMING} for r in read_csv(local_sweep.out / "results.csv")]
    assert strip == [{k: v for k, v in r.items() if k not in TIMING} for r in local_sweep.rows]


def test_a_changed_spec_is_refused_without_fresh(local_sweep, sweeping):
    changed = local_sweep.spec.with_name("changed.toml")
    changed.write_text(local_sweep.spec.read_text().replace("[0.45, 0.5]", "[0.45, 0.55]"))
    before = _run_ids(local_sweep.out)
    p = sweeping([changed], local_sweep.out).wait()
    assert p.returncode == 2 and p.stderr.strip().splitlines() == [
        f"error: --out {local_sweep.out}: holds a sweep of another spec (the spec or its scenario changed); "
        f"give --fresh to delete its runs and start again, or another --out"]
    assert _run_ids(local_sweep.out) == before


def test_sigterm_stops_the_runs_in_flight_and_keeps_the_finished(local_sweep, sweeping):
    run_dir = local_sweep.out / "runs" / "p000-r01"
    old = json.loads((run_dir / "run.json").read_text())["run_id"]
    (run_dir / "summary.json").unlink()
    before = _run_ids(local_sweep.out)

    def started() -> bool:  # the world and five agents of a new run
        try:
            return json.loads((run_dir / "run.json").read_text())["run_id"] != old and len(run_pids(run_dir)) == 6
        except (OSError, ValueError, KeyError):
            return False

    sp = sweeping([local_sweep.spec], local_sweep.out)
    deadline = time.monotonic() + 120
    while not started() and time.monotonic() < deadline and sp.proc.poll() is None:
        time.sleep(0.05)
    assert started(), sp.proc.poll()
    launcher = json.loads((run_dir / "run.json").read_text())["launcher_pid"]
    pids = [launcher, *run_pids(run_dir).values()]
    sp.proc.send_signal(signal.SIGTERM)
    done = sp.wait(60)
    assert done.returncode == 130, done.stderr
    assert not [p for p in pids if pid_alive(p)]
    after = _run_ids(local_sweep.out)
    assert after.pop("p000-r01") != old and after == before  # the finished ones kept
    assert json.loads((run_dir / "summary.json").read_text())["status"] == "interrupted"  # not finished
    assert [r["run"] for r in read_csv(local_sweep.out / "results.csv")] == ["p000-r00", "p001-r00", "p001-r01"]


def test_a_run_is_reproduced_by_its_scenario_toml_alone(local_sweep, tmp_path):
    run_dir = local_sweep.out / "runs" / "p001-r01"
    sc = load(run_dir / "scenario.toml")
    base = load(SCENARIOS / "paper-fig4.toml")
    assert sc.agents[1].start != base.agents[1].start and sc.control.d == 0.5  # jittered, the axis written in
    done = run_scenario(run_dir / "scenario.toml", tmp_path / "again")
    assert done.returncode == 0, done.stderr[-3000:]
    a, b = read_trajectories(run_dir), read_trajectories(tmp_path / "again")
    assert a.s.shape == b.s.shape and np.array_equal(a.s, b.s)
