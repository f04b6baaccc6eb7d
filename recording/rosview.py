"""A run as ROS 2 sees it: topic names, frames, stamps and markers, as plain numbers.

The MCAP export (`formation export --mcap`, rosbags) and the live bridge (`formation
bridge ros2`, rclpy) build their messages from these, so a bag and a live view carry the
same topics and values. No ROS library is imported here. Conventions of REP 103/105: SI
units, one fixed frame `world`, a 2D run in the plane z = 0; an agent is a point, so its
orientation is the identity.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

WORLD_FRAME = "world"
TF = "/tf"
OBSTACLES = "/formation/obstacles"
MIN_DISTANCE = "/formation/metrics/min_distance"
FORMATION_ERROR = "/formation/metrics/formation_error"
MARKER_PERIOD = 0.1  # s of simulated time between marker arrays when an obstacle moves

POSE = "geometry_msgs/msg/PoseStamped"
TWIST = "geometry_msgs/msg/TwistStamped"
TF_MESSAGE = "tf2_msgs/msg/TFMessage"
MARKER_ARRAY = "visualization_msgs/msg/MarkerArray"
FLOAT64 = "std_msgs/msg/Float64"

# Marker.type values (visualization_msgs/msg/Marker)
SPHERE, CYLINDER, LINE_STRIP = 2, 3, 4
LINE_WIDTH = 0.03  # m, for polygon outlines
CIRCLE_HEIGHT = 0.05  # m: a 2D circle drawn as a flat cylinder
GREY, ORANGE, WALL = (0.47, 0.47, 0.47, 1.0), (0.78, 0.55, 0.16, 1.0), (0.3, 0.3, 0.3, 1.0)


def agent_frame(agent: int) -> str:
    return f"agent_{int(agent)}"


def pose_topic(agent: int) -> str:
    return f"/formation/agent_{int(agent)}/pose"


def cmd_vel_topic(agent: int) -> str:
    return f"/formation/agent_{int(agent)}/cmd_vel"


def topics(ids, obstacles: bool) -> dict[str, str]:
    """topic -> message type, of everything a run publishes (the markers only if it has
    obstacles or passages: a bag then holds no empty channel)."""
    out = {}
    for i in ids:
        out[pose_topic(i)] = POSE
        out[cmd_vel_topic(i)] = TWIST
    out |= {TF: TF_MESSAGE, **({OBSTACLES: MARKER_ARRAY} if obstacles else {}),
            MIN_DISTANCE: FLOAT64, FORMATION_ERROR: FLOAT64}
    return out


def stamp(ns: int) -> tuple[int, int]:
    """builtin_interfaces/Time (sec, nanosec) of a simulated time in integer nanoseconds."""
    sec, nanosec = divmod(int(ns), 1_000_000_000)
    return sec, nanosec


def xyz(p) -> tuple[float, float, float]:
    """A position (or velocity) of dimension 2 or 3 as ROS's x, y, z: z = 0 in 2D."""
    return float(p[0]), float(p[1]), float(p[2]) if len(p) > 2 else 0.0


@dataclass(frozen=True)
class MarkerShape:
    """One visualization_msgs/Marker, without its header: namespace, id, type, where, how big."""

    ns: str
    id: int
    type: int
    position: tuple[float, float, float]
    scale: tuple[float, float, float]
    color: tuple[float, float, float, float]
    points: tuple[tuple[float, float, float], ...] = ()


def markers(scenario, t: float) -> list[MarkerShape]:
    """The scenario's obstacles (namespace `obstacle`) and its passages' walls (`passage`)
    at simulated time t, in the `world` frame."""
    out = []
    n_own = len(scenario.obstacles)
    for k, ob in enumerate(scenario.all_obstacles):
        ns, key = ("obstacle", k) if k < n_own else ("passage", k - n_own)
        centre, vertices = ob.at(t)
        colour = WALL if ns == "passage" else GREY if ob.convex else ORANGE
        if ob.shape == "polygon":
            ring = tuple(xyz(v) for v in np.vstack([vertices, vertices[:1]]))
            out.append(MarkerShape(ns, key, LINE_STRIP, (0.0, 0.0, 0.0), (LINE_WIDTH, 0.0, 0.0), colour, ring))
        elif len(centre) == 2:
            d = 2.0 * ob.radius
            out.append(MarkerShape(ns, key, CYLINDER, xyz(centre), (d, d, CIRCLE_HEIGHT), colour))
        else:
            d = 2.0 * ob.radius
            out.append(MarkerShape(ns, key, SPHERE, xyz(centre), (d, d, d), colour))
    return out


def marker_times(scenario, steps: int, dt: float) -> list[int]:
    """The steps at which the markers are sent: step 0 and, if an obstacle moves, every
    MARKER_PERIOD of simulated time."""
    if not any(ob.moving for ob in scenario.all_obstacles):
        return [0] if scenario.all_obstacles else []
    every = max(1, int(round(MARKER_PERIOD / dt)))
    return list(range(0, steps + 1, every))
