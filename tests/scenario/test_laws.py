"""scenario/registry.py: `[control] law` resolved through the entry points, `[control.params]`
read, validated by the law and written back."""

import numpy as np
import pytest

from formation_swarm.cli import main as cli
from formation_swarm.cli.lawcheck import STANDARD
from formation_swarm.core import laws as core_laws
from formation_swarm.scenario import ScenarioError, dumps, loads, registry as laws
from formation_swarm.scenario.files import tables_to_toml, to_tables

needs_linear = pytest.mark.skipif("linear" not in laws.names(),
                                  reason="examples/linear-law is not installed (pip install -e examples/linear-law)")


def _with(law: str, params: str = "", control: str = "") -> str:
    text = STANDARD.replace('law = "eq7"', f'law = "{law}"{control}')
    return text + (f"\n[control.params]\n{params}\n" if params else "")


def test_the_builtins_are_this_distributions_entry_points_on_the_users_path():
    for name in ("eq6", "eq7"):
        law = laws.get(name)
        assert law.fn is getattr(core_laws, name) and law.builtin
        assert law.dist == "formation-swarm" and law.version
    sc = loads(STANDARD)
    assert sc.agent_params(2).law is core_laws.eq7 and sc.agent_params(2).law_params["beta"] == 3.0


def test_an_unknown_law_is_refused_in_one_line_naming_control_law(tmp_path, capsys):
    path = tmp_path / "x.toml"
    path.write_text(_with("nope"))
    assert cli.main(["check", str(path)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "control.law: no installed law 'nope'; installed: eq6, eq7" in err


def test_params_are_read_only_and_round_trip_through_the_run_folders_text(law_plugins):
    sc = loads(_with("broken", "k = 2\ngains = [[1.0, 2.0], [3.0, 4.0]]").replace("beta = 3.0\n", ""))
    assert sc.control.beta is None and sc.stiffness is None  # no alpha/beta needed, no Theorem 1 check
    view = sc.agent_params(2).law_params
    assert view["k"] == 2.0 and view["gains"].shape == (2, 2)
    with pytest.raises(ValueError):
        view["gains"][0, 0] = 9.0
    with pytest.raises(TypeError):
        view["k"] = 3.0
    back = loads(dumps(sc))
    assert back == sc and "[control.params]" in dumps(sc)
    tables = to_tables(sc)
    tables["control"]["params"]["k"] = 5.0  # as a sweep edits a scenario
    assert loads(tables_to_toml(tables)).control.params["k"] == 5.0


def test_a_param_that_is_not_a_number_or_array_is_refused_naming_it(law_plugins):
    for bad in ('k = "fast"', "k = [1.0, [2.0]]", "k = true"):
        with pytest.raises(ScenarioError, match=r"control\.params\.k: expected a number or an array"):
            loads(_with("broken", bad))


@needs_linear
def test_the_laws_validate_refuses_a_bad_param_naming_control_params_key():
    with pytest.raises(ScenarioError, match=r"control\.params\.k: must be a positive number, got -1\.0"):
        loads(_with("linear", "k = -1.0"))
    with pytest.raises(ScenarioError, match=r"control\.params\.k: required"):
        loads(_with("linear"))
    sc = loads(_with("linear", "k = 2.0"))
    assert np.array_equal(sc.agent_params(3).offset, [1.0, 1.0])
