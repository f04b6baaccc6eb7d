"""A sensor noise level is a sweep axis like any field (`sensing.noise.position`)."""

from __future__ import annotations

import pytest

from formation_swarm.experiments.spec import SpecError, expand, load_spec
from formation_swarm.scenario import loads
from tests.conftest import SCENARIOS


def test_a_noise_level_is_a_sweep_axis(tmp_path):
    path = tmp_path / "spec.toml"
    path.write_text(f'[sweep]\nscenario = "{SCENARIOS / "paper-fig4.toml"}"\n'
                    '[set]\n"sensing.noise.passage" = 0.01\n'
                    '[[axis]]\nfield = "sensing.noise.position"\nvalues = [0.0, 0.005]\n')
    runs = expand(load_spec(path))
    levels = [loads(r.text, r.name).sensing_noise for r in runs]
    assert [(n.position, n.obstacle, n.passage) for n in levels] == [(0.0, 0.0, 0.01), (0.005, 0.0, 0.01)]


def test_a_negative_noise_axis_is_refused_naming_it(tmp_path):
    path = tmp_path / "spec.toml"
    path.write_text(f'[sweep]\nscenario = "{SCENARIOS / "paper-fig4.toml"}"\n'
                    '[[axis]]\nfield = "sensing.noise.obstacle"\nvalues = [0.01, -0.01]\n')
    with pytest.raises(SpecError, match=r"axis sensing\.noise\.obstacle = -0\.01: sensing\.noise\.obstacle: "
                                        r"must be finite and >= 0"):
        expand(load_spec(path))
