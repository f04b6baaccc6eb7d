"""A run seen from ROS 2 (docs/ros2.md): `formation bridge ros2` joins a running swarm and an
rclpy subscriber in the test receives the poses the recording holds; the bridge's
credential cannot put anything on the run; the run equals the in-process reference; and
`formation export --mcap` writes the run as ROS 2 messages that another reader (mcap_ros2's
own CDR decoder, not the rosbags serializer that wrote them) reads back bit for bit."""

import json
import os
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy", reason="the ros2 extra is not installed (pip install -e '.[ros2]')")
pytest.importorskip("mcap_ros2", reason="the ros2 extra is not installed (pip install -e '.[ros2]')")
pytest.importorskip("rosbags", reason="the ros2 extra is not installed (pip install -e '.[ros2]')")
zenoh = pytest.importorskip("zenoh")

from formation_swarm.bus import access, keys, wire  # noqa: E402
from formation_swarm.bus.session import client_config  # noqa: E402
from formation_swarm.core.reference import run_reference  # noqa: E402
from formation_swarm.recording import dt_nanoseconds, rosview as rv  # noqa: E402
from formation_swarm.recording.read import read_scalars, read_trajectories  # noqa: E402
from formation_swarm.scenario import load, parse_fault  # noqa: E402
from tests.conftest import ROOT, SCENARIOS, Launcher, variant  # noqa: E402

# Even domain ids for these tests, odd ones for the ROS 2 world's (tests of issue 27's part 3).
DOMAIN = str(20 + 2 * (os.getpid() % 40))


@pytest.fixture(scope="module")
def ros_env(tmp_path_factory):
    home = tmp_path_factory.mktemp("ros-home")
    env = {"ROS_HOME": str(home), "ROS_LOG_DIR": str(home / "log"), "ROS_DOMAIN_ID": DOMAIN,
           "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}
    saved = {k: os.environ.get(k) for k in env}
    os.environ.update(env)  # rclpy in this process and the bridge started from it
    yield env
    for k, v in saved.items():
        if v is None:
            os.environ.pop(k, None)
        else:
            os.environ[k] = v


class Poses:
    """An rclpy node of the test's own: every PoseStamped of every agent, and the markers."""

    def __init__(self, ids):
        from geometry_msgs.msg import PoseStamped
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import DurabilityPolicy, QoSProfile
        from visualization_msgs.msg import MarkerArray

        self.context = rclpy.Context()
        rclpy.init(context=self.context, signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)
        self.node = rclpy.create_node("formation_test_listener", context=self.context)
        self.got = {i: [] for i in ids}
        self.markers = []
        for i in ids:
            self.node.create_subscription(PoseStamped, rv.pose_topic(i), lambda m, i=i: self.got[i].append(m), 100)
        latched = QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self.node.create_subscription(MarkerArray, rv.OBSTACLES, self.markers.append, latched)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.thread = threading.Thread(target=self.executor.spin, daemon=True)
        self.thread.start()

    def close(self):
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)
        self.thread.join(5)


def _forge(run_dir, rid, sc, forged: list, stop: threading.Event):
    """The bridge's own credential, trying to act on the run at every state it is sent:
    commands for every agent, a stop request, a kill fault, a fault notice."""
    cred = access.read_credential(access.credential_path(run_dir, access.BRIDGE))
    endpoint = json.loads((run_dir / "run.json").read_text())["router"]
    # the user's second session slot (the bridge holds the first): any other zid is closed
    session = zenoh.open(access.authenticate(client_config(endpoint), cred, slot=1))
    kill = parse_fault({"kind": "kill", "at": 0.0, "agent": 1}, "fault")
    pubs = {k: session.declare_publisher(k) for k in
            [keys.command(rid, i) for i in sc.ids] + [keys.control_stop(rid), keys.control_fault(rid), keys.faults(rid)]}

    def on_state(sample):
        if stop.is_set():
            return
        msg = wire.decode(sample.payload.to_bytes(), wire.State, sc.run.dim, "world")
        for step in (msg.step, msg.step + 1):
            for i in sc.ids:
                pubs[keys.command(rid, i)].put(wire.encode(wire.Command(
                    keys.sender_name(i), 10**6 + step, step * sc.run.dt, step, np.full(sc.run.dim, 5.0))))
        pubs[keys.control_stop(rid)].put(wire.encode(wire.StopRequest("formation-stop", 0, 0.0, "forged")))
        pubs[keys.control_fault(rid)].put(wire.encode(wire.FaultRequest("formation-fault", 0, 0.0, kill)))
        pubs[keys.faults(rid)].put(wire.encode(wire.FaultNotice("world", 0, msg.t, msg.step, "start", msg.step, kill)))
        forged.append(msg.step)

    sub = session.declare_subscriber(keys.state(rid), on_state)
    return session, sub


WANT = 20  # poses per agent over ROS 2, and states the forger acted on, before the run is stopped


@pytest.fixture(scope="module")
def bridged(tmp_path_factory, ros_env):
    """Fig. 5's set-up in lockstep; once it steps, `formation bridge ros2` joins and a forger
    holding the bridge's credential acts on every state it gets. When the test's subscriber
    has WANT poses of every agent, the bridge is closed (SIGTERM), the run goes on for 100
    steps more, and `formation stop` ends it (however loaded the machine, the bridge joins a
    run under way)."""
    from formation_swarm.cli.running import stop as stop_run

    tmp = tmp_path_factory.mktemp("ros2")
    path = variant(SCENARIOS / "paper-fig5.toml", tmp / "fig5.toml", duration="30.0")
    sc = load(path)
    run_dir = tmp / "run"
    listener = Poses(sc.ids)
    lz = Launcher(["run", str(path), "--out", str(run_dir)], run_dir)
    bridge, forger, stop, forged = None, None, threading.Event(), []
    try:
        lz.wait_for(lambda: (run_dir / "run.json").exists()
                    and "world" in json.loads((run_dir / "run.json").read_text()).get("processes", {}),
                    60, "the world to start")
        rid = json.loads((run_dir / "run.json").read_text())["run_id"]
        bridge = subprocess.Popen([sys.executable, "-m", "formation_swarm", "bridge", "ros2", str(run_dir)], cwd=ROOT,
                                  stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        forger = _forge(run_dir, rid, sc, forged, stop)
        lz.wait_for(lambda: min(map(len, listener.got.values())) >= WANT and len(forged) >= WANT
                    or bridge.poll() is not None, 120, "poses over ROS 2")
        time.sleep(0.3)  # the last DDS samples on their way
        bridge.send_signal(signal.SIGTERM)  # closed by hand, mid-run: the run must not notice
        b_out, b_err = bridge.communicate(timeout=30)
        at_close = forged[-1] if forged else 0
        lz.wait_for(lambda: forged and forged[-1] > at_close + 100, 60, "the run to go on after the bridge closed")
        assert stop_run(run_dir) == 0
        out = lz.wait(60)
        stop.set()
        tr = read_trajectories(run_dir)
        yield sc, run_dir, out, listener, (bridge.returncode, b_out, b_err), forged, tr
    finally:
        stop.set()
        if forger is not None:
            forger[0].close()
        if bridge is not None and bridge.poll() is None:
            bridge.kill()
            bridge.wait()
        lz.cleanup()
        listener.close()


def test_the_bridge_republishes_the_recorded_poses_live(bridged):
    sc, run_dir, out, listener, (code, b_out, b_err), _, tr = bridged
    assert code == 0, b_err
    assert b_out.splitlines()[-1].startswith(f"bridge: stopped by signal {signal.SIGTERM.value}; "), b_out
    assert "/tf is not published: tf2_msgs does not import" in b_out or ", /tf" in b_out.splitlines()[0]
    dt_ns = dt_nanoseconds(sc.run.dt)
    last = len(tr.t) - 1
    for r, i in enumerate(sc.ids):
        got = listener.got[i]
        assert len(got) >= 10, f"agent {i}: {len(got)} poses over ROS 2"
        for m in got:
            assert m.header.frame_id == rv.WORLD_FRAME
            ns = m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec
            k, rest = divmod(ns, dt_ns)
            assert rest == 0 and 0 < k <= last
            p = m.pose.position
            assert (p.x, p.y, p.z) == (tr.s[k, r, 0], tr.s[k, r, 1], 0.0), f"agent {i} at step {k}"
            assert (m.pose.orientation.w, m.pose.orientation.x) == (1.0, 0.0)
    # It joined a run under way: the first pose it sent is not step 1's.
    steps = sorted((m.header.stamp.sec * 10**9 + m.header.stamp.nanosec) // dt_ns for m in listener.got[sc.ids[0]])
    assert steps[0] > 1 and steps == sorted(set(steps))
    assert listener.markers and len(listener.markers[-1].markers) == len(sc.all_obstacles)


def test_the_bridge_credential_cannot_act_on_the_run_and_the_run_equals_the_reference(bridged):
    sc, run_dir, out, _, _, forged, tr = bridged
    assert len(forged) >= WANT, "the forger got too few states to try anything"
    # The run went on after the bridge was closed (the forger still heard states), and the
    # comparison below covers those steps too: closing the bridge changed nothing.
    # Stopped by the test's `formation stop` only: the forged stop request never reached the launcher.
    said = out.stdout + out.stderr
    assert out.returncode == 130 and "stopping: formation stop" in said and "forged" not in said
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["status"] == "interrupted" and not summary["bad_messages"]
    assert not summary["faults"]["kills"] and not summary["faults"]["killed_by_fault"]
    ref = run_reference(sc, steps=len(tr.t) - 1)
    assert np.array_equal(tr.s, ref.s), "a bridge (and its forger) changed the run"
    rules = json.loads((run_dir / "access.json").read_text())
    mine = [r for r in rules["rules"] if r["id"].startswith(f"{access.BRIDGE} ")]
    assert mine and all(not (r["flows"] == ["ingress"] and set(r["messages"]) & {"put", "delete", "reply",
                                                                               "declare_queryable", "liveliness_token"})
                        for r in mine), mine


def test_export_mcap_reads_back_as_the_recording(bridged, tmp_path):
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    from formation_swarm.cli.main import main

    sc, run_dir, *_, tr = bridged
    out = tmp_path / "run.mcap"
    assert main(["export", str(run_dir), "--mcap", str(out)]) == 0
    law = metric = read_scalars(run_dir / "recording.rrd", ("metrics/min_distance",
                                                            *(f"agents/{i}/law/v" for i in sc.ids)))
    dt_ns = dt_nanoseconds(sc.run.dt)
    with open(out, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        channels = {c.topic: (summary.schemas[c.schema_id].name, summary.schemas[c.schema_id].encoding,
                              c.message_encoding) for c in summary.channels.values()}
        assert channels == {t: (name, "ros2msg", "cdr") for t, name in rv.topics(sc.ids, True).items()}
        poses = {i: [] for i in sc.ids}
        cmds = {i: [] for i in sc.ids}
        tfs, mins, markers = [], [], []
        for _schema, channel, message, m in reader.iter_decoded_messages():
            topic = channel.topic
            if topic == rv.TF:
                tfs.append(m)
            elif topic == rv.MIN_DISTANCE:
                mins.append((message.log_time, m.data))
            elif topic == rv.OBSTACLES:
                markers.append(m)
            else:
                for i in sc.ids:
                    if topic == rv.pose_topic(i):
                        poses[i].append(m)
                    elif topic == rv.cmd_vel_topic(i):
                        cmds[i].append(m)
    K = len(tr.t)
    for r, i in enumerate(sc.ids):
        assert len(poses[i]) == K
        got = np.array([[m.pose.position.x, m.pose.position.y] for m in poses[i]])
        assert np.array_equal(got, tr.s[:, r]), f"agent {i}'s poses differ from the recording"
        assert all(m.pose.position.z == 0.0 and m.header.frame_id == "world" for m in poses[i])
        stamps = [m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for m in poses[i]]
        assert stamps == [k * dt_ns for k in range(K)]
        steps, v = law[f"/agents/{i}/law/v"]
        assert np.array_equal(np.array([[m.twist.linear.x, m.twist.linear.y] for m in cmds[i]]), v)
        assert [m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for m in cmds[i]] == list(steps * dt_ns)
    assert len(tfs) == K
    for k in (0, K // 2, K - 1):
        assert [t.child_frame_id for t in tfs[k].transforms] == [f"agent_{i}" for i in sc.ids]
        assert all(t.header.frame_id == "world" for t in tfs[k].transforms)
        got = np.array([[t.transform.translation.x, t.transform.translation.y] for t in tfs[k].transforms])
        assert np.array_equal(got, tr.s[k])
    steps, values = metric["/metrics/min_distance"]
    assert [t for t, _ in mins] == list(steps * dt_ns) and np.array_equal([x for _, x in mins], values[:, 0])
    assert len(markers) == 1 and len(markers[0].markers) == len(sc.all_obstacles)
