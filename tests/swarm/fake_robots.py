"""Fake robots for the ROS 2 world's tests: one rclpy node per agent, each integrating the
Twist it last received (first order: x' = v, from the scenario's start) and publishing its
geometry_msgs/msg/PoseStamped at `--rate` Hz on the scenario's pose topic.

Every Twist a robot receives is appended to DIR/robot_<i>.jsonl at once (line-buffered),
with its monotonic arrival time and the robot's position then, so a test reads what each robot last got even after the
world was SIGKILLed; the start and end of a pause are lines there too.

    python -m tests.swarm.fake_robots SCENARIO DIR [--rate HZ] [--pause ID:AFTER:FOR]

`--pause`: agent ID's robot publishes no pose from AFTER s after its first non-zero Twist,
for FOR s (the motion capture loses it), and moves on with the Twist it holds.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import rclpy
from geometry_msgs.msg import PoseStamped, Twist
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import QoSProfile, ReliabilityPolicy

from formation_swarm.scenario import load


class FakeRobot:
    def __init__(self, i: int, start, pose_topic: str, cmd_topic: str, rate: float, log_path: Path,
                 pause: tuple[float, float] | None):
        self.node = rclpy.create_node(f"fake_robot_{i}")
        self.x = np.zeros(3)
        self.x[: len(start)] = start
        self.v = np.zeros(3)
        self.t = time.monotonic()
        self.pause, self.moved_at, self.paused = pause, None, False
        self.log = log_path.open("a", buffering=1)
        qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
        self.pub = self.node.create_publisher(PoseStamped, pose_topic, qos)
        self.sub = self.node.create_subscription(Twist, cmd_topic, self.on_twist, qos)
        self.timer = self.node.create_timer(1.0 / rate, self.tick)

    def advance(self) -> float:
        now = time.monotonic()
        self.x += self.v * (now - self.t)
        self.t = now
        return now

    def on_twist(self, msg: Twist) -> None:
        now = self.advance()
        self.v = np.array([msg.linear.x, msg.linear.y, msg.linear.z])
        if self.moved_at is None and self.v.any():
            self.moved_at = now
        self.log.write(json.dumps({"t": now, "v": self.v.tolist(), "x": self.x.tolist()}) + "\n")

    def tick(self) -> None:
        now = self.advance()
        pausing = (self.pause is not None and self.moved_at is not None
                   and self.pause[0] <= now - self.moved_at < self.pause[0] + self.pause[1])
        if pausing != self.paused:
            self.paused = pausing
            self.log.write(json.dumps({"t": now, "event": "pause" if pausing else "resume"}) + "\n")
        if pausing:
            return
        msg = PoseStamped()
        msg.header.frame_id = "world"
        msg.header.stamp = self.node.get_clock().now().to_msg()
        msg.pose.position.x, msg.pose.position.y, msg.pose.position.z = map(float, self.x)
        msg.pose.orientation.w = 1.0
        self.pub.publish(msg)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m tests.swarm.fake_robots")
    p.add_argument("scenario", type=Path)
    p.add_argument("out", type=Path)
    p.add_argument("--rate", type=float, default=100.0)
    p.add_argument("--pause", default=None, help="ID:AFTER:FOR")
    a = p.parse_args(argv)
    sc = load(a.scenario)
    pause = {}
    if a.pause:
        i, after, length = a.pause.split(":")
        pause[int(i)] = (float(after), float(length))
    rclpy.init()
    robots = [FakeRobot(ag.id, ag.start, sc.world.pose_topic_of(ag.id), sc.world.cmd_topic_of(ag.id), a.rate,
                        a.out / f"robot_{ag.id}.jsonl", pause.get(ag.id)) for ag in sc.agents]
    executor = SingleThreadedExecutor()
    for r in robots:
        executor.add_node(r.node)
    (a.out / "ready").write_text("ready\n")
    try:
        executor.spin()
    except KeyboardInterrupt:
        pass
    return 0


if __name__ == "__main__":
    sys.exit(main())
