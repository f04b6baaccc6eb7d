"""The Python API for notebooks (experiments/__init__.py): one run from a file or from a
Scenario built in Python, as a summary and numpy arrays; a sweep as rows and a DataFrame."""

from __future__ import annotations

import dataclasses
import importlib.metadata
import json
import subprocess
import sys

import numpy as np
import pytest

# Every module a sweep loads: none may hide the API's names.
import formation_swarm
import formation_swarm.experiments.cli
import formation_swarm.experiments.cluster
from formation_swarm import experiments
from formation_swarm.scenario import ScenarioError, load
from tests.conftest import SCENARIOS, kill_run, variant

TIMING = {"wall_time", "steps_per_second"}


@pytest.fixture
def fig4(tmp_path):
    return variant(SCENARIOS / "paper-fig4.toml", tmp_path / "fig4.toml", duration="0.3")


@pytest.fixture
def run_dirs(tmp_path):
    made = []

    def make(name: str):
        made.append(tmp_path / name)
        return made[-1]

    yield make
    for d in made:  # a failed test leaves no swarm behind
        kill_run(d)


def test_a_run_from_a_file_and_from_a_scenario_object_gives_the_same_arrays(fig4, run_dirs):
    a = experiments.run(fig4, run_dirs("file"))
    sc = load(fig4)
    assert a.status == "completed" and a.summary == json.loads((a.run_dir / "summary.json").read_text())
    steps = round(sc.run.duration / sc.run.dt)
    assert a.ids == tuple(ag.id for ag in sc.agents)
    assert a.s.shape[1:] == (sc.n, 2) and a.t.shape == a.s.shape[:1] and steps <= len(a.t) <= steps + 1
    assert np.allclose(a.s[0], [ag.start for ag in sc.agents])
    b = experiments.run(sc, run_dirs("object"))  # the same scenario, written by the API
    assert np.array_equal(a.t, b.t) and np.array_equal(a.s, b.s)
    c = experiments.run(dataclasses.replace(sc, control=dataclasses.replace(sc.control, d=0.3)), run_dirs("d03"))
    assert c.s.shape == a.s.shape and not np.array_equal(c.s, a.s)  # the object's change did reach the run
    again = formation_swarm.open_run(a.run_dir)  # a finished folder, read back through the package's API
    assert again.summary == a.summary and again.ids == a.ids and np.array_equal(again.s, a.s)


def test_the_package_is_the_api(tmp_path):
    """`import formation_swarm as fs` gives the documented names, the same objects as their
    rooms', and loads none of them until used; open_run refuses a folder with no summary."""
    assert {"load", "loads", "Scenario", "ScenarioError", "run", "open_run", "sweep", "read_sweep"} <= set(
        dir(formation_swarm))
    assert formation_swarm.load is load and formation_swarm.run is experiments.run
    assert formation_swarm.__version__ == importlib.metadata.version("formation-swarm")
    code = "import sys, formation_swarm; print(sorted(m for m in ('numpy', 'zenoh', 'rerun') if m in sys.modules))"
    out = subprocess.run([sys.executable, "-P", "-c", code], capture_output=True, text=True, timeout=60)
    assert out.stdout.strip() == "[]", out.stderr
    with pytest.raises(RuntimeError, match="not a finished run folder"):
        formation_swarm.open_run(tmp_path)
    with pytest.raises(AttributeError, match="no attribute 'nope'"):
        formation_swarm.nope  # noqa: B018


def test_a_refused_scenario_raises_the_message_formation_run_prints(fig4, tmp_path):
    bad = variant(fig4, tmp_path / "bad.toml", dt="-0.001")
    with pytest.raises(ScenarioError, match=r"bad\.toml.*dt"):
        experiments.run(bad, tmp_path / "bad-run")
    assert not (tmp_path / "bad-run" / "summary.json").exists()


def test_a_sweep_gives_its_rows_and_a_dataframe(local_sweep, monkeypatch):
    # Resumed through the API: what another test left unfinished runs again, the rest is kept.
    sw = experiments.sweep(local_sweep.spec, local_sweep.out, progress=None)
    strip = lambda rows: [{k: v for k, v in r.items() if k not in TIMING} for r in rows]  # noqa: E731
    assert strip(sw.rows) == strip(local_sweep.rows)
    assert [p["control.d"] for p in sw.points] == [0.45, 0.5]
    assert experiments.read_sweep(local_sweep.out) == sw
    pd = pytest.importorskip("pandas")
    df = sw.dataframe()
    assert isinstance(df, pd.DataFrame) and list(df.columns) == list(sw.rows[0]) and len(df) == 4
    assert df["min_distance"].tolist() == [r["min_distance"] for r in sw.rows]
    assert sw.dataframe("points")["success_rate"].tolist() == [1.0, 1.0]
    monkeypatch.setitem(sys.modules, "pandas", None)  # as if pandas were not installed
    with pytest.raises(ImportError, match=r"needs pandas.*\.rows are plain dicts"):
        sw.dataframe()
