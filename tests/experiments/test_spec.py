"""The sweep spec: refusals in one line naming the spec file and the field (exit 2, no
folder made), and the expansion: seeds from the base seed, the point and the repeat,
jittered starts, the grid and the random samples."""

from __future__ import annotations

import re
import subprocess
import sys

import numpy as np
import pytest

from formation_swarm.experiments.cli import main
from formation_swarm.experiments.spec import expand, load_spec, parse_path
from formation_swarm.scenario import loads
from tests.conftest import ROOT, SCENARIOS


def _spec(tmp_path, body: str, scenario: str = "paper-fig4.toml"):
    path = tmp_path / "spec.toml"
    path.write_text(f'[sweep]\nscenario = "{SCENARIOS / scenario}"\n' + body)
    return path


@pytest.mark.parametrize("axis, message", [
    ('field = "control.dd"\nvalues = [1.0]', r"axis control\.dd = 1\.0: control\.dd: unknown key"),
    ('field = "control.alpha"\nvalues = [1.0, -2.0]', r"axis control\.alpha = -2\.0: control\.alpha: must be positive"),
    ('field = "control.d"\nvalues = []', r"axis control\.d: values is empty"),
    ('field = "fault[0].probability"\nvalues = [0.1]', r"axis fault\[0\]\.probability: the scenario has no fault\[0\]"),
    ('field = "obstacle[1].radius"\nvalues = [0.1]', r"axis obstacle\[1\]\.radius: the scenario has no obstacle\[1\]"),
    ('field = "sensor.range"\nvalues = [1.0]', r"axis sensor\.range: the scenario has no table sensor"),
])
def test_a_bad_spec_is_refused_in_one_line_and_nothing_is_made(tmp_path, capsys, axis, message):
    spec = _spec(tmp_path, f"[[axis]]\n{axis}\n")
    out = tmp_path / "out"
    assert main([str(spec), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1, err
    assert err.startswith(f"error: {spec}: ")
    assert re.search(message, err), err
    assert not out.exists()


def test_formation_sweep_refuses_through_the_launcher_cli(tmp_path):
    spec = _spec(tmp_path, '[[axis]]\nfield = "fault[0].probability"\nvalues = [0.1]\n')
    p = subprocess.run([sys.executable, "-m", "formation_swarm", "sweep", str(spec), "--out", str(tmp_path / "out")],
                       cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert p.returncode == 2 and p.stderr.strip().splitlines() == [
        f"error: {spec}: axis fault[0].probability: the scenario has no fault[0] (it has 0 [[fault]] tables)"]
    assert not (tmp_path / "out").exists()


def test_paths_reach_array_of_tables_entries():
    assert parse_path("fault[0].probability", "x") == ("fault", 0, "probability")
    assert parse_path("agent[2].start[1]", "x") == ("agent", 2, "start", 1)


def test_runs_get_seeds_from_point_and_repeat_and_jittered_starts_from_their_seed(tmp_path):
    spec = load_spec(_spec(tmp_path, 'repeats = 3\n[[axis]]\nfield = "control.d"\nvalues = [0.4, 0.5]\n'
                                     '[[axis]]\nfield = "agent[2].start"\nvalues = [[1.3, 1.2], [1.5, 1.5]]\n'
                                     '[jitter]\nstart = 0.02\n'))
    runs = expand(spec)
    assert len(runs) == 2 * 2 * 3 and [r.name for r in runs[:4]] == ["p000-r00", "p000-r01", "p000-r02", "p001-r00"]
    assert expand(spec) == runs  # deterministic
    assert len({r.seed for r in runs}) == len(runs)
    base = loads((SCENARIOS / "paper-fig4.toml").read_text())
    for r in runs:
        sc = loads(r.text)
        assert sc.run.seed == r.seed and sc.control.d == r.values[0]
        starts = {a.id: np.array(a.start) for a in sc.agents}
        want = {a.id: np.array(a.start) for a in base.agents} | {3: np.array(r.values[1])}
        assert np.array_equal(starts[1], want[1])  # the leader is not jittered
        for i in (2, 3, 4, 5):
            assert 0 < np.abs(starts[i] - want[i]).max() <= 0.02
    # Another repeat of the same point: another seed, other starts.
    assert loads(runs[0].text).agents[1].start != loads(runs[1].text).agents[1].start


def test_uniform_axes_are_drawn_samples_times_from_the_base_seed(tmp_path):
    spec = load_spec(_spec(tmp_path, 'samples = 5\n[[axis]]\nfield = "control.beta"\nuniform = [2.0, 4.0]\n'
                                     '[[axis]]\nfield = "control.d"\nvalues = [0.4, 0.5]\n'))
    runs = expand(spec)
    assert len(runs) == 10 and expand(spec) == runs
    betas = [r.values[0] for r in runs]
    assert all(2.0 <= b < 4.0 for b in betas) and len(set(betas)) == 5
    assert betas[:5] == betas[5:] and {r.values[1] for r in runs[:5]} == {0.4}
    with pytest.raises(ValueError, match=r"sweep\.samples: missing"):
        load_spec(_spec(tmp_path, '[[axis]]\nfield = "control.beta"\nuniform = [2.0, 4.0]\n'))


@pytest.mark.parametrize("path", sorted(p for p in (ROOT / "sweeps").glob("*.toml") if not p.stem.endswith("-base")),
                         ids=lambda p: p.name)
def test_the_shipped_sweep_specs_expand_into_valid_scenarios(path):
    spec = load_spec(path)
    runs = expand(spec)
    assert len(runs) == len(set(r.seed for r in runs)) > 1
    for r in runs:
        sc = loads(r.text, r.name)
        assert sc.run.seed == r.seed


def test_a_set_table_changes_every_run_and_is_refused_naming_its_field(tmp_path, capsys):
    spec = load_spec(_spec(tmp_path, '[[axis]]\nfield = "control.d"\nvalues = [0.4, 0.5]\n\n'
                                     '[set]\n"control.eps" = 0.07\nagent = {}\n[set.scenario]\nduration = 0.5\n'))
    runs = expand(spec)
    assert len(runs) == 2
    for r in runs:
        sc = loads(r.text, r.name)
        assert sc.control.eps == 0.07 and sc.run.duration == 0.5
    assert [loads(r.text, r.name).control.d for r in runs] == [0.4, 0.5]
    for body, message in (('[set]\n"control.eps" = -1.0\n', r"set control\.eps: control\.eps: must be positive"),
                          ('[set]\n"control.epz" = 1.0\n', r"set control\.epz: control\.epz: unknown key"),
                          ('[[axis]]\nfield = "control.d"\nvalues = [0.4]\n[set]\n"control.d" = 0.3\n',
                           r"set control\.d: also an axis")):
        path = _spec(tmp_path, body)
        assert main([str(path), "--out", str(tmp_path / "out")]) == 2
        err = capsys.readouterr().err
        assert len(err.strip().splitlines()) == 1 and re.search(message, err), err
