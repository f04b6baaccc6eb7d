"""The paper's Fig. 3 and Fig. 4 run as real distributed swarms; every assertion is read
from what the run produced: its merged recording and its summary."""

import csv
import json

import numpy as np
import pytest

from formation_swarm import recording
from formation_swarm.core import metrics
from formation_swarm.core.reference import run_reference
from formation_swarm.recording.read import read_scalars, read_trajectories
from formation_swarm.rundir.summary import DEGRADED_EXIT, UNSAFE_EXIT
from formation_swarm.scenario import load
from tests.conftest import SCENARIOS, pid_alive, run_scenario, variant


def _run(tmp_path_factory, name, code=0):
    run_dir = tmp_path_factory.mktemp(name)
    out = run_scenario(SCENARIOS / f"{name}.toml", run_dir)
    assert out.returncode == code, out.stderr
    return run_dir, out


@pytest.fixture(scope="module")
def fig3(tmp_path_factory):
    return _run(tmp_path_factory, "paper-fig3", code=UNSAFE_EXIT)  # Fig. 3's agents collide, as in the paper


@pytest.fixture(scope="module")
def fig4(readme_run):
    return readme_run


def _min_distance_series(tr):
    return np.array([metrics.min_distance(s)[0] for s in tr.s])


def _error_series(sc, tr):
    edges = np.array([[sc.index(i), sc.index(j)] for i, j in sc.graph.sensing])
    return np.array([metrics.formation_error(s, sc.delta, edges) for s in tr.s])


def test_fig3_agents_collide_near_0_1_s_yet_reach_the_shape(fig3):
    run_dir, _ = fig3
    sc = load(SCENARIOS / "paper-fig3.toml")
    tr = read_trajectories(run_dir)
    assert tr.s.shape == (sc.run.steps + 1, 5, 2)
    dist = _min_distance_series(tr)
    k = int(np.argmin(dist))
    assert dist[k] < 0.05, "law (6) has no repulsion: the minimum distance should collapse"
    assert 0.05 <= tr.t[k] <= 0.15
    err = _error_series(sc, tr)
    summary = json.loads((run_dir / "summary.json").read_text())
    band = summary["formation_error_band"]
    assert err[0] > 10 * band and (err[-2000:] < band).all()
    # The summary says so: not a plain "completed", and which pair came how close when.
    assert summary["status"] == "unsafe" and summary["unsafe"][0].startswith("collision: ")
    c = summary["collisions"]
    assert c["distance"] == sc.control.collision_distance and c["pairs"] >= 1
    closest = min(c["first"], key=lambda x: x["closest"])
    assert closest["closest"] == pytest.approx(dist[k]) and closest["t_closest"] == pytest.approx(tr.t[k])
    assert not summary["diverged"]
    speed = np.linalg.norm(np.diff(tr.s, axis=0), axis=2) / sc.run.dt
    assert summary["max_speed"]["value"] == pytest.approx(speed.max(), rel=1e-9)


def _exported(run_dir, tmp_path):
    """(t (K+1,), s (K+1, n, m), ids) from `formation export`'s CSV: the test's own reading
    of the run, not the recording reader's nor the world's metrics."""
    from formation_swarm.cli.main import main

    csv_path = tmp_path / "run.csv"
    assert main(["export", str(run_dir), "--csv", str(csv_path)]) == 0
    with open(csv_path) as f:
        rows = list(csv.reader(f))[1:]
    ids = sorted({int(r[1]) for r in rows})
    values = np.array([[float(x) for x in r[2:]] for r in rows])
    t = np.array([float(r[0]) for r in rows[:: len(ids)]])
    return t, values.reshape(len(t), len(ids), -1), ids


def test_fig3_summary_metrics_match_a_computation_from_the_exported_trajectories(fig3, tmp_path):
    run_dir, _ = fig3
    sc = load(SCENARIOS / "paper-fig3.toml")
    t, s, ids = _exported(run_dir, tmp_path)
    row = {i: r for r, i in enumerate(ids)}
    # formation error: Σ over sensing edges of ||(s_i - s_j) - (δ_i - δ_j)||, written out here
    delta = {a.id: np.array(a.offset) for a in sc.agents}
    err = np.zeros(len(t))
    for i, j in sc.graph.sensing:
        e = (s[:, row[i]] - s[:, row[j]]) - (delta[i] - delta[j])
        err += np.sqrt((e ** 2).sum(axis=1))
    # the band: 4 √m (β + f_max) dt per edge, with f_max = 1 (the sinusoid |1 + 0|, |cos t|)
    band = 4 * np.sqrt(2) * (3.0 + 1.0) * 0.001 * len(sc.graph.sensing)
    above = np.flatnonzero(err > band)
    t_conv = t[above[-1] + 1]
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["formation_error_band"] == pytest.approx(band, rel=1e-12)
    assert summary["convergence_time"] == pytest.approx(t_conv, abs=1e-12)
    assert summary["final_formation_error"] == pytest.approx(err[-1], abs=1e-9)
    # Remark 2's bound by hand (tests/core/test_metrics.py): 1.6 / (3 - 1) = 0.8 s
    assert summary["remark2_bound"] == pytest.approx(0.8, rel=1e-12)
    assert 0 < t_conv <= 0.8
    # the closest pair, over all pairs and steps
    pair_d = {(a, b): np.linalg.norm(s[:, row[a]] - s[:, row[b]], axis=1) for a in ids for b in ids if a < b}
    (a, b), d = min(pair_d.items(), key=lambda kv: kv[1].min())
    md = summary["min_distance"]
    assert md["value"] == pytest.approx(d.min(), abs=1e-12) and md["pair"] == [a, b]
    assert md["t"] == pytest.approx(t[int(np.argmin(d))])
    # the largest step displacement
    disp = np.linalg.norm(np.diff(s, axis=0), axis=2).max()
    assert summary["max_step_displacement"] == pytest.approx(disp, rel=1e-9)


def test_fig4_repulsion_keeps_agents_apart_and_reaches_the_shape(fig4):
    run_dir, _ = fig4
    sc = load(SCENARIOS / "paper-fig4.toml")
    tr = read_trajectories(run_dir)
    dist = _min_distance_series(tr)
    assert dist.min() > 0.3
    err = _error_series(sc, tr)
    band = json.loads((run_dir / "summary.json").read_text())["formation_error_band"]
    assert (err[-2000:] < band).all()


@pytest.mark.parametrize("name", ["paper-fig3", "paper-fig4"])
def test_distributed_run_equals_in_process_reference(name, fig3, fig4):
    run_dir = {"paper-fig3": fig3, "paper-fig4": fig4}[name][0]
    ref = run_reference(load(SCENARIOS / f"{name}.toml"))
    tr = read_trajectories(run_dir)
    assert tr.ids == ref.ids
    np.testing.assert_array_equal(tr.t, ref.t)
    assert np.abs(tr.s - ref.s).max() <= 1e-9


def test_summary_reports_the_run(fig4):
    run_dir, out = fig4
    s = json.loads((run_dir / "summary.json").read_text())
    assert s["status"] == "completed" and s["failure"] is None
    assert s["steps"] == 10000 and s["sim_time"] == pytest.approx(10.0)
    assert s["steps_per_second"] > 0 and s["wall_time"] > s["startup_seconds"] > 0
    md = s["min_distance"]
    tr = read_trajectories(run_dir)
    pairs = [np.linalg.norm(tr.s[:, a] - tr.s[:, b], axis=1) for a in range(5) for b in range(a + 1, 5)]
    dist = np.min(pairs, axis=0)  # the closest pair at each step, computed here
    assert md["value"] == dist.min() and md["t"] == pytest.approx(tr.t[int(np.argmin(dist))])
    assert sorted(s["processes"]) == ["agent-1", "agent-2", "agent-3", "agent-4", "agent-5", "world"]
    assert all(p["exit_code"] == 0 and p["stopped_by"] is None for p in s["processes"].values())
    assert not any(pid_alive(p["pid"]) for p in s["processes"].values())
    disp = np.linalg.norm(np.diff(tr.s, axis=0), axis=2).max()
    assert s["max_step_displacement"] == pytest.approx(disp, rel=1e-9) and disp < 0.05
    assert s["collisions"]["pairs"] == 0 and s["unsafe"] == [] and not s["diverged"]
    assert s["speed_limit"]["max_speed"] is None and s["speed_limit"]["clipped"] == 0
    assert "collisions: none" in out.stderr and "largest speed" in out.stderr
    assert "recording: " in out.stderr and "recording.rrd" in out.stderr


def test_the_readmes_first_command_prints_no_warning_and_its_summary_keeps_the_stiffness_check(fig4):
    """`formation run scenarios/paper-fig4.toml`: its agents stay above 0.47 m, outside the
    band below 0.384 m where one Euler step overshoots, so nothing is said of it; the check
    itself is in summary.json (and `formation check` prints it)."""
    run_dir, out = fig4
    assert "warning" not in out.stdout + out.stderr, out.stderr
    st = json.loads((run_dir / "summary.json").read_text())["stiffness"]
    assert st["overshoot"] == pytest.approx(0.3844, abs=1e-4) and "overshoots below 0.384 m" in st["check"]
    assert st["band"] == {"below": st["overshoot"], "steps": 0, "first": None, "deepest": None}


def test_run_says_when_which_pair_came_how_deep_into_the_overshoot_band_at_the_end(tmp_path):
    scenario = variant(SCENARIOS / "paper-fig4.toml", tmp_path / "stiff.toml", dt="0.01", duration="0.5")
    out = run_scenario(scenario, tmp_path / "run")
    assert out.returncode in (0, DEGRADED_EXIT), out.stderr
    band = json.loads((tmp_path / "run" / "summary.json").read_text())["stiffness"]["band"]
    assert band["below"] == 0.5 and band["steps"] > 0  # dt = 10 ms: the whole band overshoots
    tr = read_trajectories(tmp_path / "run")
    dist = _min_distance_series(tr)
    assert band["steps"] == int((dist < 0.5).sum())
    assert band["first"]["t"] == pytest.approx(tr.t[int(np.argmax(dist < 0.5))])
    assert band["deepest"]["distance"] == dist.min()
    lines = out.stderr.splitlines()
    warned = [k for k, line in enumerate(lines) if "warning: stiff repulsion" in line]
    assert len(warned) == 1 and warned[0] > next(k for k, line in enumerate(lines) if "collisions:" in line)
    assert (f"at t = {band['first']['t']:.3f} s" in lines[warned[0]]
            and f"deepest {band['deepest']['distance']:.4g} m" in lines[warned[0]])


def test_recording_verifies_and_holds_each_agents_view(fig4):
    run_dir, _ = fig4
    assert recording.verify(run_dir / "recording.rrd").returncode == 0
    # What agent 2 sensed (s_1 - s_2) is in the merged file, and equals the ground truth.
    sensed = read_scalars(run_dir / "recording.rrd", "agents/2/sensed")
    steps, rel = sensed["/agents/2/sensed/1"]
    tr = read_trajectories(run_dir)
    np.testing.assert_array_equal(steps, np.arange(10000))
    np.testing.assert_array_equal(rel, tr.s[:-1, 0] - tr.s[:-1, 1])
    law = read_scalars(run_dir / "recording.rrd", "agents/2/law")
    v = law["/agents/2/law/v"][1]
    np.testing.assert_allclose(tr.s[1:, 1] - tr.s[:-1, 1], 0.001 * v, atol=1e-15)


def test_export_csv_is_the_recording_at_full_precision(fig4, tmp_path):
    run_dir, _ = fig4
    from formation_swarm.cli.main import main

    assert main(["export", str(run_dir), "--csv", str(tmp_path / "t.csv")]) == 0
    with open(tmp_path / "t.csv") as f:
        rows = list(csv.reader(f))
    assert rows[0] == ["t", "agent", "x", "y"]
    assert len(rows) == 1 + 10001 * 5
    ref = run_reference(load(SCENARIOS / "paper-fig4.toml"))
    last = rows[-5:]
    got = np.array([[float(r[2]), float(r[3])] for r in last])
    assert [int(r[1]) for r in last] == [1, 2, 3, 4, 5]
    np.testing.assert_array_equal(got, ref.s[-1])


def test_3d_swarm_equals_reference(tmp_path):
    out = run_scenario(SCENARIOS / "tetrahedron-3d.toml", tmp_path)
    assert out.returncode == 0, out.stderr
    tr = read_trajectories(tmp_path)
    ref = run_reference(load(SCENARIOS / "tetrahedron-3d.toml"))
    assert tr.s.shape == ref.s.shape == (4001, 5, 3)
    assert np.abs(tr.s - ref.s).max() <= 1e-9
    assert _min_distance_series(tr).min() > 0.3


def _drawn_fraction(fig, ax, img, xy, colour, tol=0.2, reach=2):
    """The fraction of the data points xy (k, 2) of axes `ax` at which overview.png (img,
    RGBA floats) has a pixel of `colour` within `reach` pixels."""
    px = ax.transData.transform(xy)
    h, w = img.shape[:2]
    hits = 0
    for x, y in px:
        col, row = int(round(x)), int(round(h - y))
        patch = img[max(0, row - reach): row + reach + 1, max(0, col - reach): col + reach + 1, :3]
        hits += bool(patch.size) and bool((np.abs(patch - colour).max(axis=2) < tol).any())
    return hits / len(px)


def test_report_draws_figures_and_metrics_from_the_recording(fig3):
    import matplotlib.colors as mcolors
    import matplotlib.pyplot as plt

    from formation_swarm.tools.report import overview

    run_dir, _ = fig3
    from formation_swarm.cli.main import main

    assert main(["report", str(run_dir)]) == 0
    png = run_dir / "report" / "overview.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    img = plt.imread(png)
    sc = load(SCENARIOS / "paper-fig3.toml")
    ov = overview(run_dir, sc)
    ov.fig.canvas.draw()  # the layout overview.png was saved with
    assert img.shape[:2] == (ov.fig.canvas.get_width_height()[1], ov.fig.canvas.get_width_height()[0])
    tr = read_trajectories(run_dir)
    red, blue = np.array(mcolors.to_rgb("tab:red")), np.array(mcolors.to_rgb("tab:blue"))
    ax = ov.fig.axes[0]
    leader = tr.s[::50, sc.index(sc.leader.id)]
    # the leader's path is drawn in red where the run put it, and not 0.5 m above it
    assert _drawn_fraction(ov.fig, ax, img, leader, red) > 0.9
    assert _drawn_fraction(ov.fig, ax, img, leader + [0.0, 0.5], red) < 0.3
    # the minimum distance curve of the run, in blue, on the time panel
    ax2 = ov.fig.axes[1]
    t = tr.t[::50]
    d = np.array([metrics.min_distance(x)[0] for x in tr.s[::50]])
    assert _drawn_fraction(ov.fig, ax2, img, np.column_stack([t, d]), blue) > 0.8
    plt.close(ov.fig)
    table = dict(line.split("  ", 1) for line in (run_dir / "report" / "metrics.txt").read_text().splitlines())
    table = {k.strip(): v.strip() for k, v in table.items()}
    assert table["status"] == "unsafe"
    value, at = table["min inter-agent distance [m]"].split(" at t = ")
    assert float(value) < 0.05 and 0.05 <= float(at.rstrip(" s")) <= 0.15
