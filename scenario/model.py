"""Scenario files: TOML in, frozen dataclasses out, validated once.

Every check raises `ScenarioError` naming the file, the field and the reason, before any
process starts. Positions are rows of `(n, m)` arrays ordered by agent id (`Scenario.ids`).
"""

from __future__ import annotations

import math
import re
from collections import deque
from collections.abc import Mapping
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from formation_swarm.core import geometry, trajectory
from formation_swarm.core.agreement import (
    AUTO_ROTATION,
    EXTENTS,
    Pairs,
    Rule,
    passage_pairs,
    retry_steps,
    sigma_limit,
)
from formation_swarm.core.assumptions import without_leader_path
from formation_swarm.core.controller import AgentParams, LeaderPath
from formation_swarm.core.stiffness import Stiffness, repulsion_stiffness
from formation_swarm.core.trajectory import leader_speed_bound, leader_speed_norm_bound
from formation_swarm.scenario import registry as laws
from formation_swarm.scenario.faults import Fault, check_fault
from formation_swarm.scenario.fields import as_choice, fail

# --- the dataclasses -------------------------------------------------------------------


@dataclass(frozen=True)
class RunSettings:
    name: str
    dim: int
    dt: float
    duration: float
    seed: int = 0

    def __post_init__(self) -> None:
        if not self.name or not all(c.isalnum() or c in "-_." for c in self.name):
            fail("scenario.name", f"use letters, digits, '-', '_' or '.', got {self.name!r}")
        if self.dim not in (2, 3):
            fail("scenario.dim", f"must be 2 or 3, got {self.dim}")
        if not self.dt > 0:
            fail("scenario.dt", f"must be positive, got {self.dt}")
        if not self.duration > 0:
            fail("scenario.duration", f"must be positive, got {self.duration}")
        if self.duration < self.dt:
            fail("scenario.duration", f"shorter than one step (dt = {self.dt})")

    @property
    def steps(self) -> int:
        """Number of Euler steps K; positions exist at t_k = k dt for k = 0..K."""
        return int(round(self.duration / self.dt))


@dataclass(frozen=True)
class Control:
    law: str  # an installed law's entry-point name (scenario/registry.py)
    alpha: float | None = None  # eq. (6)-(8)'s gains: the built-ins need them, a plugin law does not
    beta: float | None = None
    d: float = 0.5  # the range of the proximity sensing, the repulsion distance of eq. (7)-(8), m
    eps: float = 0.05  # ε of eq. (11) and Assumption 2, m
    eps1: float = 0.02  # ε_1 < ε of u^o (Sec. 3.3), m
    lookahead: float = 1.0  # the d of eq. (11): how far ahead a nonconvex obstacle counts, m
    max_speed: float | None = None  # m/s, each agent's actuator limit (2-norm), applied by the world; None: none
    collision_distance: float = 0.03  # m: two agents closer than this are a collision in the summary
    params: Mapping = field(default_factory=dict)  # [control.params], read-only after __post_init__

    def __post_init__(self) -> None:
        law = laws.get(self.law)  # ScenarioError naming control.law
        object.__setattr__(self, "params", laws.freeze_params(self.params))
        for name in law.control_fields:
            if getattr(self, name) is None:
                fail(f"control.{name}", f"law {self.law} needs it")
        for name in ("alpha", "beta", "d", "eps", "eps1", "lookahead", "collision_distance"):
            value = getattr(self, name)
            if value is not None and not value > 0:
                fail(f"control.{name}", f"must be positive, got {value}")
        if self.max_speed is not None and not self.max_speed > 0:
            fail("control.max_speed", f"must be positive, got {self.max_speed}")
        if not self.eps1 < self.eps:
            fail("control.eps1", f"Sec. 3.3 needs eps1 < eps, got {self.eps1} >= {self.eps}")

    @property
    def resolved(self) -> laws.Law:
        return laws.get(self.law)

    @property
    def law_params(self) -> Mapping:
        """The law's c.params: a built-in's [control] fields, then [control.params]."""
        own = {name: getattr(self, name) for name in self.resolved.control_fields}
        return laws.law_view(own | dict(self.params))


@dataclass(frozen=True)
class Leader:
    id: int
    trajectory: str
    velocity: tuple[float, ...] = ()
    amplitude: tuple[float, ...] = ()
    omega: float = 0.0
    waypoints: tuple[tuple[float, ...], ...] = ()
    speed: float = 0.0

    def __post_init__(self) -> None:
        as_choice(self.trajectory, "leader.trajectory", ("sine", "waypoints"))
        if self.trajectory == "waypoints":
            if len(self.waypoints) < 1:
                fail("leader.waypoints", "needs at least one waypoint")
            if not self.speed > 0:
                fail("leader.speed", f"must be positive, got {self.speed}")


@dataclass(frozen=True)
class AgentSpec:
    id: int
    start: tuple[float, ...]
    offset: tuple[float, ...]

    def __post_init__(self) -> None:
        if self.id < 1:
            fail(f"agent[id={self.id}].id", "ids are positive integers")


@dataclass(frozen=True)
class Obstacle:
    """A circle (2D), sphere (3D) or counter-clockwise polygon (2D). A nonconvex obstacle
    is handled through its enclosing circle (Sec. 3.3-3.4); `velocity` makes it move."""

    shape: str
    convex: bool
    velocity: tuple[float, ...]
    center: tuple[float, ...] = ()
    radius: float = 0.0
    vertices: tuple[tuple[float, ...], ...] = ()

    @property
    def moving(self) -> bool:
        """µ_j of Sec. 3.4."""
        return any(v != 0.0 for v in self.velocity)

    @property
    def enclosing(self) -> tuple[np.ndarray, float]:
        """The circle (c_oj, r_oj) the agents see of a nonconvex obstacle, at t = 0."""
        if self.shape == "polygon":
            return geometry.enclosing_circle(np.array(self.vertices))
        return np.array(self.center), self.radius

    def at(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """(center, vertices) at time t: the obstacle moves with constant velocity."""
        shift = np.array(self.velocity) * t
        center = (np.array(self.center) if self.center else np.zeros(len(self.velocity))) + shift
        vertices = np.array(self.vertices).reshape(-1, len(self.velocity)) + shift
        return center, vertices


@dataclass(frozen=True)
class Passage:
    """A straight corridor between two walls (Sec. 3.2): `center` on its axis, mid-way;
    `axis` the direction of travel; `width` the free width; `rotation` the θ the operator
    prescribes inside (radians, eq. 10, |θ| <= π), or "auto": each agent chooses the θ that
    needs the least contraction from the axis it senses (`core.agreement.auto_rotation`)."""

    center: tuple[float, ...]
    axis: tuple[float, ...]
    length: float
    width: float
    thickness: float = 0.2
    rotation: float | str = 0.0

    @property
    def row_rotation(self) -> float:
        """The rotation as a sensed passage's row carries it (`AUTO_ROTATION` for "auto")."""
        return AUTO_ROTATION if self.rotation == "auto" else float(self.rotation)

    @property
    def walls(self) -> list[np.ndarray]:
        return geometry.passage_walls(np.array(self.center), np.array(self.axis), self.length, self.width, self.thickness)


@dataclass(frozen=True)
class AgreementSettings:
    """`[agreement]`: how Algorithm 1 measures a passage and whom it trusts.

    extent: "circle" (the paper's: the circle about the leader through the offsets, Sec.
    3.2) or "across" (the extent of the rotated offsets across the passage's axis, which a
    rotation can make smaller; "auto" passages always use it). tolerate: F, the lying
    communication neighbours each agent tolerates (a trimmed max, docs/obstacles-and-agreement.md);
    0 is the paper's Algorithm 1."""

    extent: str = "circle"
    tolerate: int = 0

    def __post_init__(self) -> None:
        as_choice(self.extent, "agreement.extent", EXTENTS)
        if isinstance(self.tolerate, bool) or not isinstance(self.tolerate, int) or self.tolerate < 0:
            fail("agreement.tolerate", f"must be a whole number >= 0, got {self.tolerate!r}")


@dataclass(frozen=True)
class SensingNoise:
    """`[sensing] noise`: the standard deviation of a Gaussian error on each quantity an
    agent senses, drawn by the world (and the reference) from a generator seeded by
    (scenario seed, agent, step) (`core.noise`). All zero, the default: sensing is exact."""

    position: float = 0.0  # m, relative positions of sensed neighbours and of agents in proximity
    obstacle: float = 0.0  # m, closest points of convex obstacles, centres of nonconvex obstacles' circles
    passage: float = 0.0  # m for a passage's centre and width; rad for its axis

    def __post_init__(self) -> None:
        for name in ("position", "obstacle", "passage"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                fail(f"sensing.noise.{name}", f"expected a standard deviation (a number), got {value!r}")
            if not (math.isfinite(value) and value >= 0):
                fail(f"sensing.noise.{name}", f"must be finite and >= 0, got {value!r}")
            object.__setattr__(self, name, float(value))


WORLD_KINDS = ("sim", "ros2")  # the simulated world (default), or robots over ROS 2 (world/ros2.py)
_ROS_NAME = re.compile(r"/?[A-Za-z_][A-Za-z0-9_]*(/[A-Za-z_][A-Za-z0-9_]*)*")  # a ROS 2 topic name


@dataclass(frozen=True)
class WorldSettings:
    """`[world]`: what plays the world. `sim` simulates eq. (1); `ros2` reads each agent's
    position from its robot's pose topic (geometry_msgs/msg/PoseStamped) and sends its
    command to the robot's cmd topic (geometry_msgs/msg/Twist). `{id}` in a topic is the
    agent's id; `pose_topics` overrides the pose topic of single agents (e.g. a motion
    capture's names). A robot whose pose has not arrived for `pose_timeout` s gets a zero
    Twist and stops, as its agent does, until its poses come back."""

    kind: str = "sim"
    pose_topic: str = "/agent_{id}/pose"
    cmd_topic: str = "/agent_{id}/cmd_vel"
    pose_timeout: float = 0.25  # s
    pose_topics: tuple[tuple[int, str], ...] = ()  # (agent id, topic), the per-agent overrides

    def __post_init__(self) -> None:
        as_choice(self.kind, "world.kind", WORLD_KINDS)
        if not self.pose_timeout > 0:
            fail("world.pose_timeout", f"must be positive, got {self.pose_timeout}")
        for name in ("pose_topic", "cmd_topic"):
            template = getattr(self, name)
            if "{id}" not in template:
                fail(f"world.{name}", f"must hold {{id}}, one topic per agent, got {template!r}")
            _check_topic(template.replace("{id}", "1"), f"world.{name}", template)
        for i, topic in self.pose_topics:
            _check_topic(topic, f"world.pose_topics.{i}", topic)

    def check_agents(self, ids: set[int]) -> None:
        """The per-agent overrides name agents of the scenario, and no two robots share a topic."""
        for i, _ in self.pose_topics:
            if i not in ids:
                fail(f"world.pose_topics.{i}", f"no [[agent]] has id {i}")
        for name, of in (("pose_topic", self.pose_topic_of), ("cmd_topic", self.cmd_topic_of)):
            seen: dict[str, int] = {}
            for i in sorted(ids):
                if of(i) in seen:
                    fail(f"world.{name}", f"agents {seen[of(i)]} and {i} share the topic {of(i)!r}")
                seen[of(i)] = i

    def pose_topic_of(self, agent_id: int) -> str:
        return dict(self.pose_topics).get(agent_id, self.pose_topic.replace("{id}", str(agent_id)))

    def cmd_topic_of(self, agent_id: int) -> str:
        return self.cmd_topic.replace("{id}", str(agent_id))


def _check_topic(topic: str, where: str, given: str) -> None:
    if not _ROS_NAME.fullmatch(topic):
        fail(where, f"not a ROS 2 topic name (letters, digits, '_' and '/', no token starting with a digit), "
                    f"got {given!r}")


@dataclass(frozen=True)
class Graph:
    sensing: tuple[tuple[int, int], ...]
    communication: tuple[tuple[int, int], ...]


@dataclass(frozen=True)
class Scenario:
    run: RunSettings
    control: Control
    leader: Leader
    agents: tuple[AgentSpec, ...]
    graph: Graph
    obstacles: tuple[Obstacle, ...] = ()
    passages: tuple[Passage, ...] = ()
    sensing_range: float = 1.5
    sensing_noise: SensingNoise = SensingNoise()
    faults: tuple[Fault, ...] = ()
    world: WorldSettings = WorldSettings()
    agreement: AgreementSettings = AgreementSettings()
    source: str = field(default="<memory>", compare=False)

    def __post_init__(self) -> None:
        dim = self.run.dim
        ids = [a.id for a in self.agents]
        if len(self.agents) < 2:
            fail("agent", f"needs the leader and at least one follower, got {len(ids)} agent(s)")
        seen: set[int] = set()
        for a in self.agents:
            if a.id in seen:
                fail(f"agent[id={a.id}].id", "duplicate id")
            seen.add(a.id)
            for name in ("start", "offset"):
                if len(getattr(a, name)) != dim:
                    fail(f"agent[id={a.id}].{name}", f"expected {dim} numbers (dim = {dim})")
        if self.leader.id not in seen:
            fail("leader.id", f"no [[agent]] has id {self.leader.id}")
        if any(x != 0.0 for x in self.agent(self.leader.id).offset):
            # The offsets are the desired positions relative to the leader (x*_i = x_1 + δ_i):
            # the enclosing diameter D (Sec. 3.2) and the rotation of eq. (10) are taken
            # about the origin of the offsets, which must therefore be the leader.
            fail(f"agent[id={self.leader.id}].offset",
                 f"the leader's offset must be zero (offsets are relative to the leader; eq. 9-10 "
                 f"scale and rotate them about it), got {list(self.agent(self.leader.id).offset)}")
        lead = self.leader
        if lead.trajectory == "sine":
            for name in ("velocity", "amplitude"):
                if len(getattr(lead, name)) != dim:
                    fail(f"leader.{name}", f"expected {dim} numbers (dim = {dim})")
        else:
            for k, w in enumerate(lead.waypoints):
                if len(w) != dim:
                    fail(f"leader.waypoints[{k}]", f"expected {dim} numbers (dim = {dim})")
        for layer in ("sensing", "communication"):
            for k, (i, j) in enumerate(getattr(self.graph, layer)):
                where = f"graph.{layer}[{k}]"
                for x in (i, j):
                    if x not in seen:
                        fail(where, f"edge [{i}, {j}] names unknown agent {x}")
                if i == j:
                    fail(where, f"edge [{i}, {j}] is a self-loop")
        self._check_assumption_1()
        self._check_communication_connected()
        self._check_obstacles()
        for k, f in enumerate(self.faults):
            check_fault(f, f"fault[{k}]", seen)
        law = self.control.resolved
        laws.check_params(law, self.control.law_params, dim)
        self.world.check_agents(seen)
        bound = leader_speed_bound(self.leader, self.agent(self.leader.id).start)
        beta = self.control.beta
        if law.builtin:
            assert beta is not None  # a built-in's [control] field: Control checks it is given
            if not bound < beta:
                fail(
                    "control.beta",
                    f"Theorem 1 needs |f(t)| < beta in every coordinate: the leader's "
                    f"trajectory reaches {bound:.6g} >= beta = {beta:g}",
                )
        limit = self.control.max_speed
        if limit is not None:
            top = leader_speed_norm_bound(self.leader, self.agent(self.leader.id).start)
            if not top < limit:
                fail("control.max_speed", f"the leader must stay below it: its trajectory reaches a speed of "
                                          f"{top:.6g} m/s >= max_speed = {limit:g}")

    def _check_assumption_1(self) -> None:
        # Assumption 1: every follower has a directed sensing path to the leader.
        cut = without_leader_path(self.ids, self.leader.id, self.graph.sensing)
        if cut:
            fail(
                "graph.sensing",
                f"Assumption 1 violated: agent(s) {list(cut)} have no directed sensing path "
                f"to the leader {self.leader.id}",
            )

    def _check_obstacles(self) -> None:
        dim = self.run.dim
        if self.passages and dim != 2:
            fail("passage", "passages are 2D only")
        for k, ps in enumerate(self.passages):
            if not ps.width > 2 * self.control.d:
                fail(f"passage[{k}].width", f"must exceed 2 d = {2 * self.control.d:g}, or no scaling fits "
                                             f"the formation between the walls' repulsion (eq. 8), got {ps.width:g}")
            if ps.rotation != "auto" and (isinstance(ps.rotation, str) or not abs(ps.rotation) <= np.pi):
                fail(f"passage[{k}].rotation", f"a number of radians in -pi..pi, or \"auto\", got {ps.rotation!r}")
        for k, ob in enumerate(self.all_obstacles):
            where = f"obstacle[{k}]" if k < len(self.obstacles) else f"passage[{(k - len(self.obstacles)) // 2}]"
            center, vertices = ob.at(0.0)
            for a in self.agents:
                gap = geometry.signed_distance(np.array(a.start), ob.shape, center, ob.radius, vertices)
                if gap <= 0:
                    fail(where, f"overlaps the start of agent {a.id} ({a.start})")
        self._check_assumption_2()
        self._check_assumption_3_circles()

    def _check_assumption_3_circles(self) -> None:
        """Assumption 3, second part: a convex obstacle near a nonconvex one is inside its
        enclosing circle (c_oj, r_oj). While Ω_i = 1 an agent follows eq. (12), which has
        no repulsion, on a course r_oj + ε_1 from c_oj: a stationary convex obstacle that
        reaches within r_oj + ε of c_oj without lying inside the circle is in its way."""
        eps = self.control.eps
        for j, non in enumerate(self.obstacles):
            if non.convex or non.moving:
                continue
            c, r = non.enclosing
            for k, ob in enumerate(self.all_obstacles):
                if not ob.convex or ob.moving:
                    continue
                if ob.shape == "polygon":
                    vertices = np.array(ob.vertices)
                    near = max(0.0, geometry.signed_distance(c, "polygon", None, 0.0, vertices))
                    far = float(np.sqrt(((vertices - c) ** 2).sum(axis=1)).max())
                else:
                    gap = float(np.linalg.norm(np.array(ob.center) - c))
                    near, far = max(0.0, gap - ob.radius), gap + ob.radius
                if near <= r + eps and far > r:
                    where = f"obstacle[{k}]" if k < len(self.obstacles) else \
                        f"passage[{(k - len(self.obstacles)) // 2}]"
                    fail(where, f"Assumption 3 violated: this convex obstacle comes within r + eps = "
                                f"{r + eps:.3g} m of the centre of nonconvex obstacle[{j}] but is not inside "
                                f"its enclosing circle (radius {r:.3g} m), where an evading agent (eq. 12, "
                                f"no repulsion) passes")

    def _check_assumption_2(self) -> None:
        """Assumption 2: the leader's path keeps more than ε from every stationary obstacle
        (its enclosing circle if nonconvex) and every passage wall. Waypoint legs are
        checked exactly (2D; in 3D against spheres); a sine leader's path
        s_1(0) + v t + a sin(ω t) is sampled at most ε/4 apart over the run. Moving
        obstacles are not checked (`unchecked`)."""
        eps = self.control.eps
        for k, ob in enumerate(self.all_obstacles):
            if ob.moving or (ob.shape == "polygon" and self.run.dim != 2):
                continue
            where = f"obstacle[{k}]" if k < len(self.obstacles) else f"passage[{(k - len(self.obstacles)) // 2}]"
            gap, what = self._leader_gap(ob)
            if gap <= eps:
                how = "crosses it" if gap <= 0 else f"passes {gap:.3g} m from it"
                fail(where, f"Assumption 2 violated: the leader's {what} {how}, not more than eps = {eps:g} away")

    def _leader_gap(self, ob: Obstacle) -> tuple[float, str]:
        """The smallest distance of the leader's planned path to `ob` (its enclosing circle
        if nonconvex), and which part of the path comes that close."""
        start = np.array(self.agent(self.leader.id).start, float)
        L = self.leader
        if ob.convex and ob.shape == "polygon":
            vertices = np.array(ob.vertices)
            gap = lambda p: geometry.signed_distance(p, "polygon", None, 0.0, vertices)  # noqa: E731
            segment = lambda a, b: geometry.segment_polygon_distance(a, b, vertices)  # noqa: E731
        else:
            c, r = (np.array(ob.center), ob.radius) if ob.convex else ob.enclosing
            gap = lambda p: float(np.linalg.norm(p - c)) - r  # noqa: E731
            segment = lambda a, b: gap(geometry.closest_point_segment(c, a, b))  # noqa: E731
        if L.trajectory == "waypoints":
            points = np.vstack([start, np.array(L.waypoints, float)])
            gaps = [segment(a, b) for a, b in zip(points[:-1], points[1:])]
            leg = int(np.argmin(gaps))
            return float(gaps[leg]), f"leg {leg}"
        v, a = np.array(L.velocity, float), np.array(L.amplitude, float)
        speed = float(np.linalg.norm(np.abs(v) + np.abs(a * L.omega)))
        h = self.control.eps / 4 / speed if speed > 0 else self.run.duration
        t = np.append(np.arange(0.0, self.run.duration, h), self.run.duration)
        path = start + np.outer(t, v) + np.outer(np.sin(L.omega * t), a)
        gaps = [gap(p) for p in path]
        at = int(np.argmin(gaps))
        return float(gaps[at]), f"sine path at t = {t[at]:.3g} s"

    @property
    def unchecked(self) -> list[str]:
        """The paper's assumptions this scenario's validation does not cover (what
        `formation check` prints), given what the scenario holds."""
        out = []
        if any(ob.moving for ob in self.obstacles):
            out.append("Assumption 2 against moving obstacles (only stationary ones are checked)")
        if self.run.dim == 3 and any(ob.shape == "polygon" for ob in self.all_obstacles):
            out.append("Assumption 2 against polygons in 3D")
        if any(not ob.convex for ob in self.obstacles) and any(ob.moving for ob in self.obstacles):
            out.append("Assumption 3, second part, for moving obstacles (checked for stationary ones: "
                       "convex obstacles near a nonconvex one must lie inside its enclosing circle)")
        return out

    @property
    def thinly_connected(self) -> list[int]:
        """With `[agreement] tolerate` = F >= 1: the agents with fewer than F + 1
        communication neighbours. The trimmed max never takes a value from their neighbours
        alone, so they hold a passage's pair only once they sense it themselves."""
        f = self.agreement.tolerate
        return [i for i in self.ids if f and len(self.comm_neighbours(i)) < f + 1]

    @property
    def checked_while_running(self) -> list[str]:
        """The assumptions the world checks while the run goes (a warning event, counted in
        summary.json), given what the scenario holds."""
        out = []
        if self.faults or any(not ob.convex for ob in self.obstacles):
            out.append("Assumption 1 under sensing faults and evasions (an agent that lost a neighbour's "
                       "offset after a restart is not counted)")
        if any(not ob.convex for ob in self.obstacles):
            out.append("Assumption 3, first part: no evading agent whose neighbours all evade")
        return out

    @cached_property  # the scenario is frozen; the world asks every step
    def all_obstacles(self) -> tuple[Obstacle, ...]:
        """The scenario's obstacles, then two convex walls per passage."""
        walls = tuple(
            Obstacle(shape="polygon", convex=True, velocity=(0.0, 0.0), vertices=tuple(map(tuple, w.tolist())))
            for p in self.passages for w in p.walls
        )
        return self.obstacles + walls

    def _check_communication_connected(self) -> None:
        if self.communication_diameter < 0:
            fail("graph.communication", "the communication graph is not connected")

    # --- derived values: computed once (the scenario is frozen) --------------------------

    @cached_property
    def ids(self) -> tuple[int, ...]:
        return tuple(sorted(a.id for a in self.agents))

    @property
    def n(self) -> int:
        return len(self.agents)

    def index(self, agent_id: int) -> int:
        return self._index[agent_id]

    @cached_property
    def _index(self) -> dict[int, int]:
        return {i: r for r, i in enumerate(self.ids)}

    def agent(self, agent_id: int) -> AgentSpec:
        return next(a for a in self.agents if a.id == agent_id)

    @property
    def start(self) -> np.ndarray:
        """s(0), shape (n, m), rows ordered by id."""
        return np.array([self.agent(i).start for i in self.ids], dtype=float)

    @property
    def delta(self) -> np.ndarray:
        """Offsets δ, shape (n, m), rows ordered by id."""
        return np.array([self.agent(i).offset for i in self.ids], dtype=float)

    @cached_property
    def _graphs(self) -> dict[str, dict[int, tuple[int, ...]]]:
        out: dict[str, dict[int, set[int]]] = {name: {i: set() for i in self.ids} for name in ("out", "in", "comm")}
        for i, j in self.graph.sensing:
            if i in out["out"] and j in out["in"]:
                out["out"][i].add(j)
                out["in"][j].add(i)
        for i, j in self.graph.communication:
            if i in out["comm"] and j in out["comm"]:
                out["comm"][i].add(j)
                out["comm"][j].add(i)
        return {name: {i: tuple(sorted(s)) for i, s in g.items()} for name, g in out.items()}

    def out_neighbours(self, agent_id: int) -> tuple[int, ...]:
        """N_i: the agents that agent `agent_id` senses, sorted by id."""
        return self._graphs["out"][agent_id]

    def in_neighbours(self, agent_id: int) -> tuple[int, ...]:
        """The agents that sense `agent_id`, sorted by id."""
        return self._graphs["in"][agent_id]

    def comm_neighbours(self, agent_id: int) -> tuple[int, ...]:
        return self._graphs["comm"][agent_id]

    @cached_property
    def neighbour_rows(self) -> tuple[np.ndarray, ...]:
        """For each agent row, the rows of its out-neighbours N_i (sorted by id)."""
        return tuple(np.array([self.index(j) for j in self.out_neighbours(i)], dtype=int) for i in self.ids)

    @cached_property
    def communication_diameter(self) -> int:
        """L_G, the diameter of the undirected communication graph; -1 if disconnected."""
        return self.diameter_without(set())

    def diameter_without(self, gone: set[int]) -> int:
        """The diameter of the communication graph without the agents in `gone` (the graph
        that survives them); -1 if what is left is disconnected."""
        ids = [i for i in self.ids if i not in gone]
        worst = 0
        for src in ids:
            dist = {src: 0}
            todo = deque([src])
            while todo:
                a = todo.popleft()
                for b in self.comm_neighbours(a):
                    if b not in dist and b not in gone:
                        dist[b] = dist[a] + 1
                        todo.append(b)
            if len(dist) < len(ids):
                return -1
            worst = max(worst, max(dist.values()))
        return worst

    @property
    def agreement_rounds(self) -> int:
        """Rounds per Algorithm 1 instance: L_G (Proposition 1); with faults in the scenario,
        n - 1, the diameter's upper bound, so that agreement holds whenever the graph that
        survives the cut links is connected (docs/faults.md); with `[agreement] tolerate`
        >= 1 n - 1 too: a value spreads only where F + 1 neighbours hold it, which can take
        more than L_G rounds, and each round takes at least one more agent while any can."""
        return self.n - 1 if self.faults or self.agreement.tolerate else self.communication_diameter

    @cached_property
    def sigma_max(self) -> float:
        """The largest σ Algorithm 1 may agree: beyond it two shrunk offsets would lie closer
        than the collision distance (`core.agreement.sigma_limit`)."""
        return sigma_limit(self.delta, self.control.collision_distance)

    @cached_property
    def agreement_rule(self) -> Rule:
        """What each agent is told of Algorithm 1 (`core.agreement.Rule`): no passage."""
        return Rule(extent=self.agreement.extent, noise=self.passage_noise, sigma_max=self.sigma_max,
                    tolerate=self.agreement.tolerate)

    @property
    def passage_noise(self) -> float:
        """The standard deviation of the agents' passage sensing (0: exact): each agent knows
        its own sensor's, for the noise margins of Algorithm 1 (`core.agreement.Rule`)."""
        return self.sensing_noise.passage

    @cached_property
    def agreement_pairs(self) -> Pairs:
        """Every (σ, θ) an honest agent can hold in this scenario, with the passage each
        comes from (`core.agreement.passage_pairs`): (1, 0), and for each passage what any
        agent's extent implies, widened by the sensing noise. The world's map, the judge's:
        no agent holds it. A pair outside it makes the run degraded (docs/security.md)."""
        return Pairs(*passage_pairs([(p.width, p.row_rotation, p.axis) for p in self.passages], self.delta,
                                    self.control.d, self.agreement_rule))

    @cached_property
    def _params(self) -> dict[int, AgentParams]:
        c, dim = self.control, self.run.dim
        law, law_params = c.resolved, c.law_params  # one read-only mapping shared by every agent
        out = {}
        for i in self.ids:
            me = self.agent(i)
            path = None
            if i == self.leader.id:
                L = self.leader
                if L.trajectory == "sine":
                    path = LeaderPath("sine", np.array(L.velocity, float), np.array(L.amplitude, float), L.omega)
                else:
                    leg_end, leg_velocity = trajectory.waypoint_legs(np.array(me.start), np.array(L.waypoints), L.speed)
                    path = LeaderPath("waypoints", leg_end=leg_end, leg_velocity=leg_velocity)
            out[i] = AgentParams(
                id=i, law=law.fn, law_params=law_params, law_name=law.name, d=c.d, dt=self.run.dt, offset=np.array(me.offset, float).reshape(dim), neighbours=self.out_neighbours(i),
                senses_me=self.in_neighbours(i), comm=self.comm_neighbours(i), rounds=self.agreement_rounds,
                retry_steps=retry_steps(self.run.dt), path=path, rule=self.agreement_rule)
        return out

    @property
    def stiffness(self) -> Stiffness | None:
        """How stiff eq. (7)-(8) is for Euler at this dt, α and d (`core.stiffness`); None
        but under the built-in eq7 (eq. 6 has no repulsion; a plugin law has its own)."""
        c, law = self.control, self.control.resolved
        if not (law.builtin and law.name == "eq7"):
            return None
        assert c.alpha is not None  # a built-in's [control] field: Control checks it is given
        return repulsion_stiffness(c.alpha, c.d, self.run.dt)

    def agent_params(self, agent_id: int) -> AgentParams:
        """What agent `agent_id` is told before it starts (`core.step`)."""
        return self._params[agent_id]
