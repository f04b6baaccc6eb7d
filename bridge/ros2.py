"""The live ROS 2 view of a running swarm (`formation bridge ros2 DIR`, docs/ros2.md).

It joins the run's router as the `bridge` user, whose access rules let it subscribe to the
world's state and the launcher's liveliness token and put nothing (bus/access.py). The
world sends its state only while a subscriber matches, at most every STATE_PERIOD of wall
time (world/node.py), so the run computes the same with or without a bridge. Each state is
republished with rclpy on the topics of `recording.rosview`, stamped in simulated time,
with /clock for viewers that run on simulated time (`use_sim_time`).
"""

from __future__ import annotations

import logging
import os
import signal
import sys
import threading

import numpy as np
import rclpy
import zenoh
from builtin_interfaces.msg import Duration, Time
from geometry_msgs.msg import (
    Point,
    Pose,
    PoseStamped,
    Quaternion,
    Transform,
    TransformStamped,
    Twist,
    TwistStamped,
    Vector3,
)
from rclpy.qos import DurabilityPolicy, QoSProfile
from rosgraph_msgs.msg import Clock
from std_msgs.msg import ColorRGBA, Float64, Header
from visualization_msgs.msg import Marker, MarkerArray

from formation_swarm.bus import keys, wire
from formation_swarm.bus.latest import LatestSample
from formation_swarm.bus.lifecycle import watch_launcher
from formation_swarm.core import metrics
from formation_swarm.core.agreement import rotate
from formation_swarm.recording import dt_nanoseconds, rosview as rv

try:  # no wheel provides tf2_msgs; a sourced ROS 2 install does
    from tf2_msgs.msg import TFMessage
except ImportError as exc:
    TFMessage, NO_TF = None, f"/tf is not published: tf2_msgs does not import ({exc}); source a ROS 2 install for it"
else:
    NO_TF = None

log = logging.getLogger("bridge")

NOT_RUNNING = 2  # as `formation stop` or `fault` for a run that is not running
IDENTITY = Quaternion(x=0.0, y=0.0, z=0.0, w=1.0)


def header(ns: int) -> Header:
    sec, nanosec = rv.stamp(ns)
    return Header(stamp=Time(sec=sec, nanosec=nanosec), frame_id=rv.WORLD_FRAME)


def marker_array(shapes, ns: int) -> MarkerArray:
    out = []
    for m in shapes:
        x, y, z = m.position
        sx, sy, sz = m.scale
        r, g, b, a = m.color
        out.append(Marker(header=header(ns), ns=m.ns, id=m.id, type=m.type, action=Marker.ADD,
                          pose=Pose(position=Point(x=x, y=y, z=z), orientation=IDENTITY),
                          scale=Vector3(x=sx, y=sy, z=sz), color=ColorRGBA(r=r, g=g, b=b, a=a),
                          lifetime=Duration(sec=0, nanosec=0),
                          points=[Point(x=px, y=py, z=pz) for px, py, pz in m.points]))
    return MarkerArray(markers=out)


class Bridge:
    def __init__(self, node, scenario):
        sc = self.sc = scenario
        self.dt_ns = dt_nanoseconds(sc.run.dt)
        self.edges = np.array([[sc.index(i), sc.index(j)] for i, j in sc.graph.sensing], dtype=int)
        latched = QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL)  # late viewers get the markers
        self.poses = {i: node.create_publisher(PoseStamped, rv.pose_topic(i), 10) for i in sc.ids}
        self.cmds = {i: node.create_publisher(TwistStamped, rv.cmd_vel_topic(i), 10) for i in sc.ids}
        self.tf = node.create_publisher(TFMessage, rv.TF, 100) if TFMessage is not None else None
        self.obstacles = node.create_publisher(MarkerArray, rv.OBSTACLES, latched) if sc.all_obstacles else None
        self.moving = any(ob.moving for ob in sc.all_obstacles)
        self.metrics = {rv.MIN_DISTANCE: node.create_publisher(Float64, rv.MIN_DISTANCE, 10),
                        rv.FORMATION_ERROR: node.create_publisher(Float64, rv.FORMATION_ERROR, 10)}
        self.clock = node.create_publisher(Clock, "/clock", 10)
        self.every = max(1, int(round(rv.MARKER_PERIOD / sc.run.dt)))
        self.last_markers = None
        self.states, self.bad, self.steps = 0, {}, []
        if self.obstacles is not None:
            self.send_markers(0)

    def send_markers(self, step: int) -> None:
        self.last_markers = step
        self.obstacles.publish(marker_array(rv.markers(self.sc, step * self.sc.run.dt), step * self.dt_ns))

    def formation_error(self, s: np.ndarray, agreed: np.ndarray) -> float:
        """As the world records it: each edge's offsets as its first agent scales and rotates them."""
        sc = self.sc
        if (agreed[:, 0] == 1.0).all() and not agreed[:, 1].any():
            return metrics.formation_error(s, sc.delta, self.edges)
        offsets = np.stack([rotate(sc.delta[[a, b]], agreed[a, 1]) / agreed[a, 0] for a, b in self.edges])
        return metrics.formation_error(s, offsets, self.edges)

    def publish(self, msg: wire.State) -> None:
        k, sc = msg.step, self.sc
        ns = k * self.dt_ns
        h, h_cmd = header(ns), header((k - 1) * self.dt_ns)  # v(k-1) applied from step k-1 on
        transforms = []
        for r, i in enumerate(sc.ids):
            x, y, z = rv.xyz(msg.s[r])
            self.poses[i].publish(PoseStamped(header=h, pose=Pose(position=Point(x=x, y=y, z=z), orientation=IDENTITY)))
            if k > 0:
                vx, vy, vz = rv.xyz(msg.v[r])
                self.cmds[i].publish(TwistStamped(header=h_cmd, twist=Twist(linear=Vector3(x=vx, y=vy, z=vz))))
            transforms.append(TransformStamped(header=h, child_frame_id=rv.agent_frame(i),
                                               transform=Transform(translation=Vector3(x=x, y=y, z=z), rotation=IDENTITY)))
        if self.tf is not None:
            self.tf.publish(TFMessage(transforms=transforms))
        self.metrics[rv.MIN_DISTANCE].publish(Float64(data=metrics.min_distance(msg.s)[0]))
        self.metrics[rv.FORMATION_ERROR].publish(Float64(data=self.formation_error(msg.s, msg.agreed)))
        self.clock.publish(Clock(clock=h.stamp))
        if self.moving and k - self.last_markers >= self.every:
            self.send_markers(k)
        self.states += 1

    def take(self, payload: bytes) -> None:
        try:
            msg = wire.decode(payload, wire.State, self.sc.run.dim, "world")
            if msg.s.shape[0] != self.sc.n or msg.v.shape != msg.s.shape or msg.agreed.shape != (self.sc.n, 2):
                raise wire.WireError("shape", f"state of {msg.s.shape[0]} agents, expected {self.sc.n}")
        except wire.WireError as err:
            self.bad[err.kind] = self.bad.get(err.kind, 0) + 1
            if self.bad[err.kind] == 1:
                log.warning("dropped a bad state (%s); further ones are only counted", err)
            return
        if not self.steps:
            self.steps = [msg.step, msg.step]
        self.steps[1] = msg.step
        self.publish(msg)


def run(conf: zenoh.Config, scenario, run_id: str) -> int:
    stop, why = threading.Event(), []

    def stop_for(reason: str) -> None:
        why.append(reason)
        stop.set()

    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda signum, _: stop_for(f"stopped by signal {signum}"))
    rclpy.init(signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)
    node = rclpy.create_node("formation_bridge")
    try:
        with zenoh.open(conf) as session:
            if not [r for r in session.liveliness().get(keys.alive_launcher(run_id), timeout=2.0) if r.ok is not None]:
                print(f"error: run {run_id} is not running (no launcher token on its router)", file=sys.stderr)
                return NOT_RUNNING
            bridge = Bridge(node, scenario)
            slot = LatestSample()  # a bridge that falls behind skips states
            declared = [session.declare_subscriber(keys.state(run_id), lambda s: slot.offer(s.payload.to_bytes())),
                        watch_launcher(session, run_id, lambda: stop_for("the run has ended"))]
            print(f"bridge: run {run_id}, {scenario.n} agents on ROS 2 (ROS_DOMAIN_ID={os.environ.get('ROS_DOMAIN_ID', '0')}): "
                  f"/formation/agent_<i>/pose, …/cmd_vel, /formation/metrics/*, /clock"
                  + (", /formation/obstacles" if scenario.all_obstacles else "") + (", /tf" if NO_TF is None else ""),
                  flush=True)
            if NO_TF:
                print(f"bridge: {NO_TF}", flush=True)
            while not stop.is_set():
                payload = slot.take(0.2)
                if payload is not None:
                    bridge.take(payload)
            del declared
        span = f", steps {bridge.steps[0]}-{bridge.steps[1]}" if bridge.steps else ""
        print(f"bridge: {why[0]}; {bridge.states} states republished{span}", flush=True)
        return 0
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
