"""Scenario files: TOML in, frozen dataclasses out, validated once.

Every check raises `ScenarioError` naming the file, the field and the reason, before any
process starts. Positions are rows of `(n, m)` arrays ordered by agent id (`Scenario.ids`).
"""

from __future__ import annotations

import math
import tomllib
from collections import deque
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np

from agents.trajectory import leader_speed_bound
from world import geometry


class ScenarioError(ValueError):
    """A scenario that cannot run; the message is `file: field: reason`."""


def _fail(where: str, reason: str) -> None:
    raise ScenarioError(f"{where}: {reason}")


# --- typed readers for raw TOML values -------------------------------------------------


def _check_keys(table: Any, where: str, required: set[str], optional: set[str]) -> dict:
    if not isinstance(table, dict):
        _fail(where, f"expected a table, got {type(table).__name__}")
    for key in table:
        if key not in required | optional:
            allowed = ", ".join(sorted(required | optional))
            _fail(f"{where}.{key}", f"unknown key (allowed: {allowed})")
    for key in sorted(required):
        if key not in table:
            _fail(f"{where}.{key}", "missing")
    return table


def _number(value: Any, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        _fail(where, f"expected a number, got {value!r}")
    if not math.isfinite(value):
        _fail(where, f"must be finite, got {value!r}")
    return float(value)


def _positive(value: Any, where: str) -> float:
    x = _number(value, where)
    if x <= 0:
        _fail(where, f"must be positive, got {value!r}")
    return x


def _integer(value: Any, where: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        _fail(where, f"expected an integer, got {value!r}")
    return value


def _string(value: Any, where: str, choices: tuple[str, ...]) -> str:
    if value not in choices:
        _fail(where, f"expected one of {', '.join(map(repr, choices))}, got {value!r}")
    return value


def _vector(value: Any, where: str, dim: int) -> tuple[float, ...]:
    if not isinstance(value, list):
        _fail(where, f"expected a list of {dim} numbers, got {value!r}")
    if len(value) != dim:
        _fail(where, f"expected {dim} numbers (dim = {dim}), got {len(value)}")
    return tuple(_number(x, f"{where}[{k}]") for k, x in enumerate(value))


def _edges(value: Any, where: str) -> tuple[tuple[int, int], ...]:
    if not isinstance(value, list):
        _fail(where, f"expected a list of [i, j] pairs, got {value!r}")
    out = []
    for k, edge in enumerate(value):
        if not isinstance(edge, list) or len(edge) != 2:
            _fail(f"{where}[{k}]", f"expected a pair [i, j], got {edge!r}")
        i, j = (_integer(x, f"{where}[{k}]") for x in edge)
        out.append((i, j))
    return tuple(out)


# --- the dataclasses -------------------------------------------------------------------


@dataclass(frozen=True)
class RunSettings:
    name: str
    dim: int
    dt: float
    duration: float
    seed: int

    def __post_init__(self) -> None:
        if not self.name or not all(c.isalnum() or c in "-_." for c in self.name):
            _fail("scenario.name", f"use letters, digits, '-', '_' or '.', got {self.name!r}")
        if self.dim not in (2, 3):
            _fail("scenario.dim", f"must be 2 or 3, got {self.dim}")
        if not self.dt > 0:
            _fail("scenario.dt", f"must be positive, got {self.dt}")
        if not self.duration > 0:
            _fail("scenario.duration", f"must be positive, got {self.duration}")
        if self.duration < self.dt:
            _fail("scenario.duration", f"shorter than one step (dt = {self.dt})")

    @property
    def steps(self) -> int:
        """Number of Euler steps K; positions exist at t_k = k dt for k = 0..K."""
        return int(round(self.duration / self.dt))


@dataclass(frozen=True)
class Control:
    law: str
    alpha: float
    beta: float
    d: float
    eps: float = 0.05  # ε of eq. (11) and Assumption 2, m
    eps1: float = 0.02  # ε_1 < ε of u^o (Sec. 3.3), m
    lookahead: float = 1.0  # the d of eq. (11): how far ahead a nonconvex obstacle counts, m

    def __post_init__(self) -> None:
        _string(self.law, "control.law", ("eq6", "eq7"))
        for name in ("alpha", "beta", "d", "eps", "eps1", "lookahead"):
            if not getattr(self, name) > 0:
                _fail(f"control.{name}", f"must be positive, got {getattr(self, name)}")
        if not self.eps1 < self.eps:
            _fail("control.eps1", f"Sec. 3.3 needs eps1 < eps, got {self.eps1} >= {self.eps}")

    @property
    def repulsion(self) -> bool:
        return self.law == "eq7"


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
        _string(self.trajectory, "leader.trajectory", ("sine", "waypoints"))
        if self.trajectory == "waypoints":
            if len(self.waypoints) < 1:
                _fail("leader.waypoints", "needs at least one waypoint")
            if not self.speed > 0:
                _fail("leader.speed", f"must be positive, got {self.speed}")


@dataclass(frozen=True)
class AgentSpec:
    id: int
    start: tuple[float, ...]
    offset: tuple[float, ...]

    def __post_init__(self) -> None:
        if self.id < 1:
            _fail(f"agent[id={self.id}].id", "ids are positive integers")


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
    `axis` the direction of travel; `width` the free width; `rotation` the θ the formation
    should take inside (radians, eq. 10)."""

    center: tuple[float, ...]
    axis: tuple[float, ...]
    length: float
    width: float
    thickness: float = 0.2
    rotation: float = 0.0

    @property
    def walls(self) -> list[np.ndarray]:
        return geometry.passage_walls(np.array(self.center), np.array(self.axis), self.length, self.width, self.thickness)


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
    faults: tuple[Fault, ...] = ()
    source: str = field(default="<memory>", compare=False)

    def __post_init__(self) -> None:
        dim = self.run.dim
        ids = [a.id for a in self.agents]
        if len(self.agents) < 2:
            _fail("agent", f"needs the leader and at least one follower, got {len(ids)} agent(s)")
        seen: set[int] = set()
        for a in self.agents:
            if a.id in seen:
                _fail(f"agent[id={a.id}].id", "duplicate id")
            seen.add(a.id)
            for name in ("start", "offset"):
                if len(getattr(a, name)) != dim:
                    _fail(f"agent[id={a.id}].{name}", f"expected {dim} numbers (dim = {dim})")
        if self.leader.id not in seen:
            _fail("leader.id", f"no [[agent]] has id {self.leader.id}")
        lead = self.leader
        if lead.trajectory == "sine":
            for name in ("velocity", "amplitude"):
                if len(getattr(lead, name)) != dim:
                    _fail(f"leader.{name}", f"expected {dim} numbers (dim = {dim})")
        else:
            for k, w in enumerate(lead.waypoints):
                if len(w) != dim:
                    _fail(f"leader.waypoints[{k}]", f"expected {dim} numbers (dim = {dim})")
        for layer in ("sensing", "communication"):
            for k, (i, j) in enumerate(getattr(self.graph, layer)):
                where = f"graph.{layer}[{k}]"
                for x in (i, j):
                    if x not in seen:
                        _fail(where, f"edge [{i}, {j}] names unknown agent {x}")
                if i == j:
                    _fail(where, f"edge [{i}, {j}] is a self-loop")
        self._check_assumption_1()
        self._check_communication_connected()
        self._check_obstacles()
        for k, f in enumerate(self.faults):
            check_fault(f, f"fault[{k}]", seen)
        bound = leader_speed_bound(self.leader, self.agent(self.leader.id).start)
        if not bound < self.control.beta:
            _fail(
                "control.beta",
                f"Theorem 1 needs |f(t)| < beta in every coordinate: the leader's "
                f"trajectory reaches {bound:.6g} >= beta = {self.control.beta:g}",
            )

    def _check_assumption_1(self) -> None:
        # Assumption 1: every follower has a directed sensing path to the leader.
        senses_me: dict[int, list[int]] = {i: [] for i in self.ids}
        for i, j in self.graph.sensing:
            senses_me[j].append(i)
        reached = {self.leader.id}
        todo = deque([self.leader.id])
        while todo:
            for i in senses_me[todo.popleft()]:
                if i not in reached:
                    reached.add(i)
                    todo.append(i)
        cut = sorted(set(self.ids) - reached)
        if cut:
            _fail(
                "graph.sensing",
                f"Assumption 1 violated: agent(s) {cut} have no directed sensing path "
                f"to the leader {self.leader.id}",
            )

    def _check_obstacles(self) -> None:
        dim = self.run.dim
        if self.passages and dim != 2:
            _fail("passage", "passages are 2D only")
        for k, ps in enumerate(self.passages):
            if not ps.width > 2 * self.control.d:
                _fail(f"passage[{k}].width", f"must exceed 2 d = {2 * self.control.d:g}, or no scaling fits "
                                             f"the formation between the walls' repulsion (eq. 8), got {ps.width:g}")
        for k, ob in enumerate(self.all_obstacles):
            where = f"obstacle[{k}]" if k < len(self.obstacles) else f"passage[{(k - len(self.obstacles)) // 2}]"
            center, vertices = ob.at(0.0)
            for a in self.agents:
                gap = geometry.signed_distance(np.array(a.start), ob.shape, center, ob.radius, vertices)
                if gap <= 0:
                    _fail(where, f"overlaps the start of agent {a.id} ({a.start})")
        self._check_assumption_2()

    def _check_assumption_2(self) -> None:
        """Assumption 2: the leader's straight legs keep more than ε from every stationary
        obstacle (its enclosing circle if nonconvex). Checked for waypoint trajectories."""
        if self.leader.trajectory != "waypoints" or self.run.dim != 2:
            return
        points = np.vstack([np.array(self.agent(self.leader.id).start), np.array(self.leader.waypoints)])
        for k, ob in enumerate(self.obstacles):
            if ob.moving:
                continue
            for leg, (a, b) in enumerate(zip(points[:-1], points[1:])):
                if ob.convex and ob.shape == "polygon":
                    gap = geometry.segment_polygon_distance(a, b, np.array(ob.vertices))
                elif ob.convex:
                    center = np.array(ob.center)
                    gap = float(np.linalg.norm(geometry.closest_point_segment(center, a, b) - center)) - ob.radius
                else:
                    c, r = ob.enclosing
                    gap = float(np.linalg.norm(geometry.closest_point_segment(c, a, b) - c)) - r
                if gap <= self.control.eps:
                    how = "crosses it" if gap <= 0 else f"passes {gap:.3g} m from it"
                    _fail(f"obstacle[{k}]", f"Assumption 2 violated: the leader's leg {leg} {how}, "
                                            f"not more than eps = {self.control.eps:g} away")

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
            _fail("graph.communication", "the communication graph is not connected")

    # --- derived values ---------------------------------------------------------------

    @cached_property
    def ids(self) -> tuple[int, ...]:
        return tuple(sorted(a.id for a in self.agents))

    @property
    def n(self) -> int:
        return len(self.agents)

    def index(self, agent_id: int) -> int:
        return self.ids.index(agent_id)

    def agent(self, agent_id: int) -> AgentSpec:
        return next(a for a in self.agents if a.id == agent_id)

    @property
    def followers(self) -> tuple[int, ...]:
        return tuple(i for i in self.ids if i != self.leader.id)

    @property
    def start(self) -> np.ndarray:
        """s(0), shape (n, m), rows ordered by id."""
        return np.array([self.agent(i).start for i in self.ids], dtype=float)

    @property
    def delta(self) -> np.ndarray:
        """Offsets δ, shape (n, m), rows ordered by id."""
        return np.array([self.agent(i).offset for i in self.ids], dtype=float)

    @property
    def A(self) -> np.ndarray:
        """Sensing adjacency, shape (n, n): A[i, j] = 1 when i senses j (rows by id)."""
        A = np.zeros((self.n, self.n))
        for i, j in self.graph.sensing:
            A[self.index(i), self.index(j)] = 1.0
        return A

    def out_neighbours(self, agent_id: int) -> tuple[int, ...]:
        """N_i: the agents that agent `agent_id` senses, sorted by id."""
        return tuple(sorted({j for i, j in self.graph.sensing if i == agent_id}))

    def in_neighbours(self, agent_id: int) -> tuple[int, ...]:
        """The agents that sense `agent_id`, sorted by id."""
        return tuple(sorted({i for i, j in self.graph.sensing if j == agent_id}))

    def comm_neighbours(self, agent_id: int) -> tuple[int, ...]:
        out = set()
        for i, j in self.graph.communication:
            if i == agent_id:
                out.add(j)
            elif j == agent_id:
                out.add(i)
        return tuple(sorted(out))

    @property
    def communication_diameter(self) -> int:
        """L_G, the diameter of the undirected communication graph; -1 if disconnected."""
        worst = 0
        for src in self.ids:
            dist = {src: 0}
            todo = deque([src])
            while todo:
                a = todo.popleft()
                for b in self.comm_neighbours(a):
                    if b not in dist:
                        dist[b] = dist[a] + 1
                        todo.append(b)
            if len(dist) < self.n:
                return -1
            worst = max(worst, max(dist.values()))
        return worst


# --- faults: [[fault]] tables (docs/faults.md) ------------------------------------------

FAULT_KINDS = ("drop-link", "loss", "delay", "kill", "partition")
LAYERS = ("comm", "sensing", "both")
_FAULT_FIELDS = {
    "drop-link": ({"link"}, {"layer", "directed"}),
    "loss": ({"probability"}, {"links"}),
    "delay": ({"seconds"}, {"links"}),
    "kill": ({"agent"}, {"restart"}),
    "partition": ({"agents"}, {"layer"}),
}


@dataclass(frozen=True)
class Fault:
    """One scheduled fault, active for simulated t in [at, at + duration).

    `link = (i, j)`: i loses what comes from j (i no longer senses j, or receives nothing
    from j); both ways unless `directed`. `links = ()` means every link. A `kill` without
    `restart` lasts to the end of the run (`duration` = inf).
    """

    kind: str
    at: float
    duration: float = math.inf
    link: tuple[int, int] = ()
    layer: str = "both"
    directed: bool = False
    links: tuple[tuple[int, int], ...] = ()
    probability: float = 0.0
    seconds: float = 0.0
    agent: int = 0
    restart: bool = False
    agents: tuple[int, ...] = ()

    @property
    def end(self) -> float:
        return self.at + self.duration

    @property
    def comm(self) -> bool:
        """Whether it acts on bus messages between agents."""
        return self.kind in ("loss", "delay") or (self.kind in ("drop-link", "partition") and self.layer != "sensing")

    @property
    def sensing(self) -> bool:
        """Whether it cuts sensing-graph measurements (A_ij = 0 in eq. 4)."""
        return self.kind in ("drop-link", "partition") and self.layer != "comm"

    def as_table(self) -> dict:
        """The TOML/JSON table this fault parses from (for live injection on the bus)."""
        out: dict = {"kind": self.kind, "at": self.at}
        if math.isfinite(self.duration):
            out["duration"] = self.duration
        required, optional = _FAULT_FIELDS[self.kind]
        for name in sorted(required | optional):
            value = getattr(self, name)
            out[name] = [list(x) for x in value] if name == "links" else (list(value) if isinstance(value, tuple) else value)
        return out


def _bool(value: Any, where: str) -> bool:
    if not isinstance(value, bool):
        _fail(where, f"expected true or false, got {value!r}")
    return value


def parse_fault(t: Any, where: str) -> Fault:
    """One `[[fault]]` table (or a live fault request) into a `Fault`; types only."""
    if not isinstance(t, dict):
        _fail(where, f"expected a table, got {type(t).__name__}")
    if "kind" not in t:
        _fail(f"{where}.kind", "missing")
    kind = _string(t["kind"], f"{where}.kind", FAULT_KINDS)
    required, optional = _FAULT_FIELDS[kind]
    needs_duration = not (kind == "kill" and not t.get("restart", False))
    _check_keys(t, where, {"kind", "at"} | required | ({"duration"} if needs_duration else set()),
                optional | {"duration"})
    at = _number(t["at"], f"{where}.at")
    if at < 0:
        _fail(f"{where}.at", f"must be >= 0, got {t['at']!r}")
    fields: dict = {"kind": kind, "at": at}
    if "duration" in t:
        fields["duration"] = _positive(t["duration"], f"{where}.duration")
    if "link" in t:
        (fields["link"],) = _edges([t["link"]], f"{where}.link")
    if "layer" in t:
        fields["layer"] = _string(t["layer"], f"{where}.layer", LAYERS)
    for name in ("directed", "restart"):
        if name in t:
            fields[name] = _bool(t[name], f"{where}.{name}")
    if "links" in t:
        fields["links"] = _edges(t["links"], f"{where}.links")
    if "probability" in t:
        p = _number(t["probability"], f"{where}.probability")
        if not 0 <= p <= 1:
            _fail(f"{where}.probability", f"must be in [0, 1], got {t['probability']!r}")
        fields["probability"] = p
    if "seconds" in t:
        fields["seconds"] = _positive(t["seconds"], f"{where}.seconds")
    if "agent" in t:
        fields["agent"] = _integer(t["agent"], f"{where}.agent")
    if "agents" in t:
        if not isinstance(t["agents"], list):
            _fail(f"{where}.agents", f"expected a list of agent ids, got {t['agents']!r}")
        fields["agents"] = tuple(_integer(x, f"{where}.agents[{k}]") for k, x in enumerate(t["agents"]))
    return Fault(**fields)


def parse_faults(raw: Any) -> tuple[Fault, ...]:
    if not isinstance(raw, list):
        _fail("fault", "write each fault as a [[fault]] table")
    return tuple(parse_fault(t, f"fault[{k}]") for k, t in enumerate(raw))


def check_fault(f: Fault, where: str, ids: set[int]) -> None:
    """What a fault names must exist in the scenario (agent ids of `ids`)."""
    pairs = ([f.link] if f.link else []) + list(f.links)
    name = "link" if f.link else "links"
    for i, j in pairs:
        for x in (i, j):
            if x not in ids:
                _fail(f"{where}.{name}", f"link [{i}, {j}] names unknown agent {x}")
        if i == j:
            _fail(f"{where}.{name}", f"link [{i}, {j}] is a self-loop")
    if f.kind == "kill" and f.agent not in ids:
        _fail(f"{where}.agent", f"no agent {f.agent}")
    if f.kind == "partition":
        if len(set(f.agents)) != len(f.agents):
            _fail(f"{where}.agents", "duplicate id")
        for x in f.agents:
            if x not in ids:
                _fail(f"{where}.agents", f"no agent {x}")
        if not 0 < len(f.agents) < len(ids):
            _fail(f"{where}.agents", "a partition cuts a non-empty proper subset of the agents")


# --- loading ---------------------------------------------------------------------------


def _parse_obstacle(t: Any, where: str, dim: int) -> Obstacle:
    if not isinstance(t, dict) or "shape" not in t:
        _check_keys(t, where, {"shape"}, set())
    shape = _string(t["shape"], f"{where}.shape", ("circle", "sphere", "polygon"))
    need = {"circle": 2, "sphere": 3, "polygon": 2}[shape]
    if dim != need:
        _fail(f"{where}.shape", f"a {shape} needs dim = {need}, the scenario has dim = {dim}")
    geometry_keys = {"vertices"} if shape == "polygon" else {"center", "radius"}
    _check_keys(t, where, {"shape"} | geometry_keys, {"convex", "velocity"})
    convex = t.get("convex", True)
    if not isinstance(convex, bool):
        _fail(f"{where}.convex", f"expected true or false, got {convex!r}")
    velocity = _vector(t.get("velocity", [0.0] * dim), f"{where}.velocity", dim)
    if shape == "polygon":
        vs = t["vertices"]
        if not isinstance(vs, list) or len(vs) < 3:
            _fail(f"{where}.vertices", "a polygon needs at least 3 vertices")
        vertices = tuple(_vector(v, f"{where}.vertices[{k}]", 2) for k, v in enumerate(vs))
        arr = np.array(vertices)
        if geometry.signed_area(arr) <= 0:
            _fail(f"{where}.vertices", "must be counter-clockwise (positive area)")
        if convex and not geometry.is_convex(arr):
            _fail(f"{where}.convex", "the polygon is not convex: set convex = false")
        return Obstacle(shape=shape, convex=convex, velocity=velocity, vertices=vertices)
    return Obstacle(shape=shape, convex=convex, velocity=velocity,
                    center=_vector(t["center"], f"{where}.center", dim),
                    radius=_positive(t["radius"], f"{where}.radius"))


def _parse_passage(t: Any, where: str, dim: int) -> Passage:
    _check_keys(t, where, {"center", "axis", "length", "width"}, {"thickness", "rotation"})
    axis = _vector(t["axis"], f"{where}.axis", dim)
    if not any(axis):
        _fail(f"{where}.axis", "must not be zero")
    return Passage(center=_vector(t["center"], f"{where}.center", dim), axis=axis,
                   length=_positive(t["length"], f"{where}.length"), width=_positive(t["width"], f"{where}.width"),
                   thickness=_positive(t.get("thickness", 0.2), f"{where}.thickness"),
                   rotation=_number(t.get("rotation", 0.0), f"{where}.rotation"))


def _parse(raw: dict) -> Scenario:
    _check_keys(raw, "<top>", {"scenario", "control", "leader", "agent", "graph"},
                {"obstacle", "passage", "sensing", "fault"})
    s = _check_keys(raw["scenario"], "scenario", {"name", "dim", "dt", "duration"}, {"seed"})
    if not isinstance(s["name"], str):
        _fail("scenario.name", f"expected a string, got {s['name']!r}")
    run = RunSettings(
        name=s["name"],
        dim=_integer(s["dim"], "scenario.dim"),
        dt=_positive(s["dt"], "scenario.dt"),
        duration=_positive(s["duration"], "scenario.duration"),
        seed=_integer(s.get("seed", 0), "scenario.seed"),
    )
    dim = run.dim

    c = _check_keys(raw["control"], "control", {"law", "alpha", "beta"}, {"d", "eps", "eps1", "lookahead"})
    control = Control(
        law=_string(c["law"], "control.law", ("eq6", "eq7")),
        alpha=_positive(c["alpha"], "control.alpha"),
        beta=_positive(c["beta"], "control.beta"),
        d=_positive(c.get("d", 0.5), "control.d"),
        eps=_positive(c.get("eps", 0.05), "control.eps"),
        eps1=_positive(c.get("eps1", 0.02), "control.eps1"),
        lookahead=_positive(c.get("lookahead", 1.0), "control.lookahead"),
    )

    lt = raw["leader"]
    if not isinstance(lt, dict) or "trajectory" not in lt:
        _check_keys(lt, "leader", {"id", "trajectory"}, set())
    kind = _string(lt["trajectory"], "leader.trajectory", ("sine", "waypoints"))
    if kind == "sine":
        _check_keys(lt, "leader", {"id", "trajectory", "velocity", "amplitude", "omega"}, set())
        leader = Leader(
            id=_integer(lt["id"], "leader.id"),
            trajectory=kind,
            velocity=_vector(lt["velocity"], "leader.velocity", dim),
            amplitude=_vector(lt["amplitude"], "leader.amplitude", dim),
            omega=_number(lt["omega"], "leader.omega"),
        )
    else:
        _check_keys(lt, "leader", {"id", "trajectory", "waypoints", "speed"}, set())
        wps = lt["waypoints"]
        if not isinstance(wps, list):
            _fail("leader.waypoints", f"expected a list of points, got {wps!r}")
        leader = Leader(
            id=_integer(lt["id"], "leader.id"),
            trajectory=kind,
            waypoints=tuple(_vector(w, f"leader.waypoints[{k}]", dim) for k, w in enumerate(wps)),
            speed=_positive(lt["speed"], "leader.speed"),
        )

    if not isinstance(raw["agent"], list):
        _fail("agent", "write each agent as an [[agent]] table")
    agents = []
    for k, a in enumerate(raw["agent"]):
        where = f"agent[{k}]"
        _check_keys(a, where, {"id", "start", "offset"}, set())
        aid = _integer(a["id"], f"{where}.id")
        where = f"agent[id={aid}]"
        agents.append(
            AgentSpec(
                id=aid,
                start=_vector(a["start"], f"{where}.start", dim),
                offset=_vector(a["offset"], f"{where}.offset", dim),
            )
        )

    g = _check_keys(raw["graph"], "graph", {"sensing", "communication"}, set())
    graph = Graph(
        sensing=_edges(g["sensing"], "graph.sensing"),
        communication=_edges(g["communication"], "graph.communication"),
    )
    tables = {}
    for name in ("obstacle", "passage"):
        tables[name] = raw.get(name, [])
        if not isinstance(tables[name], list):
            _fail(name, f"write each {name} as an [[{name}]] table")
    obstacles = tuple(_parse_obstacle(t, f"obstacle[{k}]", dim) for k, t in enumerate(tables["obstacle"]))
    passages = tuple(_parse_passage(t, f"passage[{k}]", dim) for k, t in enumerate(tables["passage"]))
    sensing = _check_keys(raw.get("sensing", {}), "sensing", set(), {"range"})
    return Scenario(run=run, control=control, leader=leader, agents=tuple(agents), graph=graph,
                    obstacles=obstacles, passages=passages,
                    sensing_range=_positive(sensing.get("range", 1.5), "sensing.range"),
                    faults=parse_faults(raw.get("fault", [])))


def loads(text: str, source: str = "<string>") -> Scenario:
    """Parse and validate scenario text; errors read `source: field: reason`."""
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{source}: TOML syntax error: {exc}") from None
    try:
        sc = _parse(raw)
    except ScenarioError as exc:
        raise ScenarioError(f"{source}: {exc}") from None
    object.__setattr__(sc, "source", source)
    return sc


def load(path: str | Path) -> Scenario:
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise ScenarioError(f"{path}: cannot read: {exc.strerror}") from None
    return loads(text, str(path))
