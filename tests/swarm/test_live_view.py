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
import re
import signal
import subprocess
import sys
import time
import urllib.parse

import matplotlib.image
import numpy as np
import pytest

from formation_swarm import recording
from formation_swarm.bus.session import free_tcp_endpoint
from formation_swarm.recording.read import read_scalars, read_text_log
from tests import browser
from tests.conftest import ROOT, SCENARIOS, kill_run, pid_alive, run_pids, run_scenario, variant
from tests.netns import PORT, Net, NsLauncher, can_make_namespaces, wait_until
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


def _plot_pixels(png) -> int:
    """Pixels of the formation-error plot's line (rerun's yellow), right of the World view:
    the run's own layout, not one the viewer made up."""
    rgb = matplotlib.image.imread(png)[..., :3]
    h, w = rgb.shape[:2]
    plot = rgb[int(0.33 * h):int(0.55 * h), int(0.6 * w):]
    r, g, b = plot[..., 0], plot[..., 1], plot[..., 2]
    return int(((r > 0.6) & (g > 0.5) & (b < 0.45)).sum())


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

    # `formation view --screenshot` waits until the viewer has the stream up to --time.
    shot = tmp_path / "shot.png"
    view = subprocess.run([sys.executable, "-m", "formation_swarm", "view", str(run_dir), "--screenshot", str(shot),
                           "--time", "0.2"], cwd=ROOT, env=env, capture_output=True, text=True, timeout=240)
    assert view.returncode == 0, view.stderr[-2000:]
    blue, red = _agent_pixels(shot)
    assert blue > 1000 and red > 100, f"no agents in the screenshot ({blue} blue, {red} red pixels)"
    # (mid-run the line may hold only its first fall: about a hundred pixels; a full run's, several hundred)
    assert _plot_pixels(shot) > 50, "no formation-error line: the run's own layout is not shown"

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


def _chunks(rrd) -> list[str]:
    """The recording's chunks as `rerun rrd print` lists them (id, rows, entity, columns;
    not their encoded size), but the per-process `/__properties`: the merge keeps fewer."""
    out = subprocess.run([recording.rerun_binary(), "rrd", "print", str(rrd)], capture_output=True, text=True,
                         timeout=120, check=True).stdout
    return sorted(re.sub(r" \([0-9.]+ [KMG]?i?B\)", "", line) for line in out.splitlines()
                  if line.startswith("Chunk(") and " - /__properties - " not in line)


def test_the_live_stream_is_the_recording_and_the_recording_the_same_without_it(tmp_path, launcher):
    """What a viewer of the live stream receives (`rerun download`, rerun's own gRPC client
    of the proxy, from the run's start to its end) is the merged recording: the same chunks
    (so no second source and no duplicate rows), and series by series, step by step, the
    same values; and the merged recording equals a run's without the stream."""
    scenario = variant(SCENARIOS / "paper-fig4.toml", tmp_path / "short.toml", duration="1.0")
    plain = run_scenario(scenario, tmp_path / "plain", "--listen", free_tcp_endpoint())
    lz = launcher(["run", str(scenario), "--out", str(tmp_path / "live"), "--listen", free_tcp_endpoint(),
                   "--serve", "0"], tmp_path / "live")

    def streaming() -> bool:
        try:
            return "stream" in json.loads((tmp_path / "live" / "run.json").read_text())
        except (OSError, ValueError):
            return False

    lz.wait_for(streaming, 120, "the live stream")
    url = json.loads((tmp_path / "live" / "run.json").read_text())["stream"]
    viewer = subprocess.Popen([recording.rerun_binary(), "download", "-o", str(tmp_path / "seen"), url],
                              stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        live = lz.wait(240)
        _, err = viewer.communicate(timeout=60)  # it ends when the proxy does, at the run's end
    finally:
        if viewer.poll() is None:
            viewer.kill()
            viewer.wait()
    assert plain.returncode == 0, plain.stderr
    assert live.returncode == 0, live.stderr
    assert viewer.returncode == 0, err[-2000:]
    (seen, log_seen), (rec, log_rec) = _content(tmp_path / "seen" / "output.rrd"), \
        _content(tmp_path / "live" / "recording.rrd")
    chunks = _chunks(tmp_path / "live" / "recording.rrd")
    assert len(chunks) > 100 and _chunks(tmp_path / "seen" / "output.rrd") == chunks
    assert sorted(seen) == sorted(rec)
    for entity, (steps, values) in rec.items():
        np.testing.assert_array_equal(seen[entity][0], steps, err_msg=entity)
        np.testing.assert_array_equal(seen[entity][1], values, err_msg=entity)
    assert log_seen == log_rec
    assert "stream" not in json.loads((tmp_path / "plain" / "run.json").read_text())
    assert json.loads((tmp_path / "live" / "run.json").read_text())["stream"].startswith("rerun+http://")
    (a, log_a), (b, log_b) = _content(tmp_path / "plain" / "recording.rrd"), (rec, log_rec)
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
    proc = subprocess.Popen([sys.executable, "-m", "formation_swarm", "run", str(scenario), "--out", str(run_dir),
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
        view = subprocess.run([sys.executable, "-m", "formation_swarm", "view", str(run_dir)], cwd=ROOT, env=env,
                              capture_output=True, text=True, timeout=60)
        assert view.returncode == 2 and len(view.stderr.strip().splitlines()) == 1, view.stderr
        assert "--serve" in view.stderr and "--screenshot" in view.stderr
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        kill_run(run_dir)  # the viewer and the proxy too


@needs_vulkan
def test_a_finished_runs_screenshot_is_made_once_its_recording_has_loaded(tmp_path, readme_run):
    """`formation view DIR --screenshot FILE --time T` as it made docs/img/viewer-fig4.png,
    on the README's run: 10 MB, whose views draw "Loading…" for a while after the cursor
    moves; on a 2 s run's recording a picture taken too early showed the agents all the same."""
    run_dir, _ = readme_run
    shot = tmp_path / "shot.png"
    xdg = tmp_path / "xdg"
    xdg.mkdir(mode=0o700)
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY", "WAYLAND_SOCKET")}
    view = subprocess.run([sys.executable, "-m", "formation_swarm", "view", str(run_dir), "--screenshot", str(shot),
                           "--time", "10"], cwd=ROOT, env={**env, "XDG_RUNTIME_DIR": str(xdg)},
                          capture_output=True, text=True, timeout=240)
    assert view.returncode == 0, view.stderr[-2000:]
    assert matplotlib.image.imread(shot).shape[:2] == (900, 1600)
    blue, red = _agent_pixels(shot)
    assert blue > 1000 and red > 100, f"no agents in the screenshot ({blue} blue, {red} red pixels)"
    assert _plot_pixels(shot) > 200, "no formation-error line in the screenshot"


needs_chromium = pytest.mark.skipif(browser.chromium() is None,
                                    reason="no chromium: apt-get install chromium (.ci/run does)")


@needs_chromium
@pytest.mark.skipif(can_make_namespaces() is not None, reason=str(can_make_namespaces()))
def test_the_printed_web_viewer_url_shows_the_live_run_in_a_browser_on_another_host(tmp_path):
    """The run (`--serve`) in a network namespace of its own, headless Chromium in another,
    linked by a veth pair: the browser opens the printed web viewer URL with the run's host
    name replaced by its address on that link (what the name resolves to on another
    machine). It passes when the page's viewer reads the run's stream (the proxy answered
    its CORS preflight), shows the agents, and its console has no CORS or data-source error."""
    net = Net(["browser"], tag="w")
    run_dir = tmp_path / "run"
    scenario = variant(SCENARIOS / "paper-fig4.toml", tmp_path / "long.toml", duration="300.0")
    lz = NsLauncher(net, ["run", str(scenario), "--out", str(run_dir), "--listen", f"tcp/127.0.0.1:{PORT}",
                          "--serve", "0.0.0.0:0", "--serve-open"], run_dir)
    page = None
    try:
        def serving() -> bool:
            assert lz.proc.poll() is None, "the launcher exited"
            return "web_viewer" in _run_json(run_dir) and _stepping(run_dir)()

        wait_until(serving, 120, "the live stream and the first steps")
        printed = _run_json(run_dir)["web_viewer"]
        host, address = urllib.parse.urlsplit(printed).hostname, f"10.77.{net.subnet['browser']}.1"  # the run's end
        url = printed.replace(f"//{host}:", f"//{address}:").replace(f"%2F%2F{host}%3A", f"%2F%2F{address}%3A")
        assert urllib.parse.unquote(url.split("?url=")[1]).startswith(f"rerun+http://{address}:")
        page = browser.Browser(tmp_path / "chromium", net.exec_prefix(net.ns["browser"]))
        page.call("Page.navigate", url=url)

        def stream_bytes() -> int:
            return sum(n for u, n in page.received.items() if u.endswith("/ReadMessages"))

        def failed() -> list[str]:  # (not the welcome screen's examples: rerun.io is not on the link)
            return [c for c in page.console if "CORS" in c or "Data source failed" in c]

        deadline = time.monotonic() + 240
        blue = red = 0
        while time.monotonic() < deadline and not failed():
            page.pump(2.0)
            if stream_bytes() > 500_000:
                blue, red = _agent_pixels(page.screenshot(tmp_path / "page.png"))
                if blue > 1000 and red > 100:
                    break
        assert not failed(), failed()[:3]
        assert stream_bytes() > 500_000, f"the viewer received {stream_bytes()} bytes of the stream; {page.received}"
        assert blue > 1000 and red > 100, f"no agents on the page ({blue} blue, {red} red pixels): {page.console}"
        lz.proc.send_signal(signal.SIGINT)  # Ctrl-C: the proxy goes with the run
        assert lz.wait(60).returncode == 130
    finally:
        if page is not None:
            page.close()
        lz.cleanup()
        net.close()


def _run_json(run_dir) -> dict:
    try:
        return json.loads((run_dir / "run.json").read_text())
    except (OSError, ValueError):
        return {}
