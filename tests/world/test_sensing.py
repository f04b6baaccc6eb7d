"""What the world sends each agent is `core.kinematics.sense` of that agent, encoded as
`wire.Sensing` on its own: the world's batched gather and encoding change no byte."""

import tempfile
from pathlib import Path

import numpy as np
import pytest

from formation_swarm.bus import wire
from formation_swarm.core.faultschedule import sensed
from formation_swarm.core.kinematics import obstacles_at, sense
from formation_swarm.scenario import load
from formation_swarm.scenario.modes import RunOptions
from formation_swarm.world.node import World
from tests.conftest import SCENARIOS


@pytest.mark.parametrize("name, k", [
    ("paper-fig4.toml", 7),
    ("paper-fig4-faults.toml", 100),  # agent 2 does not sense the leader (a sensing drop-link)
    ("paper-fig8.toml", 2500),  # obstacles
    ("paper-fig9.toml", 4000),  # moving obstacles
    ("algorithm1-path6.toml", 300),  # a passage
    ("tetrahedron-3d.toml", 11),
])
def test_each_agents_sensing_payload_is_its_own_sense_encoded(name, k):
    sc = load(SCENARIOS / name)
    world = World(sc, "r", Path(tempfile.mkdtemp()), RunOptions())
    sent = {}

    class Pub:
        def __init__(self, i):
            self.put = lambda payload: sent.__setitem__(i, payload)

    world.pubs = {i: Pub(i) for i in sc.ids}
    t, cut = k * sc.run.dt, world.schedule.sensing_cut(k)
    rng = np.random.default_rng(k)
    # The start, then the agents huddled by the first obstacle or passage, some within d
    # of each other.
    obstacles = obstacles_at(sc.all_obstacles, t)
    where = obstacles[0].enclosing_center if obstacles else sc.passages[0].center if sc.passages else sc.start[0]
    near = around = 0
    for s in (sc.start, np.asarray(where, float) + rng.normal(scale=0.3, size=sc.start.shape)):
        seq = world.seq
        world.publish_sensing(k, s)
        for r, i in enumerate(sc.ids):
            ids = sensed(i, sc.out_neighbours(i), cut)
            seen = sense(s, r, np.array([sc.index(j) for j in ids], dtype=int), sc.control.d,
                         obstacles, sc.sensing_range, world.passages)
            near += len(seen.proximity)
            around += sum(len(a) for a in seen[3:])
            want = wire.Sensing("world", seq + r + 1, t, k, ids, seen.rel_neighbours,
                                tuple(sc.ids[j] for j in seen.proximity), *seen[2:])
            assert sent[i] == wire.encode(want), f"agent {i}"
        assert world.seq == seq + sc.n
    if obstacles or sc.passages:
        assert around, "nothing of the world in sensing range: those fields went untested"
    assert near, "no agent had another within d: the proximity rows went untested"
    if name == "paper-fig4-faults.toml":
        assert cut, "the sensing cut is not active at this step"
