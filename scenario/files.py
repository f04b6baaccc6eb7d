"""Scenario files: TOML in, a validated `Scenario` out, and the resolved scenario back out
as TOML (`dumps`), so that a run folder holds exactly what its processes ran."""

from __future__ import annotations

import hashlib
import tomllib
from pathlib import Path
from typing import Any

import numpy as np

from formation_swarm.core import geometry
from formation_swarm.core.noise import is_on
from formation_swarm.scenario.faults import parse_faults
from formation_swarm.scenario.fields import (
    ScenarioError,
    as_choice,
    as_edges,
    as_integer,
    as_number,
    as_positive,
    as_vector,
    check_keys,
    fail,
)
from formation_swarm.scenario.model import (
    AgentSpec,
    AgreementSettings,
    Control,
    Graph,
    Leader,
    Obstacle,
    Passage,
    RunSettings,
    Scenario,
    SensingNoise,
    WorldSettings,
)


def _given(table: dict, where: str, readers: dict) -> dict:
    """The optional keys present in `table`, each read by its reader; an absent key takes
    the dataclass's default, which is written there only."""
    return {k: read(table[k], f"{where}.{k}") for k, read in readers.items() if k in table}


def _parse_obstacle(t: Any, where: str, dim: int) -> Obstacle:
    if not isinstance(t, dict) or "shape" not in t:
        check_keys(t, where, {"shape"}, set())
    shape = as_choice(t["shape"], f"{where}.shape", ("circle", "sphere", "polygon"))
    need = {"circle": 2, "sphere": 3, "polygon": 2}[shape]
    if dim != need:
        fail(f"{where}.shape", f"a {shape} needs dim = {need}, the scenario has dim = {dim}")
    geometry_keys = {"vertices"} if shape == "polygon" else {"center", "radius"}
    check_keys(t, where, {"shape"} | geometry_keys, {"convex", "velocity"})
    convex = t.get("convex", True)
    if not isinstance(convex, bool):
        fail(f"{where}.convex", f"expected true or false, got {convex!r}")
    velocity = as_vector(t.get("velocity", [0.0] * dim), f"{where}.velocity", dim)
    if shape == "polygon":
        vs = t["vertices"]
        if not isinstance(vs, list) or len(vs) < 3:
            fail(f"{where}.vertices", "a polygon needs at least 3 vertices")
        vertices = tuple(as_vector(v, f"{where}.vertices[{k}]", 2) for k, v in enumerate(vs))
        arr = np.array(vertices)
        if geometry.signed_area(arr) <= 0:
            fail(f"{where}.vertices", "must be counter-clockwise (positive area)")
        if convex and not geometry.is_convex(arr):
            fail(f"{where}.convex", "the polygon is not convex: set convex = false")
        return Obstacle(shape=shape, convex=convex, velocity=velocity, vertices=vertices)
    return Obstacle(shape=shape, convex=convex, velocity=velocity,
                    center=as_vector(t["center"], f"{where}.center", dim),
                    radius=as_positive(t["radius"], f"{where}.radius"))


def _parse_passage(t: Any, where: str, dim: int) -> Passage:
    check_keys(t, where, {"center", "axis", "length", "width"}, {"thickness", "rotation"})
    axis = as_vector(t["axis"], f"{where}.axis", dim)
    if not any(axis):
        fail(f"{where}.axis", "must not be zero")
    rotation = {"rotation": "auto"} if t.get("rotation") == "auto" else _given(t, where, {"rotation": as_number})
    return Passage(center=as_vector(t["center"], f"{where}.center", dim), axis=axis,
                   length=as_positive(t["length"], f"{where}.length"), width=as_positive(t["width"], f"{where}.width"),
                   **_given(t, where, {"thickness": as_positive}), **rotation)


def _parse_world(t: Any) -> WorldSettings:
    """`[world]`: the simulated world when absent (docs/ros2.md, robots in the loop)."""
    check_keys(t, "world", set(), {"kind", "pose_topic", "cmd_topic", "pose_timeout", "pose_topics"})
    for name in ("kind", "pose_topic", "cmd_topic"):
        if name in t and not isinstance(t[name], str):
            fail(f"world.{name}", f"expected a string, got {t[name]!r}")
    overrides = t.get("pose_topics", {})
    if not isinstance(overrides, dict):
        fail("world.pose_topics", f"expected a table of agent id = topic, got {overrides!r}")
    pose_topics = []
    for key, topic in overrides.items():
        if not key.isdigit():
            fail(f"world.pose_topics.{key}", "keys are agent ids, as in 3 = \"/mocap/robot_3/pose\"")
        if not isinstance(topic, str):
            fail(f"world.pose_topics.{key}", f"expected a topic name, got {topic!r}")
        pose_topics.append((int(key), topic))
    return WorldSettings(**{k: t[k] for k in ("kind", "pose_topic", "cmd_topic") if k in t},
                         **_given(t, "world", {"pose_timeout": as_positive}), pose_topics=tuple(sorted(pose_topics)))


def _parse_noise(t: Any, where: str) -> SensingNoise:
    """`[sensing.noise]` (or `noise = {position = ..., ...}`): the values are checked by
    `SensingNoise` itself."""
    return SensingNoise(**check_keys(t, where, set(), {"position", "obstacle", "passage"}))


def _noise_table(noise: SensingNoise) -> dict:
    return {"position": noise.position, "obstacle": noise.obstacle, "passage": noise.passage}


def _world_table(w: WorldSettings) -> dict:
    return {"kind": w.kind, "pose_topic": w.pose_topic, "cmd_topic": w.cmd_topic, "pose_timeout": w.pose_timeout,
            "pose_topics": {str(i): topic for i, topic in w.pose_topics}}


def _parse(raw: dict) -> Scenario:
    check_keys(raw, "<top>", {"scenario", "control", "leader", "agent", "graph"},
                {"obstacle", "passage", "sensing", "fault", "world", "agreement"})
    s = check_keys(raw["scenario"], "scenario", {"name", "dim", "dt", "duration"}, {"seed"})
    if not isinstance(s["name"], str):
        fail("scenario.name", f"expected a string, got {s['name']!r}")
    run = RunSettings(
        name=s["name"],
        dim=as_integer(s["dim"], "scenario.dim"),
        dt=as_positive(s["dt"], "scenario.dt"),
        duration=as_positive(s["duration"], "scenario.duration"),
        **_given(s, "scenario", {"seed": as_integer}),
    )
    dim = run.dim

    c = check_keys(raw["control"], "control", {"law"},
                   {"alpha", "beta", "d", "eps", "eps1", "lookahead", "max_speed", "collision_distance", "params"})
    if not isinstance(c["law"], str):
        fail("control.law", f"expected the name of an installed law, got {c['law']!r}")
    control = Control(
        law=c["law"],
        **_given(c, "control", dict.fromkeys(("alpha", "beta", "d", "eps", "eps1", "lookahead", "max_speed",
                                              "collision_distance"), as_positive)),
        params=c.get("params", {}),
    )

    lt = raw["leader"]
    if not isinstance(lt, dict) or "trajectory" not in lt:
        check_keys(lt, "leader", {"id", "trajectory"}, set())
    kind = as_choice(lt["trajectory"], "leader.trajectory", ("sine", "waypoints"))
    if kind == "sine":
        check_keys(lt, "leader", {"id", "trajectory", "velocity", "amplitude", "omega"}, set())
        leader = Leader(
            id=as_integer(lt["id"], "leader.id"),
            trajectory=kind,
            velocity=as_vector(lt["velocity"], "leader.velocity", dim),
            amplitude=as_vector(lt["amplitude"], "leader.amplitude", dim),
            omega=as_number(lt["omega"], "leader.omega"),
        )
    else:
        check_keys(lt, "leader", {"id", "trajectory", "waypoints", "speed"}, set())
        wps = lt["waypoints"]
        if not isinstance(wps, list):
            fail("leader.waypoints", f"expected a list of points, got {wps!r}")
        leader = Leader(
            id=as_integer(lt["id"], "leader.id"),
            trajectory=kind,
            waypoints=tuple(as_vector(w, f"leader.waypoints[{k}]", dim) for k, w in enumerate(wps)),
            speed=as_positive(lt["speed"], "leader.speed"),
        )

    if not isinstance(raw["agent"], list):
        fail("agent", "write each agent as an [[agent]] table")
    agents = []
    for k, a in enumerate(raw["agent"]):
        where = f"agent[{k}]"
        check_keys(a, where, {"id", "start", "offset"}, set())
        aid = as_integer(a["id"], f"{where}.id")
        where = f"agent[id={aid}]"
        agents.append(
            AgentSpec(
                id=aid,
                start=as_vector(a["start"], f"{where}.start", dim),
                offset=as_vector(a["offset"], f"{where}.offset", dim),
            )
        )

    g = check_keys(raw["graph"], "graph", {"sensing", "communication"}, set())
    graph = Graph(
        sensing=as_edges(g["sensing"], "graph.sensing"),
        communication=as_edges(g["communication"], "graph.communication"),
    )
    tables = {}
    for name in ("obstacle", "passage"):
        tables[name] = raw.get(name, [])
        if not isinstance(tables[name], list):
            fail(name, f"write each {name} as an [[{name}]] table")
    obstacles = tuple(_parse_obstacle(t, f"obstacle[{k}]", dim) for k, t in enumerate(tables["obstacle"]))
    passages = tuple(_parse_passage(t, f"passage[{k}]", dim) for k, t in enumerate(tables["passage"]))
    sensing = check_keys(raw.get("sensing", {}), "sensing", set(), {"range", "noise"})
    return Scenario(run=run, control=control, leader=leader, agents=tuple(agents), graph=graph,
                    obstacles=obstacles, passages=passages,
                    **{f"sensing_{k}": v for k, v in _given(sensing, "sensing", {"range": as_positive,
                                                                               "noise": _parse_noise}).items()},
                    faults=parse_faults(raw.get("fault", [])), world=_parse_world(raw.get("world", {})),
                    agreement=_parse_agreement(raw.get("agreement", {})))


def _parse_agreement(t: Any) -> AgreementSettings:
    """`[agreement]`: the paper's Algorithm 1 when absent (docs/obstacles-and-agreement.md)."""
    check_keys(t, "agreement", set(), {"extent", "tolerate"})
    if "extent" in t and not isinstance(t["extent"], str):
        fail("agreement.extent", f"expected a string, got {t['extent']!r}")
    return AgreementSettings(**{k: t[k] for k in ("extent",) if k in t},
                             **_given(t, "agreement", {"tolerate": as_integer}))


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


def load(path: str | Path, sha256: str | None = None) -> Scenario:
    """The scenario in `path`. With `sha256` (a run's child: the hash of the scenario its
    launcher wrote), a file whose bytes hash otherwise is refused: it was changed."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise ScenarioError(f"{path}: cannot read: {exc.strerror}") from None
    if sha256 is not None and hashlib.sha256(data).hexdigest() != sha256.lower():
        raise ScenarioError(f"{path}: not the run's scenario (its SHA-256 is {hashlib.sha256(data).hexdigest()[:16]}…, "
                            f"the launcher wrote {sha256[:16]}…): refused")
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ScenarioError(f"{path}: not UTF-8 text: {exc}") from None
    return loads(text, str(path))


# --- writing the resolved scenario back out ------------------------------------------------


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(float(v)) if isinstance(v, float) else str(v)  # repr round-trips a float64
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):  # an inline table; its keys are bare (agent ids)
        return "{" + ", ".join(f"{k} = {_toml_value(x)}" for k, x in v.items()) + "}"
    raise TypeError(f"cannot write {v!r} as TOML")


def _table_lines(header: str, table: dict) -> list[str]:
    return [header] + [f"{_toml_key(k)} = {_toml_value(v)}" for k, v in table.items()] + [""]


def to_tables(sc: Scenario) -> dict:
    """The scenario as the TOML tables it loads from (every field written, defaults too:
    a sweep axis or `--set` can then name any of them, `sensing.noise.position` included)."""
    r, c, lead = sc.run, sc.control, sc.leader
    leader = {"id": lead.id, "trajectory": lead.trajectory}
    if lead.trajectory == "sine":
        leader |= {"velocity": lead.velocity, "amplitude": lead.amplitude, "omega": lead.omega}
    else:
        leader |= {"waypoints": lead.waypoints, "speed": lead.speed}
    obstacles = []
    for ob in sc.obstacles:
        t = {"shape": ob.shape, "convex": ob.convex, "velocity": ob.velocity}
        t |= {"vertices": ob.vertices} if ob.shape == "polygon" else {"center": ob.center, "radius": ob.radius}
        obstacles.append(t)
    return {
        "scenario": {"name": r.name, "dim": r.dim, "dt": r.dt, "duration": r.duration, "seed": r.seed},
        "control": {"law": c.law}
                   | {k: v for k, v in (("alpha", c.alpha), ("beta", c.beta)) if v is not None}  # TOML has no null
                   | {"d": c.d, "eps": c.eps, "eps1": c.eps1, "lookahead": c.lookahead,
                      "collision_distance": c.collision_distance}
                   | ({"max_speed": c.max_speed} if c.max_speed is not None else {})
                   | ({"params": dict(c.params)} if c.params else {}),  # written as [control.params]
        "leader": leader,
        "sensing": {"range": sc.sensing_range, "noise": _noise_table(sc.sensing_noise)},  # [sensing.noise]
        "graph": {"sensing": sc.graph.sensing, "communication": sc.graph.communication},
        "agent": [{"id": a.id, "start": a.start, "offset": a.offset} for a in sc.agents],
        "obstacle": obstacles,
        "passage": [{"center": p.center, "axis": p.axis, "length": p.length, "width": p.width,
                     "thickness": p.thickness, "rotation": p.rotation} for p in sc.passages],
        "fault": [f.as_table() for f in sc.faults],
        "world": _world_table(sc.world),
        "agreement": {"extent": sc.agreement.extent, "tolerate": sc.agreement.tolerate},
    }


def dumps(sc: Scenario) -> str:
    """TOML text that `loads` reads back into an equal scenario (floats bit for bit).
    `[sensing.noise]` is written only when a level is set: a scenario without noise
    writes back as it did before noise existed."""
    tables = to_tables(sc)
    if not is_on(sc.sensing_noise):
        del tables["sensing"]["noise"]
    return tables_to_toml(tables, f"# resolved from {sc.source}")


def tables_to_toml(tables: dict, comment: str = "") -> str:
    """The TOML text of `to_tables`' tables (edited or not): a sub-table such as
    [control.params] is written after its table."""
    lines = [comment, ""] if comment else []
    for name, value in tables.items():
        if isinstance(value, list):
            for t in value:
                lines += _table_lines(f"[[{name}]]", t)
        else:
            subs = {k: v for k, v in value.items() if isinstance(v, dict)}  # e.g. [control.params]
            lines += _table_lines(f"[{name}]", {k: v for k, v in value.items() if k not in subs})
            for k, sub in subs.items():
                lines += _table_lines(f"[{name}.{_toml_key(k)}]", sub)
    return "\n".join(lines)


def _toml_key(k: str) -> str:
    return k if k and all(ch.isalnum() or ch in "-_" for ch in k) else _toml_value(k)
