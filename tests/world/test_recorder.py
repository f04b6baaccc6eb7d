"""The world recorder's batch metrics equal the per-step ones, also while agents scale and
rotate their offsets (Algorithm 1), and its obstacle distances those of each step."""

from pathlib import Path

import numpy as np

from formation_swarm import recording
from formation_swarm.core import agreement, metrics
from formation_swarm.core.kinematics import obstacle_distances, obstacles_at
from formation_swarm.scenario import load
from formation_swarm.world.recorder import WorldRecorder

SCENARIOS = Path(__file__).resolve().parents[2] / "scenarios"


def test_a_batch_with_several_agreed_scalings_has_each_steps_own_formation_error(tmp_path):
    sc = load(SCENARIOS / "paper-fig6.toml")  # two walls and a passage: Algorithm 1 and obstacles
    rec = recording.open_stream(tmp_path / "world.rrd", "test")
    try:
        recorder = WorldRecorder(rec, sc)
        # Pairs of passages the scenario does not have: said to be implied, so measured against.
        recorder.pairs = agreement.Pairs({(1.0, 0.0): None, (0.6, 0.3): 0, (0.8, -0.1): 1})
        rng = np.random.default_rng(7)
        steps = 300
        s = np.array(sc.start) + rng.normal(scale=0.2, size=(steps, sc.n, 2))
        agreed = np.tile([1.0, 0.0], (steps, sc.n, 1))
        agreed[100:, :2] = [0.6, 0.3]  # two agents have agreed already, then all of them
        agreed[200:] = [0.6, 0.3]
        agreed[250:, 4] = [0.8, -0.1]
        for k in range(steps):
            recorder.record(k, s[k], np.zeros((sc.n, 2)), agreed[k])
        recorder.flush()
        for k in (0, 99, 100, 150, 200, 249, 250, 299):
            want = metrics.formation_error(s[k], recorder._edge_offsets(agreed[k]), recorder.edges)
            assert recorder.errors[k] == want, k
        gaps = np.array([obstacle_distances(p, obstacles_at(sc.all_obstacles, k * sc.run.dt)) for k, p in enumerate(s)])
        assert abs(recorder.min_obstacle[0] - gaps.min()) < 1e-12
    finally:
        recording.close_stream(rec)


def test_the_batch_distances_block_by_block_are_those_of_each_step(tmp_path, monkeypatch):
    """A batch's pair distances are taken a block of rows at a time (`PAIR_BLOCK`: 1,000
    rows of 100 agents at once took 230 MB): the minimum distances, their pairs and the
    collisions are those of each step, whatever the block."""
    from formation_swarm.world import recorder as world_recorder

    sc = load(SCENARIOS / "paper-fig4.toml")
    rng = np.random.default_rng(3)
    steps = 250
    s = np.array(sc.start) + rng.normal(scale=0.6, size=(steps, sc.n, 2))  # some pairs collide
    seen = []
    for block in (world_recorder.PAIR_BLOCK, 25, 1):  # one block; 2 rows of 10 pairs each; 1 row
        monkeypatch.setattr(world_recorder, "PAIR_BLOCK", block)
        rec = recording.open_stream(tmp_path / f"world-{block}.rrd", "test")
        try:
            recorder = WorldRecorder(rec, sc)
            for k in range(steps):
                recorder.record(k, s[k])
            recorder.flush()
        finally:
            recording.close_stream(rec)
        seen.append((recorder.min_d, recorder.collisions))
    assert seen[0] == seen[1] == seen[2]
    d = [metrics.min_distance(p) for p in s]
    at = int(np.argmin([v for v, _, _ in d]))  # the first step of the smallest
    value, a, b = d[at]
    assert seen[0][0] == (value, at * sc.run.dt, (sc.ids[a], sc.ids[b]))
    assert seen[0][1]  # the case has collisions to compare


def test_a_long_runs_drawn_path_is_thinned_not_grown_without_bound(tmp_path, monkeypatch):
    """Each flush logs the whole path again: past PATH_POINTS it keeps every other point at
    twice the stride, so the file grows with the run's length, not with its square."""
    from formation_swarm.world import recorder as world_recorder
    from formation_swarm.world.recorder import PATH_EVERY

    points = 100  # PATH_POINTS for this run: a scenario of 10,000 steps thins it twice
    monkeypatch.setattr(world_recorder, "PATH_POINTS", points)
    sc = load(SCENARIOS / "paper-fig4.toml")
    rec = recording.open_stream(tmp_path / "world.rrd", "test")
    try:
        recorder = WorldRecorder(rec, sc)
        steps = 2 * PATH_EVERY * points + 7
        base = np.array(sc.start)
        for k in range(steps):
            recorder.record(k, base + k)  # every coordinate says which step it is
        kept = [int(round(p[0, 0] - base[0, 0])) for p in recorder.path]
        assert recorder.path_every == 4 * PATH_EVERY
        assert kept == list(range(0, steps, 4 * PATH_EVERY))  # evenly spaced from the first step on
        assert points // 2 < len(kept) <= points
        recorder.flush()
    finally:
        recording.close_stream(rec)


def test_the_formation_error_is_measured_against_the_pair_held_and_a_forged_one_is_named(tmp_path):
    """Issue 29, attack 4, as issue 35 has it: agents that agreed on (1, π/2) in a scenario
    with no passage and turned the formation by 90° report that pair; the world measures the
    shape against the pair they hold (the agents hold no map: that is what they follow),
    and the summary names the pair as implied by no passage, which makes the run degraded."""
    sc = load(SCENARIOS / "paper-fig4.toml")  # no passage: (1, 0) only
    leader = sc.index(sc.leader.id)
    turned = agreement.rotate(sc.delta, np.pi / 2)
    s = turned - turned[leader] + np.array(sc.start)[leader]
    rec = recording.open_stream(tmp_path / "world.rrd", "test")
    try:
        recorder = WorldRecorder(rec, sc)
        forged = np.tile([1.0, np.pi / 2], (sc.n, 1))
        for k in range(10):
            recorder.record(k, s, np.zeros((sc.n, 2)), forged if k >= 4 else None)
        recorder.flush()
        plain = metrics.formation_error(s, recorder._edge_offsets(np.tile([1.0, 0.0], (sc.n, 1))), recorder.edges)
        assert plain > 1.0 and recorder.errors[3] == plain  # before the turn was agreed
        assert recorder.errors[9] < 1e-9  # as held
        pairs = recorder.numbers(9)["agreed_pairs"]
        assert [(p["sigma"], p["theta"], p["passage"], p["legitimate"]) for p in pairs] == [
            (1.0, 0.0, None, True), (1.0, np.pi / 2, None, False)]
        assert pairs[1]["first_step"] == 4 and pairs[1]["agents"] == list(sc.ids)
        assert pairs[1]["refused_steps"] == 6 * sc.n and pairs[0]["agent_steps"] == 4 * sc.n
    finally:
        recording.close_stream(rec)

    sc = load(SCENARIOS / "paper-fig6.toml")  # its passage asks for σ = 4
    (pair, passage), = [(p, k) for p, k in sc.agreement_pairs.pairs.items() if k is not None]
    rec = recording.open_stream(tmp_path / "world6.rrd", "test")
    try:
        recorder = WorldRecorder(rec, sc)
        s = np.array(sc.start)
        shrunk = np.tile(pair, (sc.n, 1))
        for k in range(5):
            recorder.record(k, s, np.zeros((sc.n, 2)), shrunk)
        recorder.flush()
        assert recorder.errors[4] == metrics.formation_error(s, recorder._edge_offsets(shrunk), recorder.edges)
        assert [(p["sigma"], p["passage"], p["legitimate"]) for p in recorder.numbers(4)["agreed_pairs"]] == [
            (1.0, None, True), (pair[0], passage, True)]
    finally:
        recording.close_stream(rec)

