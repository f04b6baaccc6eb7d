"""An installed wheel (`pip install .`, not editable) holds one package, `formation_swarm`,
and the `formation` script; a short swarm runs from it alone, from a folder outside the tree."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import zipfile

import pytest

from tests.conftest import ROOT, SCENARIOS

pytestmark = [pytest.mark.swarm, pytest.mark.slow]


@pytest.fixture(scope="module")
def wheel(tmp_path_factory):
    out = tmp_path_factory.mktemp("wheel")
    had_build = (ROOT / "build").exists()
    built = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", str(out), str(ROOT)],
                           capture_output=True, text=True, timeout=300)
    if not had_build:  # setuptools builds in the tree: leave it as it was
        shutil.rmtree(ROOT / "build", ignore_errors=True)
    assert built.returncode == 0, built.stderr[-3000:]
    (path,) = out.glob("formation_swarm-*.whl")
    return path


def test_the_wheel_holds_one_package_and_the_script(wheel):
    names = zipfile.ZipFile(wheel).namelist()
    tops = {n.split("/")[0] for n in names}
    dist_info = {t for t in tops if t.endswith(".dist-info")}
    assert tops - dist_info == {"formation_swarm"}, sorted(tops)
    for room in ("core", "scenario", "bus", "agents", "world", "launcher", "cli"):
        assert f"formation_swarm/{room}/__init__.py" in names
    (info,) = dist_info
    entry_points = zipfile.ZipFile(wheel).read(f"{info}/entry_points.txt").decode()
    assert "formation = formation_swarm.cli.main:main" in entry_points
    assert "eq7 = formation_swarm.core.laws:eq7" in entry_points


def test_a_short_swarm_runs_from_the_wheel_alone(wheel, tmp_path):
    """Installed with --target beside this venv's dependencies, ahead of the editable copy on
    the path; run from a folder outside the tree, so nothing of the tree can be imported."""
    target = tmp_path / "site"
    done = subprocess.run([sys.executable, "-m", "pip", "install", "--no-deps", "-q", "--target", str(target),
                           str(wheel)], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-3000:]
    scenario = tmp_path / "short.toml"
    scenario.write_text((SCENARIOS / "paper-fig4.toml").read_text().replace("duration = 10.0", "duration = 0.3"))
    assert "duration = 0.3" in scenario.read_text()
    env = {**os.environ, "PYTHONPATH": str(target)}
    where = subprocess.run([sys.executable, "-P", "-c", "import formation_swarm.core.laws as m; print(m.__file__)"],
                           cwd=tmp_path, env=env, capture_output=True, text=True, timeout=60)
    assert where.stdout.strip().startswith(str(target)), where
    run_dir = tmp_path / "run"
    out = subprocess.run([sys.executable, "-P", "-m", "formation_swarm", "-q", "run", str(scenario), "--out",
                          str(run_dir)], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=180)
    assert out.returncode in (0, 4), out.stderr[-3000:]
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["steps"] == 300 and summary["recording"] == "recording.rrd"
    assert summary["collisions"]["pairs"] == 0
