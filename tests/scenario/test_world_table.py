"""`[world]`: which world plays the run (docs/ros2.md, "Robots in the loop"). The simulated
one stays the default; `kind = "ros2"` names robots' topics, validated once, written back
into the run folder's scenario.toml, and refused in lockstep before any process starts."""

import pytest

from formation_swarm.cli.main import main
from formation_swarm.scenario import ScenarioError, dumps, loads
from formation_swarm.scenario.model import WorldSettings
from tests.conftest import SCENARIOS

GOOD = (SCENARIOS / "paper-fig4.toml").read_text()


def test_the_simulated_world_is_the_default_and_is_written_back():
    sc = loads(GOOD)
    assert sc.world == WorldSettings() and sc.world.kind == "sim"
    assert loads(dumps(sc)) == sc


def test_a_ros2_world_names_each_robots_topics_and_round_trips():
    sc = loads(GOOD + '\n[world]\nkind = "ros2"\npose_timeout = 0.3\npose_topics = { 3 = "/mocap/cf3/pose" }\n')
    w = sc.world
    assert (w.kind, w.pose_timeout) == ("ros2", 0.3)
    assert [w.pose_topic_of(i) for i in (2, 3)] == ["/agent_2/pose", "/mocap/cf3/pose"]
    assert w.cmd_topic_of(3) == "/agent_3/cmd_vel"
    assert loads(dumps(sc)) == sc


@pytest.mark.parametrize("table, message", [
    ('kind = "gazebo"', "world.kind: expected one of 'sim', 'ros2'"),
    ('pose_timeout = 0', "world.pose_timeout: must be positive"),
    ('pose_topic = "/robot/pose"', "world.pose_topic: must hold {id}"),
    ('cmd_topic = "/agent_{id}/cmd vel"', "world.cmd_topic: not a ROS 2 topic name"),
    ('pose_topic = "/{id}/pose"', "world.pose_topic: not a ROS 2 topic name"),
    ('pose_topics = { 9 = "/mocap/x/pose" }', "world.pose_topics.9: no \\[\\[agent\\]\\] has id 9"),
    ('pose_topics = { 3 = "/agent_2/pose" }', "world.pose_topic: agents 2 and 3 share the topic '/agent_2/pose'"),
    ('pose_topics = { robot = "/x/pose" }', "world.pose_topics.robot: keys are agent ids"),
    ('pose_topics = "/x/pose"', "world.pose_topics: expected a table of agent id = topic"),
    ('rate = 100', "world.rate: unknown key"),
])
def test_a_bad_world_table_is_refused_naming_the_field(table, message):
    kind = "" if table.startswith("kind") else 'kind = "ros2"\n'
    with pytest.raises(ScenarioError, match=message):
        loads(GOOD + f"\n[world]\n{kind}{table}\n")


def test_the_ros2_world_is_refused_in_lockstep_before_anything_starts(tmp_path, capsys):
    path = tmp_path / "ros2.toml"
    path.write_text(GOOD + '\n[world]\nkind = "ros2"\n')
    assert main(["run", str(path), "--out", str(tmp_path / "run")]) == 2
    assert "runs in real time only: add --mode realtime" in capsys.readouterr().err
    assert not (tmp_path / "run").exists()


def test_the_ros2_world_without_the_extra_is_refused_before_anything_starts(tmp_path, capsys, monkeypatch):
    import importlib.util

    find_spec = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "rclpy" else find_spec(name, *a))
    path = tmp_path / "ros2.toml"
    path.write_text(GOOD + '\n[world]\nkind = "ros2"\n')
    assert main(["run", str(path), "--mode", "realtime", "--out", str(tmp_path / "run")]) == 2
    assert f'{path}: [world] kind = "ros2" needs the ros2 extra: pip install -e' in capsys.readouterr().err
    assert not (tmp_path / "run").exists()
