"""What `formation run` puts in the run folder and how it starts its children: the
resolved scenario (after `--rate`) that every process and every later reader loads, and
children that a folder of look-alike packages in the working directory cannot hijack."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np

from formation_swarm.core.reference import run_reference
from formation_swarm.recording.read import read_trajectories
from formation_swarm.scenario import load
from formation_swarm.scenario.modes import at_rate
from tests.conftest import SCENARIOS, kill_run, variant

HOSTILE = "import pathlib, sys\npathlib.Path({marker!r}).write_text(__name__)\nsys.exit(97)\n"


def _formation(args: list[str], cwd: Path, run_dir: Path, timeout: float = 240.0) -> subprocess.CompletedProcess:
    """The installed `formation` entry point, run from `cwd`; its processes stopped by pid."""
    exe = Path(sys.executable).parent / "formation"
    proc = subprocess.Popen([str(exe), *args], cwd=cwd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        out, err = proc.communicate(timeout=timeout)
        return subprocess.CompletedProcess(proc.args, proc.returncode, out, err)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        kill_run(run_dir)


def test_a_folder_of_look_alike_packages_cannot_shadow_the_project(tmp_path):
    stranger = tmp_path / "stranger"
    marker = tmp_path / "stranger-ran"
    for pkg in ("agents", "world", "bus", "core", "scenario", "recording", "launcher"):
        (stranger / pkg).mkdir(parents=True)
        for name in ("__init__.py", "__main__.py"):
            (stranger / pkg / name).write_text(HOSTILE.format(marker=str(marker)))
    scenario = variant(SCENARIOS / "paper-fig4.toml", tmp_path / "short.toml", duration="0.3")
    run_dir = tmp_path / "run"
    out = _formation(["run", str(scenario), "--out", str(run_dir)], stranger, run_dir)
    assert out.returncode == 0, out.stderr[-2000:]
    assert not marker.exists(), f"the stranger's {marker.read_text()} ran"
    tr = read_trajectories(run_dir)
    np.testing.assert_allclose(tr.s, run_reference(load(scenario)).s, rtol=0, atol=1e-9)


def test_the_run_folder_holds_the_resolved_scenario_every_reader_uses(tmp_path):
    scenario = variant(SCENARIOS / "paper-fig4.toml", tmp_path / "rt.toml", duration="0.2")
    run_dir = tmp_path / "run"
    out = _formation(["run", str(scenario), "--out", str(run_dir), "--mode", "realtime", "--rate", "50"],
                     tmp_path, run_dir)
    assert out.returncode == 0, out.stderr[-2000:]
    resolved = load(run_dir / "scenario.toml")
    assert resolved == at_rate(load(scenario), 50.0) and resolved.run.dt == 0.02
    info = json.loads((run_dir / "run.json").read_text())
    assert Path(info["scenario_path"]) == (run_dir / "scenario.toml").resolve()
    world = json.loads((run_dir / "world.json").read_text())
    assert world["dt"] == 0.02 and world["steps"] == 10  # the world ran the resolved file
    # `formation report` reads the run's own file, not the original path.
    scenario.unlink()
    rep = _formation(["report", str(run_dir)], tmp_path, run_dir)
    assert rep.returncode == 0, rep.stderr[-2000:]
    assert (run_dir / "report" / "overview.png").is_file()
