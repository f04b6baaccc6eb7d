"""`formation export DIR --csv FILE` and `--mcap FILE`: a run's trajectories, read back from
its recording, as a CSV table or as ROS 2 messages in an MCAP file (docs/ros2.md)."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from formation_swarm.recording.read import read_trajectories
from formation_swarm.rundir.folder import SCENARIO_FILE, UserError


def export_csv(run_dir: Path, out: Path) -> int:
    """Write t,agent,x,y[,z] for every step and agent; returns the number of rows."""
    tr = read_trajectories(run_dir)
    m = tr.s.shape[2]
    with open(out, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["t", "agent", *"xyz"[:m]])
        for k, t in enumerate(tr.t):
            for r, i in enumerate(tr.ids):
                # repr() of a float64 round-trips exactly
                w.writerow([repr(float(t)), i, *(repr(float(x)) for x in tr.s[k, r])])
    return len(tr.t) * len(tr.ids)


ROS_STORE = "ros2_kilted"  # rosbags' message definitions: those of the rclpy wheels of the `ros2` extra


def export_mcap(run_dir: Path, out: Path) -> dict[str, int]:
    """Write the run as an MCAP file of ROS 2 messages (CDR, schemas in `ros2msg`), stamped in
    simulated time: the topics of `recording.rosview` (docs/ros2.md). Returns messages per
    topic. Needs the `ros2` extra (rosbags, mcap), not rclpy."""
    try:
        from mcap.writer import CompressionType, Writer
        from rosbags.typesys import Stores, get_typestore
    except ImportError as exc:
        raise UserError(f"--mcap needs the ros2 extra: pip install -e '.[ros2]' ({exc})") from None
    from formation_swarm.recording import dt_nanoseconds, rosview as rv
    from formation_swarm.recording.read import read_run_series
    from formation_swarm.scenario import load

    run_dir = Path(run_dir)
    sc = load(run_dir / SCENARIO_FILE)
    tr, series = read_run_series(run_dir, ("metrics/min_distance", "metrics/formation_error",
                                           *(f"agents/{i}/law/v" for i in sc.ids)))
    dt_ns = dt_nanoseconds(sc.run.dt)
    steps = np.rint(tr.t / sc.run.dt).astype(np.int64)
    ts = get_typestore(Stores(ROS_STORE))
    T = ts.types
    Time, Header = T["builtin_interfaces/msg/Time"], T["std_msgs/msg/Header"]
    Point, Quaternion, Vector3 = T["geometry_msgs/msg/Point"], T["geometry_msgs/msg/Quaternion"], T["geometry_msgs/msg/Vector3"]
    identity = Quaternion(x=0.0, y=0.0, z=0.0, w=1.0)

    def header(ns: int, frame: str = rv.WORLD_FRAME):
        sec, nanosec = rv.stamp(ns)
        return Header(stamp=Time(sec=sec, nanosec=nanosec), frame_id=frame)

    topics = rv.topics(tr.ids, bool(sc.all_obstacles))
    counts = dict.fromkeys(topics, 0)
    with open(out, "wb") as f:
        w = Writer(f, compression=CompressionType.ZSTD)
        w.start(profile="ros2", library="formation-swarm")
        schema = {name: w.register_schema(name, "ros2msg", ts.generate_msgdef(name, ros_version=2)[0].encode())
                  for name in sorted(set(topics.values()))}
        channel = {topic: w.register_channel(topic, "cdr", schema[name]) for topic, name in topics.items()}

        def put(topic: str, ns: int, msg) -> None:
            counts[topic] += 1
            w.add_message(channel[topic], log_time=ns, publish_time=ns, sequence=counts[topic],
                          data=ts.serialize_cdr(msg, topics[topic]).tobytes())

        # Everything in time order, step by step; the markers first at their steps.
        marker_at = set(rv.marker_times(sc, int(steps[-1]), sc.run.dt))
        law = {i: dict(zip(*(a.tolist() for a in series.get(f"/agents/{i}/law/v", ((), ())))))
               for i in tr.ids}
        metric = {name: dict(zip(*(a.tolist() for a in series.get(f"/metrics/{name}", ((), ())))))
                  for name in ("min_distance", "formation_error")}
        for row, k in enumerate(steps.tolist()):
            ns = k * dt_ns
            if k in marker_at:
                put(rv.OBSTACLES, ns, _marker_array(T, header(ns), rv.markers(sc, k * sc.run.dt)))
            transforms = []
            for r, i in enumerate(tr.ids):
                x, y, z = rv.xyz(tr.s[row, r])
                put(rv.pose_topic(i), ns, T["geometry_msgs/msg/PoseStamped"](
                    header=header(ns), pose=T["geometry_msgs/msg/Pose"](position=Point(x=x, y=y, z=z), orientation=identity)))
                transforms.append(T["geometry_msgs/msg/TransformStamped"](
                    header=header(ns), child_frame_id=rv.agent_frame(i),
                    transform=T["geometry_msgs/msg/Transform"](translation=Vector3(x=x, y=y, z=z), rotation=identity)))
                v = law[i].get(k)
                if v is not None:  # the command agent i sent at step k (none at the last step)
                    vx, vy, vz = rv.xyz(v)
                    zero = Vector3(x=0.0, y=0.0, z=0.0)
                    put(rv.cmd_vel_topic(i), ns, T["geometry_msgs/msg/TwistStamped"](
                        header=header(ns), twist=T["geometry_msgs/msg/Twist"](linear=Vector3(x=vx, y=vy, z=vz), angular=zero)))
            put(rv.TF, ns, T["tf2_msgs/msg/TFMessage"](transforms=transforms))
            for name, topic in (("min_distance", rv.MIN_DISTANCE), ("formation_error", rv.FORMATION_ERROR)):
                value = metric[name].get(k)
                if value is not None:
                    put(topic, ns, T["std_msgs/msg/Float64"](data=float(value[0])))
        w.finish()
    return counts


def _marker_array(T, header, shapes):
    Point, Vector3, Color = T["geometry_msgs/msg/Point"], T["geometry_msgs/msg/Vector3"], T["std_msgs/msg/ColorRGBA"]
    Pose, Quaternion, Marker = T["geometry_msgs/msg/Pose"], T["geometry_msgs/msg/Quaternion"], T["visualization_msgs/msg/Marker"]
    forever = T["builtin_interfaces/msg/Duration"](sec=0, nanosec=0)
    out = []
    for m in shapes:
        x, y, z = m.position
        sx, sy, sz = m.scale
        r, g, b, a = m.color
        out.append(Marker(
            header=header, ns=m.ns, id=m.id, type=m.type, action=Marker.ADD,
            pose=Pose(position=Point(x=x, y=y, z=z), orientation=Quaternion(x=0.0, y=0.0, z=0.0, w=1.0)),
            scale=Vector3(x=sx, y=sy, z=sz), color=Color(r=r, g=g, b=b, a=a), lifetime=forever, frame_locked=False,
            points=[Point(x=px, y=py, z=pz) for px, py, pz in m.points], colors=[],
            texture_resource="", texture=T["sensor_msgs/msg/CompressedImage"](
                header=header, format="", data=np.zeros(0, dtype=np.uint8)),
            uv_coordinates=[], text="", mesh_resource="",
            mesh_file=T["visualization_msgs/msg/MeshFile"](filename="", data=np.zeros(0, dtype=np.uint8)),
            mesh_use_embedded_materials=False))
    return T["visualization_msgs/msg/MarkerArray"](markers=out)
