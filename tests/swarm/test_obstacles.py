"""Obstacles and Algorithm 1 in the distributed swarm (paper Fig. 5, Fig. 6-7, Prop. 1),
asserted from the recordings."""

import json

import numpy as np
import pytest

from formation_swarm.core import metrics
from formation_swarm.core.kinematics import obstacle_distances, obstacles_at
from formation_swarm.core.reference import run_reference
from formation_swarm.recording.read import read_scalars, read_trajectories
from formation_swarm.scenario import load
from tests.conftest import SCENARIOS, run_scenario, variant

# The long scenarios run with twice the paper files' step here, to keep the suite short
# (docs/scenarios.md); `test_coarse_steps_stay_far_below_d` asserts that the largest step
# displacement stays far below d, and docs/scenarios.md says what the step changes.
FAR_BELOW = 0.1  # of d
COARSE = {"paper-fig5": "0.002", "paper-fig6": "0.002"}


def scenario_file(name, tmp):
    if name in COARSE:
        return variant(SCENARIOS / f"{name}.toml", tmp / f"{name}.toml", dt=COARSE[name])
    return SCENARIOS / f"{name}.toml"


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    out = {}
    tmp = tmp_path_factory.mktemp("scenarios")
    for name in ("paper-fig5", "paper-fig6", "algorithm1-path6"):
        run_dir = tmp_path_factory.mktemp(name)
        result = run_scenario(scenario_file(name, tmp), run_dir)
        assert result.returncode == 0, result.stderr
        out[name] = (run_dir, load(scenario_file(name, tmp)))
    return out


def _obstacle_gaps(sc, tr, every=5):
    return np.array([obstacle_distances(s, obstacles_at(sc.all_obstacles, t)).min()
                     for s, t in zip(tr.s[::every], tr.t[::every])])


@pytest.mark.parametrize("name", ["paper-fig5", "paper-fig6", "algorithm1-path6"])
def test_distributed_run_equals_reference(runs, name):
    run_dir, sc = runs[name]
    tr = read_trajectories(run_dir)
    ref = run_reference(sc)
    assert np.abs(tr.s - ref.s).max() <= 1e-9


def _assert_steps_far_below_d(run_dir, sc):
    tr = read_trajectories(run_dir)
    disp = float(np.linalg.norm(np.diff(tr.s, axis=0), axis=2).max())
    assert disp < FAR_BELOW * sc.control.d, f"a step moved an agent {disp:.4f} m, d = {sc.control.d}"
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["max_step_displacement"] == pytest.approx(disp, rel=1e-9)


@pytest.mark.parametrize("name", sorted(COARSE))
def test_coarse_steps_stay_far_below_d(runs, name):
    _assert_steps_far_below_d(*runs[name])


def test_fig5_agents_pass_the_obstacles_apart_and_regain_the_shape(runs):
    run_dir, sc = runs["paper-fig5"]
    tr = read_trajectories(run_dir)
    assert _obstacle_gaps(sc, tr).min() > 0.2  # f_o keeps them about d away, never inside
    assert min(metrics.min_distance(s)[0] for s in tr.s) > 0.3
    edges = np.array([[sc.index(i), sc.index(j)] for i, j in sc.graph.sensing])
    err = np.array([metrics.formation_error(s, sc.delta, edges) for s in tr.s])
    band = json.loads((run_dir / "summary.json").read_text())["formation_error_band"]
    assert err.max() > 10 * band  # the obstacles really bend the shape ...
    assert (err[-500:] < band).all()  # ... and it is regained after the last one (the last second)
    s = json.loads((run_dir / "summary.json").read_text())
    assert s["min_obstacle_distance"]["value"] == pytest.approx(_obstacle_gaps(sc, tr, every=1).min())


def test_fig6_formation_shrinks_by_4_before_the_passage_and_regrows(runs):
    run_dir, sc = runs["paper-fig6"]
    tr = read_trajectories(run_dir)
    sigma = {e: v for e, v in read_scalars(run_dir / "recording.rrd", "metrics/sigma").items()}
    assert len(sigma) == 5
    steps = next(iter(sigma.values()))[0]
    table = np.hstack([v for _, v in sigma.values()])  # (steps, agents)
    entrance = 4.0  # the corridor spans x in [4, 6]
    x = tr.s[steps, :, 0]
    inside = (x > entrance - 0.1).any(axis=1) & (x < 6.1).any(axis=1)
    assert inside.any()
    assert (table[inside] == 4.0).all(), "every agent holds sigma = 4 whenever one is at the passage"
    first_inside = int(np.argmax(inside))
    assert (table[first_inside] == 4.0).all() and (table[first_inside - 1] == 4.0).all()
    assert (table[-1] == 1.0).all(), "the formation regrows after the passage"
    assert _obstacle_gaps(sc, tr).min() > 0.1  # never touches the walls
    assert min(metrics.min_distance(s)[0] for s in tr.s) > 0.2


def test_proposition1_all_agree_after_exactly_L_G_rounds_not_before(runs):
    run_dir, sc = runs["algorithm1-path6"]
    L_G = sc.communication_diameter
    assert L_G == 5
    rounds = read_scalars(run_dir / "recording.rrd", "agents", index="a1_row")
    logs = {int(e.split("/")[2]): v for e, (_, v) in rounds.items() if e.endswith("/algorithm1")}
    assert sorted(logs) == list(sc.ids)
    instance = logs[6][0, 0]
    kept = {}
    for i, rows in logs.items():
        rows = rows[rows[:, 0] == instance]
        assert rows[:, 1].tolist() == [1, 2, 3, 4, 5]  # L_G rounds, each logged
        kept[i] = rows[:, 4]  # σ kept after each round
    assert len({kept[i][L_G - 1] for i in kept}) == 1  # agreement after L_G rounds ...
    assert kept[1][L_G - 2] != kept[6][L_G - 2]  # ... and not before: agent 1 is L_G hops from 6
    assert kept[1][L_G - 1] == 4.0


@pytest.fixture(scope="module")
def nonconvex(tmp_path_factory):
    out = {}
    tmp = tmp_path_factory.mktemp("nonconvex")
    for name in ("paper-fig8", "paper-fig9"):
        path = variant(SCENARIOS / f"{name}.toml", tmp / f"{name}.toml", dt="0.002")
        run_dir = tmp_path_factory.mktemp(name)
        result = run_scenario(path, run_dir)
        assert result.returncode == 0, result.stderr
        out[name] = (run_dir, load(path))
    return out


def _circle_gaps(sc, tr, every=2):
    """Distance of every agent to every nonconvex obstacle's enclosing circle, (steps, n, o)."""
    gaps = []
    for s, t in zip(tr.s[::every], tr.t[::every]):
        obs = [o for o in obstacles_at(sc.all_obstacles, t) if not o.convex]
        gaps.append([[np.linalg.norm(p - o.enclosing_center) - o.enclosing_radius for o in obs] for p in s])
    return np.array(gaps)


@pytest.mark.parametrize("name", ["paper-fig8", "paper-fig9"])
def test_nonconvex_coarse_steps_stay_far_below_d(nonconvex, name):
    _assert_steps_far_below_d(*nonconvex[name])


@pytest.mark.parametrize("name", ["paper-fig8", "paper-fig9"])
def test_evasions_keep_assumptions_1_and_3(nonconvex, name):
    # every evading agent's in-neighbours still sense another agent with a path to the leader
    run_dir, _ = nonconvex[name]
    assumptions = json.loads((run_dir / "summary.json").read_text())["assumptions"]
    assert assumptions["assumption1"]["breaks"] == 0 and assumptions["assumption3"]["breaks"] == 0


@pytest.mark.parametrize("name", ["paper-fig8", "paper-fig9"])
def test_nonconvex_runs_equal_reference(nonconvex, name):
    run_dir, sc = nonconvex[name]
    assert np.abs(read_trajectories(run_dir).s - run_reference(sc).s).max() <= 1e-9


@pytest.mark.parametrize("name", ["paper-fig8", "paper-fig9"])
def test_algorithm2_keeps_agents_out_of_every_obstacle_and_regains_the_shape(nonconvex, name):
    run_dir, sc = nonconvex[name]
    tr = read_trajectories(run_dir)
    gaps = _circle_gaps(sc, tr)
    assert gaps.min() > 0, "an agent entered a nonconvex obstacle's circle"
    assert _obstacle_gaps(sc, tr).min() > 0
    assert min(metrics.min_distance(s)[0] for s in tr.s) > 0.5
    edges = np.array([[sc.index(i), sc.index(j)] for i, j in sc.graph.sensing])
    err = np.array([metrics.formation_error(s, sc.delta, edges) for s in tr.s])
    band = json.loads((run_dir / "summary.json").read_text())["formation_error_band"]
    assert err.max() > 0.3, "the evasions change the shape locally"
    assert (err[-500:] < band).all(), "and the shape is regained after the last obstacle"


def test_fig8_evading_agent_is_unfollowed_and_refollowed(nonconvex):
    run_dir, sc = nonconvex["paper-fig8"]
    law = read_scalars(run_dir / "recording.rrd", "agents/3/law")
    omega = law["/agents/3/law/omega"][1][:, 0]
    assert omega.any() and omega[-1] == 0
    rises = np.flatnonzero(np.diff(omega) > 0)
    assert len(rises) >= 1
    log = (run_dir / "agent-2.log").read_text()  # agent 2 senses agent 3
    assert "not following [3]" in log and "not following []" in log
