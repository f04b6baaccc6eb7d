"""The in-process engine (`formation sweep --engine inprocess`): the rows it writes equal a
swarm's, its run folders open like a swarm's, and what it cannot reproduce is refused
naming the field."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from formation_swarm.core.reference import run_reference
from formation_swarm.experiments import cli, open_run
from formation_swarm.experiments.inprocess import NotReproducible, check, refusal, run_folder
from formation_swarm.experiments.results import TIMING_COLUMNS, read_csv, row
from formation_swarm.experiments.spec import expand, load_spec
from formation_swarm.scenario import load, loads
from tests.conftest import SCENARIOS
from tests.experiments.conftest import SweepProc

# Algorithm 1 on a path (one instance at t = 0.706 s) with a sensing cut and a comm cut:
# the comm cut either ends before the instance or outlasts the run.
FAULTS = """
[[fault]]
at = 0.1
duration = 0.3
kind = "drop-link"
link = [3, 2]
layer = "sensing"

[[fault]]
at = 0.0
duration = 1.0
kind = "drop-link"
link = [3, 4]
layer = "comm"
"""
SPEC = """[sweep]
scenario = "base.toml"

[[axis]]
field = "fault[1].duration"
values = [0.2, 2.0]

[jitter]
start = 0.01
"""


def _faulty(tmp_path: Path, faults: str = FAULTS) -> Path:
    base = tmp_path / "base.toml"
    base.write_text((SCENARIOS / "algorithm1-path6.toml").read_text() + faults)
    return base


def test_inprocess_rows_equal_the_swarms_with_sensing_and_comm_faults(tmp_path):
    _faulty(tmp_path)
    spec = tmp_path / "spec.toml"
    spec.write_text(SPEC)
    out = tmp_path / "out"
    sp = SweepProc([spec, "--engine", "inprocess", "--jobs", "2", "--verify", "2"], out)
    try:
        done = sp.wait(300)
    finally:
        sp.cleanup()
    assert done.returncode == 0, done.stderr[-3000:]
    assert done.stderr.count("[verify]") == 2 and "above" not in done.stderr, done.stderr[-2000:]
    ours = read_csv(out / "results.csv")
    runs = expand(load_spec(spec))
    theirs = [row(load_spec(spec), r, out / "verify" / r.name, None) for r in runs]
    assert len(ours) == len(theirs) == 2
    # agreement_warnings: the agents a cut leaves without a value; a swarm may count more,
    # agents whose neighbour's round timed out on the wall clock (experiments/inprocess.py)
    keep = [c for c in ours[0] if c not in (*TIMING_COLUMNS, "agreement_warnings")]
    for a, b in zip(ours, theirs):
        assert {c: a[c] for c in keep} == {c: b[c] for c in keep}
        assert a["agreement_warnings"] <= b["agreement_warnings"]
    assert [r["agreement_warnings"] for r in ours] == [0, 1], "the comm cut reaches the instance in one point"
    assert {r["agreements"] for r in ours} == {1}


def test_an_inprocess_run_folder_opens_as_a_swarms(tmp_path):
    sc = loads((SCENARIOS / "paper-fig3.toml").read_text().replace("duration = 10.0", "duration = 0.3"), "fig3")
    summary = run_folder(sc, tmp_path / "run")
    assert summary["engine"] == "inprocess" and summary["status"] == "unsafe"
    assert summary["collisions"]["pairs"] >= 1 and summary["min_distance"]["value"] < sc.control.collision_distance
    got = open_run(tmp_path / "run")
    assert np.array_equal(got.s, run_reference(sc).s) and got.ids == sc.ids
    from formation_swarm.tools.report import report

    assert all(p.exists() for p in report(tmp_path / "run", load(tmp_path / "run" / "scenario.toml")))


def _with(text: str, extra: str):
    return loads((SCENARIOS / "paper-fig4.toml").read_text() + extra, "fig4")


@pytest.mark.parametrize(("extra", "field"), [
    ('\n[[fault]]\nat = 1.0\nduration = 1.0\nkind = "kill"\nagent = 3\nrestart = true\n', "fault[0].restart"),
    ('\n[[fault]]\nat = 0.0\nduration = 1.0\nkind = "loss"\nprobability = 0.2\n', "fault[0].kind = 'loss'"),
    ('\n[[fault]]\nat = 0.0\nduration = 1.0\nkind = "delay"\nseconds = 0.01\n', "fault[0].kind = 'delay'"),
    ('\n[world]\nkind = "ros2"\n', "world.kind = 'ros2'"),
])
def test_what_the_reference_does_not_model_is_refused_naming_the_field(extra, field):
    sc = _with("", extra)
    assert refusal(sc).startswith(field)
    with pytest.raises(NotReproducible, match=r"^fig4: " + field.replace("[", r"\[").replace("]", r"\]")):
        check(sc)


def test_real_time_is_refused_and_a_kill_that_stays_is_not():
    kill = _with("", '\n[[fault]]\nat = 1.0\nkind = "kill"\nagent = 3\n')
    assert refusal(kill) is None
    assert refusal(kill, mode="realtime").startswith("mode realtime")


def test_a_sweep_the_engine_cannot_reproduce_is_refused_in_one_line_before_anything_runs(tmp_path, capsys):
    (tmp_path / "base.toml").write_text((SCENARIOS / "paper-fig4.toml").read_text()
                                        + '\n[[fault]]\nat = 1.0\nduration = 1.0\nkind = "kill"\nagent = 3\nrestart = true\n')
    (tmp_path / "spec.toml").write_text('[sweep]\nscenario = "base.toml"\n')
    assert cli.main([str(tmp_path / "spec.toml"), "--out", str(tmp_path / "out"), "--engine", "inprocess"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "fault[0].restart" in err[0], err
    assert not any((tmp_path / "out" / "runs").glob("*/summary.json"))


def test_a_comm_cut_that_ends_after_an_instance_began_is_refused(tmp_path):
    sc = load(_faulty(tmp_path))  # the comm cut lasts 1.0 s, past the instance at 0.706 s
    with pytest.raises(NotReproducible, match=r"fault\[1\] \(drop-link, layer comm\).*catch up"):
        run_folder(sc, tmp_path / "run")
    assert not (tmp_path / "run" / "summary.json").exists()


def test_a_sweep_axis_may_name_one_coordinate_of_a_vector(tmp_path):
    (tmp_path / "base.toml").write_text((SCENARIOS / "paper-fig4.toml").read_text())
    (tmp_path / "spec.toml").write_text('[sweep]\nscenario = "base.toml"\n\n[[axis]]\nfield = "agent[2].start[0]"\n'
                                        'values = [1.0, 1.5]\n')
    runs = expand(load_spec(tmp_path / "spec.toml"))
    base = load(tmp_path / "base.toml").agent(3).start
    assert [loads(r.text, r.name).agent(3).start for r in runs] == [(1.0, base[1]), (1.5, base[1])]
