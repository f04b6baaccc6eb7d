"""The sweep spec (a TOML file) and its expansion into runs: one scenario file per run, each
validated by the scenario model before anything runs.

```toml
[sweep]
scenario = "base.toml"   # relative to the spec file
repeats = 2              # runs per point, each with its own seed
samples = 20             # only with `uniform` axes: points drawn at random

[[axis]]
field = "control.d"      # a dotted path into the scenario's tables
values = [0.3, 0.45]     # a grid axis; or `uniform = [lo, hi]`, drawn `samples` times

[set]
"control.eps" = 0.05     # fields set alike in every run (dotted paths, as the axes')

[jitter]
start = 0.02             # every agent but the leader starts within ±0.02 m per coordinate
```

Seeds: the run's scenario seed is drawn from `np.random.SeedSequence(base seed, spawn_key
= (point, repeat))`, the base seed being the point's `scenario.seed`; the jitter is drawn
from a generator seeded by the run's seed. The expanded scenario has both written in, so
it alone reproduces the run.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from formation_swarm.scenario import ScenarioError, loads, paths
from formation_swarm.scenario.files import tables_to_toml, to_tables
from formation_swarm.scenario.paths import plain as _plain, set_field

SAMPLE_KEY = 0x5A  # spawn key of the generator that draws the `uniform` axes' samples


class SpecError(ValueError):
    """A spec that cannot run: one line naming the spec file and the field."""


@dataclass(frozen=True)
class Axis:
    field: str  # as written in the spec: the results' column name
    path: tuple[str | int, ...]  # ("fault", 0, "probability")
    values: tuple = ()  # a grid axis
    uniform: tuple[float, float] | None = None  # a sampled axis


@dataclass(frozen=True)
class PlannedRun:
    name: str  # its folder under runs/
    point: int
    repeat: int
    seed: int
    values: tuple  # one per axis, in the spec's order
    text: str  # the expanded scenario file


@dataclass(frozen=True)
class Spec:
    path: Path
    scenario_path: Path
    repeats: int
    axes: tuple[Axis, ...]
    jitter_start: float
    samples: int | None
    text: str
    scenario_text: str
    sets: tuple[tuple[str, tuple[str | int, ...], Any], ...] = ()  # [set]: (field, path, value) for every run

    @property
    def sha256(self) -> str:
        return hashlib.sha256(self.text.encode()).hexdigest()

    @property
    def scenario_sha256(self) -> str:
        return hashlib.sha256(self.scenario_text.encode()).hexdigest()


def parse_path(field: Any, where: str) -> tuple[str | int, ...]:
    """`fault[0].probability` -> ("fault", 0, "probability"); SpecError naming `where`."""
    try:
        return paths.parse_path(field)
    except ValueError as exc:
        raise SpecError(f"{where}: {exc}") from None


def _keys(t: Any, where: str, required: set[str], optional: set[str]) -> dict:
    if not isinstance(t, dict):
        raise SpecError(f"{where}: expected a table")
    for k in t:
        if k not in required | optional:
            raise SpecError(f"{where}.{k}: unknown key (allowed: {', '.join(sorted(required | optional))})")
    for k in sorted(required):
        if k not in t:
            raise SpecError(f"{where}.{k}: missing")
    return t


def load_spec(path: str | Path) -> Spec:
    """Read and check a spec file (not yet its expansion); SpecError in one line."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise SpecError(f"{path}: cannot read: {exc.strerror}") from None
    try:
        return _parse(path, text)
    except SpecError as exc:
        raise SpecError(f"{path}: {exc}") from None


def _parse(path: Path, text: str) -> Spec:
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise SpecError(f"TOML syntax error: {exc}") from None
    _keys(raw, "<top>", {"sweep"}, {"axis", "jitter", "set"})
    sw = _keys(raw["sweep"], "sweep", {"scenario"}, {"repeats", "samples"})
    if not isinstance(sw["scenario"], str):
        raise SpecError(f"sweep.scenario: expected a path, got {sw['scenario']!r}")
    repeats = sw.get("repeats", 1)
    if isinstance(repeats, bool) or not isinstance(repeats, int) or repeats < 1:
        raise SpecError(f"sweep.repeats: expected an integer >= 1, got {repeats!r}")
    samples = sw.get("samples")
    if samples is not None and (isinstance(samples, bool) or not isinstance(samples, int) or samples < 1):
        raise SpecError(f"sweep.samples: expected an integer >= 1, got {samples!r}")
    axes_raw = raw.get("axis", [])
    if not isinstance(axes_raw, list):
        raise SpecError("axis: write each axis as an [[axis]] table")
    axes = []
    for k, t in enumerate(axes_raw):
        where = f"axis[{k}]"
        _keys(t, where, {"field"}, {"values", "uniform"})
        field = t["field"]
        where = f"axis {field}" if isinstance(field, str) else where
        p = parse_path(field, where)
        if ("values" in t) == ("uniform" in t):
            raise SpecError(f"{where}: give either values = [...] or uniform = [lo, hi]")
        if "values" in t:
            vs = t["values"]
            if not isinstance(vs, list):
                raise SpecError(f"{where}: values: expected a list, got {vs!r}")
            if not vs:
                raise SpecError(f"{where}: values is empty")
            axes.append(Axis(field, p, values=tuple(vs)))
        else:
            u = t["uniform"]
            if not (isinstance(u, list) and len(u) == 2 and all(isinstance(x, (int, float)) and not isinstance(x, bool)
                                                                for x in u) and u[0] < u[1]):
                raise SpecError(f"{where}: uniform: expected [lo, hi] with lo < hi, got {u!r}")
            axes.append(Axis(field, p, uniform=(float(u[0]), float(u[1]))))
    fields = [a.field for a in axes]
    for f in fields:
        if fields.count(f) > 1:
            raise SpecError(f"axis {f}: given twice")
    sampled = any(a.uniform for a in axes)
    if sampled and samples is None:
        raise SpecError("sweep.samples: missing (an axis is uniform: how many points to draw)")
    if samples is not None and not sampled:
        raise SpecError("sweep.samples: no axis is uniform")
    set_table = raw.get("set", {})
    if not isinstance(set_table, dict):
        raise SpecError("set: expected a table of field = value")
    sets = tuple((f, parse_path(f, f"set {f}"), v) for f, v in paths.flatten(set_table))
    for f, _, _ in sets:
        if f in fields:
            raise SpecError(f"set {f}: also an axis; give it in one place")
    jt = _keys(raw.get("jitter", {}), "jitter", set(), {"start"})
    jitter = jt.get("start", 0.0)
    if isinstance(jitter, bool) or not isinstance(jitter, (int, float)) or not jitter >= 0:
        raise SpecError(f"jitter.start: expected a distance >= 0 (m), got {jitter!r}")
    scenario_path = (path.parent / sw["scenario"]).resolve() if not Path(sw["scenario"]).is_absolute() \
        else Path(sw["scenario"])
    try:
        scenario_text = scenario_path.read_text(encoding="utf-8")
    except OSError as exc:
        raise SpecError(f"sweep.scenario: {scenario_path}: cannot read: {exc.strerror}") from None
    return Spec(path=path, scenario_path=scenario_path, repeats=repeats, axes=tuple(axes),
                jitter_start=float(jitter), samples=samples, text=text, scenario_text=scenario_text, sets=sets)


def _error(exc: ScenarioError, source: str) -> str:
    msg = str(exc)
    return msg[len(source) + 2:] if msg.startswith(source + ": ") else msg


def _base(spec: Spec) -> dict:
    try:
        sc = loads(spec.scenario_text, str(spec.scenario_path))
    except ScenarioError as exc:
        raise SpecError(f"{spec.path}: sweep.scenario: {exc}") from None
    tables = _plain(to_tables(sc))
    for field, path, value in spec.sets:  # the fixed overrides, under every run's axes
        try:
            set_field(tables, path, _plain(value))
        except ValueError as exc:
            raise SpecError(f"{spec.path}: set {field}: {exc}") from None
    return tables


def _with(base: dict, spec: Spec, axes: tuple[Axis, ...], values: tuple) -> dict:
    """A copy of the base tables with the axes' values set; SpecError naming the field."""
    tables = json.loads(json.dumps(base))  # a deep copy of plain data
    for ax, v in zip(axes, values):
        try:
            set_field(tables, ax.path, _plain(v))
        except ValueError as exc:
            raise SpecError(f"{spec.path}: axis {ax.field}: {exc}") from None
    return tables


def _check(tables: dict, spec: Spec, what: str) -> str:
    text = tables_to_toml(tables)
    try:
        loads(text, "<expanded>")
    except ScenarioError as exc:
        raise SpecError(f"{spec.path}: {what}: {_error(exc, '<expanded>')}") from None
    return text


def points(spec: Spec) -> list[tuple]:
    """The axis values of every point, in the spec's axis order: the grid of the `values`
    axes, crossed with `samples` draws of the `uniform` axes."""
    grid = [range(len(a.values)) if a.uniform is None else [None] for a in spec.axes]
    out = []
    rng = None
    if spec.samples:
        base_seed = int(tomllib.loads(spec.scenario_text).get("scenario", {}).get("seed", 0))
        rng = np.random.default_rng(np.random.SeedSequence(base_seed % 2**64, spawn_key=(SAMPLE_KEY,)))
        draws = [[float(rng.uniform(*a.uniform)) if a.uniform else None for a in spec.axes]
                 for _ in range(spec.samples)]
    for combo in itertools.product(*grid):
        for draw in (draws if spec.samples else [None]):
            out.append(tuple(a.values[i] if a.uniform is None else draw[k]
                             for k, (a, i) in enumerate(zip(spec.axes, combo))))
    return out


def run_seed(base_seed: int, point: int, repeat: int) -> int:
    ss = np.random.SeedSequence(int(base_seed) % 2**64, spawn_key=(point, repeat))
    return int(ss.generate_state(1, np.uint32)[0])


def jitter_starts(tables: dict, seed: int, start: float) -> None:
    """Every agent but the leader moved uniformly within ±start per coordinate, in place."""
    if start <= 0:
        return
    rng = np.random.default_rng(seed)
    leader = tables["leader"]["id"]
    movers = [a for a in tables["agent"] if a["id"] != leader]
    dim = len(movers[0]["start"]) if movers else 0
    delta = rng.uniform(-start, start, size=(len(movers), dim))
    for a, d in zip(movers, delta):
        a["start"] = [float(x) + float(e) for x, e in zip(a["start"], d)]


def expand(spec: Spec) -> list[PlannedRun]:
    """Every run of the spec, each scenario validated; SpecError at the first bad one."""
    base = _base(spec)
    if spec.sets:  # refused here, naming them, rather than at the first point
        _check(base, spec, "set " + ", ".join(f for f, _, _ in spec.sets))
    for ax in spec.axes:  # each value on its own first, so that the error names its axis
        for v in (ax.values if ax.uniform is None else ax.uniform):
            _check(_with(base, spec, (ax,), (v,)), spec, f"axis {ax.field} = {json.dumps(v)}")
    pts = points(spec)
    width = max(3, len(str(len(pts) - 1)))
    rwidth = max(2, len(str(spec.repeats - 1)))
    runs = []
    for p, values in enumerate(pts):
        tables = _with(base, spec, spec.axes, values)
        what = "point " + ", ".join(f"{a.field} = {json.dumps(v)}" for a, v in zip(spec.axes, values))
        _check(tables, spec, what)
        base_seed = tables["scenario"]["seed"]
        for r in range(spec.repeats):
            t = json.loads(json.dumps(tables))
            seed = run_seed(base_seed, p, r)
            t["scenario"]["seed"] = seed
            jitter_starts(t, seed, spec.jitter_start)
            name = f"p{p:0{width}d}-r{r:0{rwidth}d}"
            comment = (f"expanded from {spec.path} (point {p}, repeat {r}): "
                       + ", ".join(f"{a.field} = {json.dumps(v)}" for a, v in zip(spec.axes, values)))
            text = tables_to_toml(t, f"# {comment}")
            try:
                loads(text, name)
            except ScenarioError as exc:
                raise SpecError(f"{spec.path}: {name}: {_error(exc, name)}") from None
            runs.append(PlannedRun(name=name, point=p, repeat=r, seed=seed, values=values, text=text))
    return runs
