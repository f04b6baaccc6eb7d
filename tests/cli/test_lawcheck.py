"""`formation laws` and `formation laws check NAME`, the way a law's author runs them."""

import subprocess
import sys

import pytest

from formation_swarm.cli.lawcheck import pure_checks
from formation_swarm.scenario import registry as laws
from tests.conftest import ROOT

needs_linear = pytest.mark.skipif("linear" not in laws.names(),
                                  reason="examples/linear-law is not installed (pip install -e examples/linear-law)")


def _formation(*args, timeout=240.0):
    return subprocess.run([sys.executable, "-m", "formation_swarm", *args], cwd=ROOT, capture_output=True, text=True,
                          timeout=timeout)


@needs_linear
def test_formation_laws_lists_name_distribution_version_and_docstring():
    got = _formation("laws")
    assert got.returncode == 0, got.stderr
    rows = {line.split()[0]: line.split() for line in got.stdout.splitlines()[1:]}
    assert rows["linear"][1:3] == ["formation-linear-law", "0.1.0"]
    assert "Linear consensus: v_i = k sum_j" in got.stdout
    assert rows["eq7"][1] == "formation-swarm" and "The paper's eq. (7)" in got.stdout


@needs_linear
def test_laws_check_passes_for_the_example_law():
    got = _formation("laws", "check", "linear")
    assert got.returncode == 0, got.stdout + got.stderr
    assert "FAIL" not in got.stdout and got.stdout.rstrip().endswith("checks hold")
    assert "equals the reference to 1e-09: largest difference" in got.stdout


def test_laws_check_fails_a_broken_law_with_exit_1_naming_the_check(law_plugins):
    got = _formation("laws", "check", "broken")
    assert got.returncode == 1, got.stdout + got.stderr
    fails = [line for line in got.stdout.splitlines() if "FAIL" in line]
    assert any("many neighbours: law broken raised ZeroDivisionError: the test law divides by zero" in f
               for f in fails), got.stdout
    assert "distributed run: not run" in got.stdout and "Traceback" not in got.stdout + got.stderr


def test_pure_checks_name_a_wrong_shape_in_2d_and_3d(law_plugins):
    results = pure_checks(laws.get("wrong_shape"), {2: {}, 3: {}}, samples=3)
    failed = {r.what: r.detail for r in results if not r.ok}
    assert failed["finite (2,) velocity, 2D, one neighbour"] == "law wrong_shape returned shape (3,), expected (2,)"
    assert failed["finite (3,) velocity, 3D, no neighbour"] == "law wrong_shape returned shape (4,), expected (3,)"
