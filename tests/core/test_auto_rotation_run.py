"""`rotation = "auto"` in a run (issue 35): a 5-agent line across the direction of travel
meets a corridor 1.5 m wide. The paper's circle would shrink it by σ = 4 / (1.5 - 2d) =
3.64 whatever θ; with "auto" each agent that senses the corridor chooses θ = ±π/2 from the
sensed axis, which lines the line up with the corridor: its extent across is zero, so
σ = 1, and the formation turns, passes without collision and never enters a wall."""

import numpy as np
import pytest

from formation_swarm.core import metrics
from formation_swarm.core.kinematics import obstacle_distances, obstacles_at
from formation_swarm.core.reference import run_reference
from formation_swarm.scenario import loads

LINE = """
[scenario]
name = "line-auto"
dim = 2
dt = 0.002
duration = 9.0
seed = 3

[control]
law = "eq7"
alpha = 1.0
beta = 3.0
d = 0.2

[sensing]
range = 1.5

[leader]
id = 1
trajectory = "sine"
velocity = [0.6, 0.0]
amplitude = [0.0, 0.0]
omega = 0.0

[[agent]]
id = 1
start = [0.0, 0.0]
offset = [0.0, 0.0]

[[agent]]
id = 2
start = [0.0, 1.0]
offset = [0.0, 1.0]

[[agent]]
id = 3
start = [0.0, 2.0]
offset = [0.0, 2.0]

[[agent]]
id = 4
start = [0.0, -1.0]
offset = [0.0, -1.0]

[[agent]]
id = 5
start = [0.0, -2.0]
offset = [0.0, -2.0]

[[passage]]
center = [2.5, 0.0]
axis = [1.0, 0.0]
length = 1.0
width = 1.5
rotation = ROTATION

[graph]
sensing = [[2, 1], [4, 1], [3, 2], [5, 4]]
communication = [[1, 2], [2, 3], [1, 4], [4, 5]]
"""


def test_the_circle_would_shrink_the_line_by_3_64():
    sc = loads(LINE.replace("ROTATION", str(np.pi / 2)))
    (pair,) = [p for p, k in sc.agreement_pairs.pairs.items() if k is not None and p[0] > 3]
    assert pair[0] == pytest.approx(4.0 / 1.1)  # 3.636: what the paper's circle asks for


def test_auto_turns_the_line_into_the_corridor_without_shrinking_it():
    sc = loads(LINE.replace("ROTATION", '"auto"'))
    tr = run_reference(sc)
    held = {tuple(p) for p in tr.agreed.reshape(-1, 2)}
    turned = [p for p in held if p != (1.0, 0.0)]
    assert turned and all(p[0] == 1.0 and abs(abs(p[1]) - np.pi / 2) < 1e-9 for p in turned), held
    assert all(sc.agreement_pairs.allows(p) for p in held)  # the judge: legitimate
    closest = min(metrics.min_distance(s)[0] for s in tr.s[::5])
    walls = min(obstacle_distances(s, obstacles_at(sc.all_obstacles, 0.0)).min() for s in tr.s[::5])
    assert closest > sc.control.collision_distance and walls > 0, (closest, walls)
    assert tr.s[-1, :, 0].min() > 3.0  # every agent through the corridor (x = 2 to 3)
