"""The ROS 2 world: robots in the loop where the simulated world integrates eq. (1)
(docs/ros2.md, "Robots in the loop").

It is `world.node.World` in real time with two things changed. s(k) is measured: the
newest pose of each robot (geometry_msgs/msg/PoseStamped on its `[world]` pose topic, e.g.
from motion capture). And each agent's command goes to its robot as
geometry_msgs/msg/Twist on its cmd topic, clipped to `[control] max_speed`, when it
arrives (as it applies from its arrival in the simulated world), and at a tick to each
robot that got none since the last (a heartbeat: the newest command, or zero). The sensing
(graph, ranges, obstacles), the command watchdog, health, the overload policy, the
recording and the checks are the simulated world's, unchanged. A robot gets a zero Twist

- at every tick while its agent is down (dead, killed, stale) or its newest pose is older
  than `[world] pose_timeout`; the agent is then stopped, as by the watchdog, until a
  pose comes again;
- when the run ends, however it ends (`finish`: completed, failed, SIGTERM or SIGINT, the
  launcher gone), and once more as the process unwinds (`run`).

rclpy is imported here only. Its threads (the DDS participant's) start in `Robots`, in the
world process, after the fork server forked it (docs/architecture.md); no executor thread.
"""

from __future__ import annotations

import logging
import threading
import time
from pathlib import Path

import numpy as np
import rclpy
import zenoh
from geometry_msgs.msg import PoseStamped, Twist
from rclpy.context import Context
from rclpy.duration import Duration
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions

from formation_swarm.bus import wire
from formation_swarm.core.kinematics import clip_speed
from formation_swarm.scenario.modes import RunOptions
from formation_swarm.world.node import World
from formation_swarm.world.realtime import Latest

log = logging.getLogger("world")

STOP_REPEAT = 3  # zero Twists sent at the end, STOP_GAP apart: a best-effort subscriber may lose one
STOP_GAP = 0.01  # s
ACK_WAIT = 0.5  # s to wait for reliable subscribers to acknowledge the last zero Twist
REALTIME_ONLY = "the ROS 2 world runs in real time only: use --mode realtime (robots do not wait for a lockstep)"


class Robots:
    """The robots' side of the world: one pose subscription and one Twist publisher per
    agent, on a node of its own. No executor spins it: the world takes the newest pose of
    each robot when it needs it (`latest`, at a tick), as a zenoh RingChannel(1) would
    give it; the subscriptions keep one pose each (depth 1)."""

    def __init__(self, scenario):
        w, self.ids, self.dim = scenario.world, scenario.ids, scenario.run.dim
        n = len(self.ids)
        self.topics = {i: {"pose": w.pose_topic_of(i), "cmd": w.cmd_topic_of(i)} for i in self.ids}
        self.pos = np.full((n, self.dim), np.nan)
        self.arrived = np.full(n, -np.inf)  # time.time() of each robot's newest pose
        self.received = np.zeros(n, dtype=np.int64)  # poses taken (at most one per robot and tick)
        self.bad = np.zeros(n, dtype=np.int64)  # poses with a non-finite position, dropped
        # Our own context, without rclpy's signal handlers: the world handles SIGTERM and SIGINT.
        self.context = Context()
        rclpy.init(context=self.context, signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node("formation_world", context=self.context)
        cmd_qos = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE)
        pose_qos = QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT)  # matches either kind of publisher
        self.pubs = [self.node.create_publisher(Twist, self.topics[i]["cmd"], cmd_qos) for i in self.ids]
        self.subs = [self.node.create_subscription(PoseStamped, self.topics[i]["pose"], lambda _: None, pose_qos)
                     for i in self.ids]

    def latest(self) -> tuple[np.ndarray, np.ndarray]:
        """The newest position of each robot (NaN before its first pose) and its arrival
        time (time.time(), as DDS stamps it on receipt)."""
        for r, sub in enumerate(self.subs):
            while True:
                with sub.handle:  # what rclpy's executor does to take a message
                    got = sub.handle.take_message(sub.msg_type, False)
                if got is None:
                    break
                msg, info = got
                p = msg.pose.position
                x = np.array((p.x, p.y, p.z)[: self.dim])
                if not np.isfinite(x).all():
                    self.bad[r] += 1
                    continue
                self.pos[r] = x
                stamp = info.get("received_timestamp", 0) if isinstance(info, dict) else 0
                self.arrived[r] = stamp * 1e-9 if stamp > 0 else time.time()
                self.received[r] += 1
        return self.pos.copy(), self.arrived.copy()

    def without_pose(self) -> list[int]:
        self.latest()
        return [i for i, n in zip(self.ids, self.received) if n == 0]

    def send(self, v: np.ndarray) -> None:
        """Each robot's velocity (rows by id) as a Twist."""
        for r, row in enumerate(v):
            self.send_one(r, row)

    def send_one(self, r: int, v: np.ndarray) -> None:
        """Robot r's velocity as a Twist: linear only, in the poses' frame."""
        msg = Twist()
        msg.linear.x, msg.linear.y = float(v[0]), float(v[1])
        if self.dim == 3:
            msg.linear.z = float(v[2])
        self.pubs[r].publish(msg)

    def stop_all(self) -> None:
        """A zero Twist to every robot, STOP_REPEAT times, then wait (ACK_WAIT at most) until
        the reliable subscribers have it."""
        zero = np.zeros((len(self.ids), self.dim))
        for n in range(STOP_REPEAT):
            if n:
                time.sleep(STOP_GAP)
            self.send(zero)
        for pub in self.pubs:
            pub.wait_for_all_acked(Duration(seconds=ACK_WAIT))

    def close(self) -> None:
        self.node.destroy_node()
        self.context.try_shutdown()


class Ros2World(World):
    def __init__(self, scenario, run_id: str, run_dir: Path, opts: RunOptions):
        if opts.mode != "realtime":
            raise ValueError(REALTIME_ONLY)
        super().__init__(scenario, run_id, run_dir, opts)
        self.pose_timeout = scenario.world.pose_timeout
        self.no_pose = np.zeros(scenario.n, dtype=bool)  # robots told to stop for want of a pose
        self.pose_counts = {"pose_timeouts": 0, "poses_back": 0, "pose_lost_steps": 0}
        self.timeouts_of = np.zeros(scenario.n, dtype=np.int64)  # pose timeouts per agent
        # Robots cleared to move at the last tick (agent up, pose fresh); a command arriving
        # meanwhile goes straight to its robot only then. The lock orders that against the
        # zero Twists of a tick and of the end.
        self.moving = np.zeros(scenario.n, dtype=bool)
        self.forwarded = np.zeros(scenario.n, dtype=bool)  # a command went to the robot since the last tick
        self.moving_lock = threading.Lock()

    def run(self, conf: zenoh.Config) -> int:
        try:
            self.robots = Robots(self.sc)
        except Exception as exc:  # rclpy's errors (RCLError, e.g. no writable ROS_LOG_DIR) are bare Exceptions
            log.error("cannot start ROS 2: %s", exc)
            return 1
        try:
            self.stop_robots()  # hold still until the run starts
            return super().run(conf)
        finally:
            try:
                self.stop_robots()  # again, whatever happened in between
            finally:
                self.robots.close()

    def stop_robots(self) -> None:
        """No robot is cleared to move from here on, and each gets zero Twists."""
        with self.moving_lock:
            self.moving[:] = False
        self.robots.stop_all()

    def wait_for_agents(self) -> bool:
        """A pose from every robot (within the start-up timeout), then every agent's token."""
        deadline = time.monotonic() + self.startup_timeout
        while missing := self.robots.without_pose():
            if self.stop.is_set():
                return False
            if time.monotonic() > deadline:
                topics = ", ".join(self.robots.topics[i]["pose"] for i in missing)
                self.fail(f"no pose from the robot(s) of agent(s) {missing} within {self.startup_timeout:g} s "
                          f"(on {topics})")
                return False
            self.stop.wait(0.02)
        return super().wait_for_agents()

    def positions_at_start(self) -> np.ndarray:
        s, _ = self.robots.latest()
        gap = np.linalg.norm(s - self.sc.start, axis=1)
        r = int(np.argmax(gap))
        self.note(0, f"robots measured at the start: the farthest from its scenario start is agent "
                     f"{self.sc.ids[r]}, {gap[r]:.3g} m")
        return s

    def offer(self, agent: int, msg: wire.Command) -> None:
        """A command goes to its robot as it arrives, as a command applies from its arrival
        in the simulated world; only to a robot cleared to move at the last tick whose newest
        pose is still within pose_timeout, and only while the watchdog would apply it."""
        latest = self.lockstep
        latest.offer(agent, msg)
        if not isinstance(latest, Latest):  # before the real-time loop
            return
        r = latest.row[agent]
        with latest.lock:
            if latest.step[r] != msg.step:  # refused: not newer than the one held
                return
        if (self.step_now - msg.step) * self.sc.run.dt > self.command_max_age * (1 + 1e-9):
            return
        v, _ = clip_speed(msg.v[None], self.sc.control.max_speed)
        with self.moving_lock:
            if not self.moving[r]:
                return
            if time.time() - self.robots.arrived[r] > self.pose_timeout:
                # The loop is late (a loaded machine): the tick that cleared this robot is older
                # than its pose may be. Stop it now rather than move it on a stale clearance.
                self.moving[r] = False
                self.robots.send_one(r, np.zeros(self.sc.run.dim))
                return
            self.robots.send_one(r, v[0])
            self.forwarded[r] = True

    def actuate(self, k: int, s: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Measure s(k); clear the robots to move whose agent is up and whose pose is fresh,
        and send a zero Twist to the others and its agent's newest command to each robot
        that got none since the last tick (a heartbeat: every robot hears from the world
        every tick). The velocities that led to s(k) are the loop's, zero for a robot that
        was not cleared."""
        pos, arrived = self.robots.latest()
        now = time.time()
        applied = np.where(self.moving[:, None], v, 0.0)
        self._watch_poses(k, now - arrived)
        latest = self.lockstep  # world.realtime.Latest: the newest command of each agent
        with latest.lock:
            cmd = latest.v.copy()
        up = set(self.health.up())
        moving = np.array([i in up for i in self.sc.ids]) & ~self.no_pose
        cmd[~moving] = 0.0
        cmd, _ = clip_speed(cmd, self.sc.control.max_speed)
        with self.moving_lock:
            for r in np.flatnonzero(~moving | ~self.forwarded):  # each robot hears from us once a tick at least
                self.robots.send_one(r, cmd[r])
            self.moving, self.forwarded[:] = moving, False
        return pos, applied

    def _watch_poses(self, k: int, age: np.ndarray) -> None:
        lost = age > self.pose_timeout
        self.pose_counts["pose_lost_steps"] += int(lost.sum())
        for r in np.flatnonzero(lost & ~self.no_pose):
            self.pose_counts["pose_timeouts"] += 1
            self.timeouts_of[r] += 1
            i = self.sc.ids[r]
            self.note(k, f"agent {i}: no pose from its robot on {self.robots.topics[i]['pose']} for {age[r]:.3g} s "
                         f"(pose_timeout {self.pose_timeout:g} s): a zero Twist; it stops until poses come back", "WARN")
        for r in np.flatnonzero(~lost & self.no_pose):
            self.pose_counts["poses_back"] += 1
            self.note(k, f"agent {self.sc.ids[r]}: poses again from its robot; it moves again")
        self.no_pose = lost

    def finish(self) -> None:
        try:
            self.stop_robots()  # first: whatever ended the run, the robots stop now
        finally:
            if self.realtime is not None:
                self.realtime["robots"] = self.robot_numbers()
            super().finish()

    def robot_numbers(self) -> dict:
        """world.json `realtime.robots` (summary.json too)."""
        received, bad = self.robots.received.tolist(), self.robots.bad.tolist()
        return {"pose_timeout": self.pose_timeout, **self.pose_counts,
                "pose_timeouts_by_agent": {str(i): int(c) for i, c in zip(self.sc.ids, self.timeouts_of) if c},
                "poses": dict(zip(map(str, self.sc.ids), received)),
                "bad_poses": dict(zip(map(str, self.sc.ids), bad)),
                "topics": {str(i): t for i, t in self.robots.topics.items()}}


def run(conf: zenoh.Config, scenario, run_id: str, run_dir: Path, opts: RunOptions) -> int:
    try:
        world = Ros2World(scenario, run_id, run_dir, opts)
    except ValueError as exc:
        log.error("%s", exc)
        return 2
    return world.run(conf)
