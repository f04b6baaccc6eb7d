import subprocess
import sys

import pytest

from formation_swarm.scenario import ScenarioError, load, loads
from tests.conftest import ROOT, SCENARIOS

GOOD = (SCENARIOS / "paper-fig4.toml").read_text()


def edited(old: str, new: str) -> str:
    assert old in GOOD, old
    return GOOD.replace(old, new, 1)


@pytest.mark.parametrize("path", sorted(SCENARIOS.glob("*.toml")), ids=lambda p: p.name)
def test_shipped_scenarios_load(path):
    sc = load(path)
    assert sc.n >= 2 and sc.run.steps > 0


def test_derived_values():
    sc = loads(GOOD)
    assert sc.ids == (1, 2, 3, 4, 5) and sc.leader.id == 1
    assert sc.out_neighbours(2) == (1, 3) and sc.in_neighbours(1) == (2, 3, 4, 5)
    assert sc.communication_diameter == 4  # a path of 5
    assert 3 in sc.out_neighbours(2) and 2 not in sc.out_neighbours(3)
    assert sc.run.steps == 10000


@pytest.mark.parametrize(
    "old, new, message",
    [
        ("dt = 0.001", "dt = 0.001\nspeed = 3", r"scenario\.speed: unknown key"),
        ("dt = 0.001", "dt = -0.001", r"scenario\.dt: must be positive"),
        ("duration = 10.0", "duration = 0", r"scenario\.duration: must be positive"),
        ("dt = 0.001", "dt = nan", r"scenario\.dt: must be finite"),
        ("alpha = 1.0", "alpha = inf", r"control\.alpha: must be finite"),
        ("dim = 2", 'dim = "2"', r"scenario\.dim: expected an integer"),
        ("dim = 2", "dim = 4", r"scenario\.dim: must be 2 or 3"),
        ('law = "eq7"', 'law = "eq5"', r"control\.law: no installed law 'eq5'; installed: eq6, eq7"),
        ("alpha = 1.0", "", r"control\.alpha: law eq7 needs it"),
        ('law = "eq7"', 'law = "eq7"\nparams = { k = 2.0 }', r"control\.params\.k: the built-in laws take no \[control\.params\]"),
        ("beta = 3.0", "beta = 0.9", r"control\.beta: Theorem 1 needs \|f\(t\)\| < beta.*reaches 1 >= beta = 0\.9"),
        ("start = [0.6, -0.45]", "start = [0.6]", r"agent\[id=2\]\.start: expected 2 numbers \(dim = 2\), got 1"),
        ("offset = [1.0, 1.0]", "offset = [1.0, 1.0, 0.0]", r"agent\[id=3\]\.offset: expected 2 numbers"),
        ("id = 3", "id = 2", r"agent\[id=2\]\.id: duplicate id"),
        ("[[2, 1], [3, 1]", "[[2, 1], [3, 9]", r"graph\.sensing\[1\]: edge \[3, 9\] names unknown agent 9"),
        ("[[2, 1], [3, 1]", "[[2, 2], [3, 1]", r"graph\.sensing\[0\]: edge \[2, 2\] is a self-loop"),
        ("[[2, 1], [3, 1]", "[[2, 3], [3, 1]", None),  # still fine: 2 reaches the leader via 3
        ("[[2, 1], [3, 1], [4, 1], [5, 1], [2, 3], [4, 5]]", "[[2, 1], [3, 1], [4, 5], [5, 4]]",
         r"graph\.sensing: Assumption 1 violated: agent\(s\) \[4, 5\] have no directed sensing path to the leader 1"),
        ("[[1, 2], [2, 3], [3, 4], [4, 5]]", "[[1, 2], [2, 3], [4, 5]]", r"graph\.communication: .*not connected"),
        ("[leader]\nid = 1", "[leader]\nid = 7", r"leader\.id: no \[\[agent\]\] has id 7"),
        ("omega = 1.0", "omega = 1.0\nspeed = 1.0", r"leader\.speed: unknown key"),
        ('trajectory = "sine"', 'trajectory = "circle"', r"leader\.trajectory: expected one of"),
        ("[graph]", "[graphs]", r"<top>\.graphs: unknown key"),
        ("seed = 1", "seed = 1.5", r"scenario\.seed: expected an integer"),
        ("\nd = 0.5\n", "\nd = 0.5\nmax_speed = 0", r"control\.max_speed: must be positive"),
        # the sinusoid's speed reaches ||(1, 0) ± (0, 1)|| = sqrt(2)
        ("\nd = 0.5\n", "\nd = 0.5\nmax_speed = 1.4",
         r"control\.max_speed: the leader must stay below it: its trajectory reaches a speed of 1\.41421 m/s"),
        ("\nd = 0.5\n", "\nd = 0.5\nmax_speed = 1.5", None),
        ("\nd = 0.5\n", "\nd = 0.5\ncollision_distance = -0.01", r"control\.collision_distance: must be positive"),
        ("start = [0.0, 0.0]\noffset = [0.0, 0.0]", "start = [0.0, 0.0]\noffset = [0.5, 0.0]",
         r"agent\[id=1\]\.offset: the leader's offset must be zero .*got \[0\.5, 0\.0\]"),
    ],
)
def test_bad_scenarios_are_refused_naming_the_field(old, new, message):
    text = edited(old, new)
    if message is None:
        loads(text, "x.toml")
        return
    with pytest.raises(ScenarioError, match=r"^x\.toml: " + message):
        loads(text, "x.toml")


def test_toml_syntax_error_names_the_line():
    with pytest.raises(ScenarioError, match=r"^bad\.toml: TOML syntax error: .*line 3"):
        loads("[scenario]\nname = 'x'\ndim = = 2\n", "bad.toml")


def test_missing_key_is_named():
    with pytest.raises(ScenarioError, match=r"scenario\.duration: missing"):
        loads(GOOD.replace("duration = 10.0\n", ""), "x.toml")


def test_cli_refuses_a_bad_file_with_one_line_and_exit_2(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text(edited("dt = 0.001", "dt = 0"))
    out = subprocess.run([sys.executable, "-m", "formation_swarm", "run", str(bad), "--out", str(tmp_path / "run")],
                         cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert out.returncode == 2
    assert out.stderr.strip().splitlines() == [f"error: {bad}: scenario.dt: must be positive, got 0"]
    assert not (tmp_path / "run").exists()  # refused before any process started


def test_cli_check_refuses_a_leader_offset_with_exit_2(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text(edited("start = [0.0, 0.0]\noffset = [0.0, 0.0]", "start = [0.0, 0.0]\noffset = [0.0, -1.0]"))
    out = subprocess.run([sys.executable, "-m", "formation_swarm", "check", str(bad)],
                         cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert out.returncode == 2
    assert "agent[id=1].offset: the leader's offset must be zero" in out.stderr


FIG8 = (SCENARIOS / "paper-fig8.toml").read_text()


@pytest.mark.parametrize(
    "old, new, message",
    [
        ("waypoints = [[13.0, 0.0]]", "waypoints = [[3.0, 0.0], [3.0, 1.0], [13.0, 1.0]]",
         r"obstacle\[0\]: Assumption 2 violated: the leader's leg 1 crosses it, not more than eps = 0\.1 away"),
        ("waypoints = [[13.0, 0.0]]", "waypoints = [[13.0, 2.7]]",
         r"obstacle\[0\]: Assumption 2 violated: the leader's leg 0 passes 0\.0\d+ m from it"),
        ("eps1 = 0.05", "eps1 = 0.2", r"control\.eps1: Sec\. 3\.3 needs eps1 < eps"),
        ('shape = "polygon"', 'shape = "sphere"', r"obstacle\[0\]\.shape: a sphere needs dim = 3"),
        ("convex = false", "convex = true", r"obstacle\[0\]\.convex: the polygon is not convex"),
    ],
)
def test_bad_obstacles_are_refused(old, new, message):
    assert old in FIG8, old
    with pytest.raises(ScenarioError, match=r"^x\.toml: " + message):
        loads(FIG8.replace(old, new, 1), "x.toml")


def test_obstacle_on_an_agents_start_is_refused():
    text = GOOD + '\n[[obstacle]]\nshape = "circle"\ncenter = [1.3, 1.2]\nradius = 0.2\n'
    with pytest.raises(ScenarioError, match=r"obstacle\[0\]: overlaps the start of agent 3"):
        loads(text, "x.toml")


def test_passage_narrower_than_the_repulsion_band_is_refused():
    text = GOOD + '\n[[passage]]\ncenter = [50.0, 0.0]\naxis = [1.0, 0.0]\nlength = 2.0\nwidth = 0.8\n'
    with pytest.raises(ScenarioError, match=r"passage\[0\]\.width: must exceed 2 d"):
        loads(text, "x.toml")


def test_max_speed_and_collision_distance_round_trip_and_default_unset():
    from formation_swarm.scenario import dumps

    assert loads(GOOD).control.max_speed is None and loads(GOOD).control.collision_distance == 0.03
    sc = loads(edited("\nd = 0.5\n", "\nd = 0.5\nmax_speed = 2.5\ncollision_distance = 0.05"))
    assert sc.control.max_speed == 2.5 and sc.control.collision_distance == 0.05
    assert loads(dumps(sc)) == sc and loads(dumps(loads(GOOD))) == loads(GOOD)


def test_check_warns_of_stiff_repulsion_naming_the_distance():
    fig6 = SCENARIOS / "paper-fig6.toml"
    out = subprocess.run([sys.executable, "-m", "formation_swarm", "check", str(fig6), str(SCENARIOS / "paper-fig3.toml"),
                          str(SCENARIOS / "paper-fig4.toml")], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert out.returncode == 0
    lines = out.stderr.splitlines()
    fig6_line = next(line for line in lines if str(fig6) in line and "stiff repulsion" in line)
    assert "overshoots everywhere in the repulsion band" in fig6_line and "kicks 0.394 m" in fig6_line
    assert any("paper-fig4.toml" in line and "overshoots below 0.384 m" in line for line in lines)
    assert not any("paper-fig3.toml" in line and "stiff" in line for line in lines)  # law (6): no repulsion


def test_algorithm1_runs_exactly_L_G_rounds_and_that_is_enough_proposition1():
    from formation_swarm.core import agreement

    sc = load(SCENARIOS / "algorithm1-path6.toml")
    assert sc.communication_diameter == 5
    assert sc.agreement_rounds == 5 and all(sc.agent_params(i).rounds == 5 for i in sc.ids)
    values = {i: (1.0, 0.0) for i in sc.ids}
    values[6] = (4.0, 0.0)  # only the front agent needs the passage
    neighbours = {i: sc.comm_neighbours(i) for i in sc.ids}
    final = agreement.algorithm1(values, neighbours, sc.agent_params(1).rounds)[-1]
    assert set(final.values()) == {(4.0, 0.0)}


FIG5 = (SCENARIOS / "paper-fig5.toml").read_text()


def test_assumption2_is_checked_on_a_sine_leaders_sampled_path():
    # fig. 5's leader goes straight along y = 0 at 1 m/s: an obstacle 0.03 m off its path
    text = FIG5 + '\n[[obstacle]]\nshape = "circle"\ncenter = [4.0, 0.13]\nradius = 0.1\n'
    with pytest.raises(ScenarioError, match=r"obstacle\[3\]: Assumption 2 violated: the leader's sine path "
                                            r"at t = 4 s passes 0\.03 m from it"):
        loads(text, "x.toml")
    loads(text.replace("[4.0, 0.13]", "[4.0, 0.16]"), "x.toml")  # 0.06 > eps = 0.05: fine


def test_assumption2_is_checked_against_passage_walls():
    # a corridor beside fig. 8's straight leg y = 0 whose lower wall (y in [0.05, 0.25]) is 0.05 from it
    text = FIG8 + ('\n[[passage]]\ncenter = [7.0, 1.45]\naxis = [1.0, 0.0]\nlength = 1.0\nwidth = 2.4\n')
    with pytest.raises(ScenarioError, match=r"passage\[0\]: Assumption 2 violated: the leader's leg 0 passes 0\.05"):
        loads(text, "x.toml")


def test_check_says_which_assumptions_it_does_not_cover():
    out = subprocess.run([sys.executable, "-m", "formation_swarm", "check", str(SCENARIOS / "paper-fig9.toml")],
                         cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert out.returncode == 0
    assert "not checked: Assumption 2 against moving obstacles" in out.stdout
    assert "not checked: Assumption 3, second part, for moving obstacles" in out.stdout
    assert "checked while running: Assumption 3, first part" in out.stdout


def test_assumption3_convex_obstacles_near_a_nonconvex_one_must_be_inside_its_circle():
    # fig. 8's first U obstacle: vertices (2.8..3.2, 0.8..1.2), enclosing circle about (3, 1)
    # (the vertices' mean) of radius 0.30. A convex circle beside it, reaching into the evasion band:
    beside = '\n[[obstacle]]\nshape = "circle"\ncenter = [3.0, 1.45]\nradius = 0.1\n'
    with pytest.raises(ScenarioError, match=r"obstacle\[\d\]: Assumption 3 violated: this convex obstacle comes "
                                            r"within r \+ eps = 0\.401 m of the centre of nonconvex obstacle\[0\] but is not inside its enclosing circle"):
        loads(FIG8 + beside, "x.toml")
    # inside the circle (in the U's notch) it is fine, and so is one far away
    loads(FIG8 + beside.replace("[3.0, 1.45]", "[3.0, 1.05]").replace("0.1\n", "0.04\n"), "x.toml")
    loads(FIG8 + beside.replace("[3.0, 1.45]", "[3.0, 2.0]"), "x.toml")
