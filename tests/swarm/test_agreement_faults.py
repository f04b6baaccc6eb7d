"""Algorithm 1 under comm faults (issue 4): a round waits for a neighbour a bounded time,
then goes on without it; with faults scheduled every instance runs n - 1 rounds, so a
graph that stays connected still agrees, and an agent that missed values says so."""

import json

import numpy as np
import pytest

from formation_swarm.core import metrics
from formation_swarm.core.reference import run_reference
from formation_swarm.recording.read import read_scalars, read_trajectories
from formation_swarm.scenario import load
from tests.conftest import SCENARIOS, run_scenario

RING = "communication = [[1, 2], [2, 3], [3, 4], [4, 5], [5, 6], [6, 1]]"


def _scenario(tmp_path, name, fault):
    text = (SCENARIOS / "algorithm1-path6.toml").read_text()
    old = "communication = [[1, 2], [2, 3], [3, 4], [4, 5], [5, 6]]"
    assert old in text
    text = text.replace(old, RING).replace('name = "algorithm1-path6"', f'name = "{name}"')
    path = tmp_path / f"{name}.toml"
    path.write_text(text + "\n[[fault]]\n" + fault)
    return path


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("a1faults")
    out = {}
    for name, fault in [
        # agent 6 (the one that senses the passage) loses its link to 5: the ring stays connected
        ("dropped", 'at = 0.5\nduration = 1.0\nkind = "drop-link"\nlink = [5, 6]\nlayer = "comm"\n'),
        # {4, 5, 6} cut off from {1, 2, 3} on the bus: no agreement can cross
        ("partitioned", 'at = 0.5\nduration = 1.0\nkind = "partition"\nagents = [4, 5, 6]\nlayer = "comm"\n'),
    ]:
        path = _scenario(tmp, name, fault)
        run_dir = tmp / name
        result = run_scenario(path, run_dir)
        # the partition lasts to the run's end: the cut-off side stays on (1, 0), degraded
        assert result.returncode == (4 if name == "partitioned" else 0), result.stderr
        out[name] = (run_dir, load(path))
    return out


def _sigma(run_dir):
    series = read_scalars(run_dir / "recording.rrd", "metrics/sigma")
    return np.hstack([v for _, (_, v) in sorted(series.items())])  # (steps, agents) by id


def test_a_dropped_link_that_keeps_the_graph_connected_still_agrees(runs):
    run_dir, sc = runs["dropped"]
    sigma = _sigma(run_dir)
    assert (sigma[-1] == 4.0).all(), sigma[-1]
    assert np.abs(read_trajectories(run_dir).s - run_reference(sc).s).max() <= 1e-9
    rounds = read_scalars(run_dir / "recording.rrd", "agents", index="a1_row")
    six = rounds["/agents/6/algorithm1"][1]
    assert len(six) == sc.n - 1 and six[:, -1].any(), "agent 6 ran n - 1 rounds and missed 5's values"


def test_a_partition_is_a_logged_visible_disagreement_and_no_collision(runs):
    run_dir, sc = runs["partitioned"]
    sigma = _sigma(run_dir)[-1]
    assert set(sigma[3:]) == {4.0} and set(sigma[:3]) == {1.0}, sigma  # visible in the recording
    summary = json.loads((run_dir / "summary.json").read_text())
    unsure = summary["faults"]["agreement_warnings"]
    # 4 and 6 border the cut (3 and 1 never hear of the instance): they say they are not sure
    assert {"agent_4", "agent_6"} <= set(unsure), unsure
    assert "may not be agreed" in (run_dir / "agent-4.log").read_text()
    longest = summary["agreement"]["longest"]
    assert summary["status"] == "degraded" and longest["to"] is None and longest["agents"] == [1, 2, 3], longest
    tr = read_trajectories(run_dir)
    assert min(metrics.min_distance(s)[0] for s in tr.s) > 0.15
