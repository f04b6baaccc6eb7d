"""`[sensing] noise`: read as a table or inline, refused in one line naming the field,
written back only when set, and reachable by `--set` and a sweep's axes."""

from __future__ import annotations

import pytest

from formation_swarm.scenario import ScenarioError, dumps, load, loads
from formation_swarm.scenario.model import SensingNoise
from formation_swarm.scenario.paths import with_fields
from tests.conftest import SCENARIOS

FIG4 = (SCENARIOS / "paper-fig4.toml").read_text()


def _with_sensing(text: str) -> str:
    """paper-fig4 with a `[sensing]` table holding `text`."""
    assert "[sensing]" not in FIG4
    return f"{FIG4}\n[sensing]\nrange = 1.5\n{text}"


def test_the_default_is_no_noise_and_both_toml_forms_say_the_same():
    plain = loads(FIG4, "fig4")
    assert plain.sensing_noise == SensingNoise(0.0, 0.0, 0.0)
    inline = loads(_with_sensing("noise = {position = 0.005, passage = 0.01}\n"), "inline")
    table = loads(_with_sensing("\n[sensing.noise]\nposition = 0.005\npassage = 0.01\n"), "table")
    assert inline.sensing_noise == table.sensing_noise == SensingNoise(position=0.005, passage=0.01)
    assert inline == table and inline != plain
    assert loads(_with_sensing("noise = {obstacle = 0}\n")).sensing_noise.obstacle == 0.0  # an integer is a number


@pytest.mark.parametrize("noise, message", [
    ("{position = -0.001}", r"sensing\.noise\.position: must be finite and >= 0, got -0\.001"),
    ("{obstacle = nan}", r"sensing\.noise\.obstacle: must be finite and >= 0, got nan"),
    ("{passage = inf}", r"sensing\.noise\.passage: must be finite and >= 0, got inf"),
    ('{position = "5 mm"}', r"sensing\.noise\.position: expected a standard deviation \(a number\), got '5 mm'"),
    ("{passage = true}", r"sensing\.noise\.passage: expected a standard deviation \(a number\), got True"),
    ("{speed = 0.1}", r"sensing\.noise\.speed: unknown key \(allowed: obstacle, passage, position\)"),
    ("0.005", r"sensing\.noise: expected a table, got float"),
])
def test_a_bad_noise_level_is_refused_in_one_line_naming_the_field(noise, message):
    with pytest.raises(ScenarioError, match=f"^bad: {message}") as err:
        loads(_with_sensing(f"noise = {noise}\n"), "bad")
    assert len(str(err.value).splitlines()) == 1


def test_the_dataclass_itself_refuses_a_bad_level():
    with pytest.raises(ScenarioError, match=r"^sensing\.noise\.obstacle: must be finite and >= 0"):
        SensingNoise(obstacle=-1.0)


def test_noise_is_written_back_only_when_set_and_round_trips():
    plain = load(SCENARIOS / "paper-fig4.toml")
    assert "noise" not in dumps(plain)  # a scenario without noise writes back as before noise existed
    noisy = with_fields(plain, [("sensing.noise.position", 0.005), ("sensing.noise.passage", 0.01)])
    text = dumps(noisy)
    assert "[sensing.noise]\nposition = 0.005\nobstacle = 0.0\npassage = 0.01\n" in text
    again = loads(text, "again")
    assert again == noisy and again.sensing_noise == SensingNoise(position=0.005, passage=0.01)


def test_set_reaches_a_noise_level_and_refuses_a_bad_one_naming_it():
    sc = load(SCENARIOS / "paper-fig4.toml")
    assert with_fields(sc, [("sensing.noise.obstacle", 0.002)]).sensing_noise == SensingNoise(obstacle=0.002)
    with pytest.raises(ScenarioError, match=r"sensing\.noise\.position: must be finite and >= 0, got -1\.0 "
                                            r"\(after --set sensing\.noise\.position\)") as err:
        with_fields(sc, [("sensing.noise.position", -1.0)])
    assert len(str(err.value).splitlines()) == 1
    with pytest.raises(ScenarioError, match=r"sensing\.noise\.angle: unknown key"):
        with_fields(sc, [("sensing.noise.angle", 0.1)])
