"""The live view in a real viewer: a run streams to its Rerun proxy (`--serve`) while each
process writes its own .rrd; a headless viewer joins mid-run (`formation view RUN_DIR`)
and takes a screenshot that shows the agents (checked by its pixels); the viewer closing
changes nothing for the run; and the merged recording is the same with and without the
stream.

The headless viewer renders with Mesa's Vulkan software rasteriser (Debian's
mesa-vulkan-drivers, which .ci/run installs). At 1920x1080 that renderer failed with
texture validation errors; 1600x900 works.
"""

from __future__ import annotations

import glob
import json
import os
import subprocess
import sys

import matplotlib.image
import numpy as np
import pytest

import recording
from bus.session import free_tcp_endpoint
from recording.read import read_scalars, read_text_log
from tests.conftest import ROOT, SCENARIOS, kill_run, pid_alive, run_pids, run_scenario, variant
from tests.swarm.test_lifecycle import _formation, _stepping, _survivors

needs_vulkan = pytest.mark.skipif(not glob.glob("/usr/share/vulkan/icd.d/lvp_icd*.json"),
                                  reason="no Vulkan software renderer: apt-get install mesa-vulkan-drivers (.ci/run does)")
VIEWER = ["--headless", "--renderer", "vulkan", "--window-size", "1600x900"]
AGENT_BLUE, LEADER_RED = (60, 120, 230), (230, 60, 60)  # world.recorder's colours


def _agent_pixels(png) -> tuple[int, int]:
    """(follower-blue, leader-red) pixels in the World view (the left part of the layout)."""
    rgb = matplotlib.image.imread(png)[..., :3]
    h, w = rgb.shape[:2]
    view = rgb[int(0.08 * h):int(0.70 * h), :int(0.58 * w)]
    r, g, b = view[..., 0], view[..., 1], view[..., 2]
    blue = (b > 0.6) & (b - r > 0.3)
    red = (r > 0.6) & (r - g > 0.35) & (r - b > 0.35)
    return int(blue.sum()), int(red.sum())


@needs_vulkan
def test_a_headless_viewer_joins_mid_run_and_shows_the_agents(tmp_path, launcher):
    xdg = tmp_path / "xdg"
    xdg.mkdir(mode=0o700)
    env = {**os.environ, "XDG_RUNTIME_DIR": str(xdg)}
    scenario = variant(SCENARIOS / "paper-fig4.toml", tmp_path / "long.toml", duration="60.0")
    run_dir = tmp_path / "run"
    lz = launcher(["run", str(scenario), "--out", str(run_dir), "--listen", free_tcp_endpoint(), "--serve", "0"],
                  run_dir)
    lz.wait_for(_stepping(run_dir), 120, "the first recorded steps")
    info = json.loads((run_dir / "run.json").read_text())
    assert info["stream"].startswith("rerun+http://127.0.0.1:") and pid_alive(info["live_processes"]["rerun-proxy"])
    pids = run_pids(run_dir)

    # The viewer may take its screenshot before the proxy's replay has reached it: a few
    # tries while the run goes on (each is a viewer that joins and closes).
    for attempt in range(3):
        shot = tmp_path / f"shot{attempt}.png"
        view = subprocess.run([sys.executable, "-m", "launcher", "view", str(run_dir), "--", *VIEWER,
                               "--screenshot-to", str(shot)], cwd=ROOT, env=env, capture_output=True, text=True,
                              timeout=180)
        assert view.returncode == 0, view.stderr[-2000:]
        blue, red = _agent_pixels(shot)
        if blue > 1000 and red > 100:
            break
    assert blue > 1000 and red > 100, f"no agents in the screenshot ({blue} blue, {red} red pixels)"

    # The viewer has gone; the run has not noticed.
    status = _formation("status", str(run_dir))
    assert status.returncode == 0 and "agents alive 5/5" in status.stdout, status.stdout
    stop = _formation("stop", str(run_dir))
    assert stop.returncode == 0, stop.stderr
    out = lz.wait(60)
    assert out.returncode == 130, out.stderr
    assert "live view: rerun rerun+http://" in out.stderr and "/?url=rerun%2Bhttp" in out.stderr
    assert _survivors({**pids, "rerun-proxy": info["live_processes"]["rerun-proxy"]}, within=20) == []
    for role in pids:
        path = run_dir / (role.replace("agent-", "agent_") + ".rrd")
        assert recording.verify(path).returncode == 0, path.name
    assert recording.verify(run_dir / "recording.rrd").returncode == 0


def _content(rrd):
    """Every Scalars series of the recording and the world's event log."""
    series = {}
    for prefix in ("world", "metrics", "agents"):
        series.update(read_scalars(rrd, prefix))
    return series, read_text_log(rrd, "log/world")


def test_the_merged_recording_is_the_same_with_and_without_the_live_stream(tmp_path):
    scenario = variant(SCENARIOS / "paper-fig4.toml", tmp_path / "short.toml", duration="1.0")
    plain = run_scenario(scenario, tmp_path / "plain", "--listen", free_tcp_endpoint())
    live = run_scenario(scenario, tmp_path / "live", "--listen", free_tcp_endpoint(), "--serve", "0")
    assert plain.returncode == 0, plain.stderr
    assert live.returncode == 0, live.stderr
    assert "stream" not in json.loads((tmp_path / "plain" / "run.json").read_text())
    assert json.loads((tmp_path / "live" / "run.json").read_text())["stream"].startswith("rerun+http://")
    (a, log_a), (b, log_b) = _content(tmp_path / "plain" / "recording.rrd"), _content(tmp_path / "live" / "recording.rrd")
    assert sorted(a) == sorted(b) and len(a) > 40
    for entity in a:
        for x, y in zip(a[entity], b[entity]):
            np.testing.assert_array_equal(x, y, err_msg=entity)
    assert log_a == log_b and log_a


def test_a_viewer_that_cannot_open_changes_nothing_for_the_run(tmp_path):
    """--view with no display: the viewer fails at once (as a viewer closed by the user),
    the run completes all the same, and says so."""
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY", "WAYLAND_SOCKET")}
    scenario = variant(SCENARIOS / "paper-fig4.toml", tmp_path / "short.toml", duration="0.5")
    run_dir = tmp_path / "run"
    proc = subprocess.Popen([sys.executable, "-m", "launcher", "run", str(scenario), "--out", str(run_dir),
                             "--listen", free_tcp_endpoint(), "--view"], cwd=ROOT, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        _, err = proc.communicate(timeout=240)
        assert proc.returncode == 0, err
        assert "warning: the viewer exited with code " in err and "the run went on without it" in err
        live = json.loads((run_dir / "run.json").read_text())["live_processes"]
        assert _survivors(live, within=20) == []
        assert json.loads((run_dir / "summary.json").read_text())["status"] == "completed"
        assert recording.verify(run_dir / "recording.rrd").returncode == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        kill_run(run_dir)  # the viewer and the proxy too
