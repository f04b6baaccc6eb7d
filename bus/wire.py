"""The wire format: frozen message dataclasses, encoded with msgpack.

Every message carries the schema version, its type, the sender, a sequence number and the
simulated time. Arrays travel as (rows, cols, float64 little-endian bytes), so values
cross the bus bit-exact. `decode` validates everything and raises `WireError` with a
`kind`, so a receiver can drop, count and log a bad message instead of crashing.
"""

from __future__ import annotations

import dataclasses
import math
import struct
import sys
from dataclasses import dataclass
from typing import Annotated, ClassVar, get_type_hints

import msgpack
import numpy as np

from formation_swarm.bus.limits import MAX_PAYLOAD
from formation_swarm.scenario.faults import Fault, parse_fault
from formation_swarm.scenario.fields import ScenarioError

SCHEMA_VERSION = 2  # 2: Command carries Ω_i (`evading`)


class WireError(ValueError):
    """A message that does not fit the schema. `kind` names the failure for counting."""

    def __init__(self, kind: str, detail: str) -> None:
        super().__init__(f"{kind}: {detail}")
        self.kind = kind


@dataclass(frozen=True)
class _Kind:
    """How a message field crosses the wire: `name` picks its packer and its checker."""

    name: str


# A message field's type says its wire kind once: `step: Int`, `offset: Vec`. Arrays
# travel as [rows, cols, bytes]; a fault as its table (a msgpack map), read back by the
# scenario's own parser.
Int = Annotated[int, _Kind("int")]
Float = Annotated[float, _Kind("float")]
Str = Annotated[str, _Kind("str")]
Ids = Annotated[tuple[int, ...], _Kind("ids")]  # a tuple of ints
Vec = Annotated[np.ndarray, _Kind("vec")]  # (m,)
Rows = Annotated[np.ndarray, _Kind("rows")]  # (k, m)
Floats = Annotated[np.ndarray, _Kind("floats")]  # (k,)
Table = Annotated[np.ndarray, _Kind("table")]  # (k, any number of columns)
Bytes = Annotated[bytes, _Kind("bytes")]  # file content
FaultTable = Annotated[Fault, _Kind("fault")]  # a `scenario.Fault`


@dataclass(frozen=True)
class Message:
    """What every message carries first; a subclass's own fields follow, each typed with
    its wire kind, and the map on the wire has them in the order they are declared."""

    TYPE: ClassVar[str] = ""
    sender: str
    seq: int
    t: float


@dataclass(frozen=True)
class Sensing(Message):
    """World -> agent i, on agent i's own key: what it senses at step k (relative positions)."""

    TYPE: ClassVar[str] = "sensing"
    step: Int
    neighbours: Ids
    rel_neighbours: Rows
    proximity: Ids
    rel_proximity: Rows
    rel_obstacles: Rows  # closest points of convex obstacles
    rel_circles: Rows  # enclosing circles of nonconvex obstacles: centres,
    circle_radii: Floats  # radii
    circle_velocities: Rows  # and velocities
    passages: Table  # (p, 8): id, rel centre (2), axis (2), length, width, rotation


@dataclass(frozen=True)
class Command(Message):
    """Agent i -> world: the velocity command for step k."""

    TYPE: ClassVar[str] = "command"
    step: Int
    v: Vec
    sigma: Float = 1.0  # the scaling (eq. 9) and rotation (eq. 10) the agent applied
    theta: Float = 0.0
    evading: Int = 0  # Ω_i at this step (the world checks Assumptions 1 and 3 with it)


@dataclass(frozen=True)
class LawFailure(Message):
    """Agent i -> world, on its command key instead of the command for step k: its control
    law failed (raised, or returned no finite (dim,) velocity); it stops in place for the
    rest of the run. `reason` is one line."""

    TYPE: ClassVar[str] = "law-failure"
    step: Int
    reason: Str


@dataclass(frozen=True)
class Round(Message):
    """Agent i -> its communication neighbours: its value in round k of an Algorithm 1
    agreement instance (max-consensus on σ and θ)."""

    TYPE: ClassVar[str] = "round"
    instance: Int
    round: Int
    sigma: Float
    theta: Float


@dataclass(frozen=True)
class Agreed(Message):
    """Agent i -> its communication neighbours: the latest Algorithm 1 result it holds, the
    instance (its start step) and the (σ, θ) agreed or adopted there; put every retry
    period and after an adoption, at its step `step` (docs/obstacles-and-agreement.md)."""

    TYPE: ClassVar[str] = "agreed"
    step: Int
    instance: Int
    sigma: Float
    theta: Float


@dataclass(frozen=True)
class Evasion(Message):
    """Agent i -> the agents that sense it (Algorithm 2): from step+1 on, stop following me
    (evading = 1) or follow me again (0)."""

    TYPE: ClassVar[str] = "evasion"
    step: Int
    evading: Int


@dataclass(frozen=True)
class Ack(Message):
    """Agent j -> agent `of`: it has applied `of`'s evasion notice of that step."""

    TYPE: ClassVar[str] = "ack"
    step: Int
    of: Int


@dataclass(frozen=True)
class Status(Message):
    """Agent i -> the agents that sense it: its offset δ_i (answered on query, and put on change)."""

    TYPE: ClassVar[str] = "status"
    offset: Vec


@dataclass(frozen=True)
class Progress(Message):
    """World -> launcher, about twice a second."""

    TYPE: ClassVar[str] = "progress"
    step: Int
    steps: Int
    steps_per_second: Float


@dataclass(frozen=True)
class State(Message):
    """World -> a bridge (`formation bridge ros2`): the ground truth s(step) of every agent, in
    the scenario's order, the velocities v(step-1) applied to reach it (after `max_speed`) and
    each agent's (σ, θ). Sent only while a bridge listens, at most every STATE_PERIOD."""

    TYPE: ClassVar[str] = "state"
    step: Int
    s: Rows
    v: Rows
    agreed: Table  # (n, 2): σ, θ


@dataclass(frozen=True)
class Stop(Message):
    """World -> agent: the run is over (or aborted, with the reason)."""

    TYPE: ClassVar[str] = "stop"
    reason: Str


@dataclass(frozen=True)
class FaultRequest(Message):
    """`formation fault` -> world: inject a fault; its `at` counts from the world's next step."""

    TYPE: ClassVar[str] = "fault-request"
    fault: FaultTable


@dataclass(frozen=True)
class StopRequest(Message):
    """`formation stop` -> launcher: stop the run as Ctrl-C would (exit 130, `interrupted`)."""

    TYPE: ClassVar[str] = "stop-request"
    reason: Str


@dataclass(frozen=True)
class FaultNotice(Message):
    """World -> agents and launcher: fault `index` was added (a live one, with its absolute
    `at`), or started, or ended, at `step`."""

    TYPE: ClassVar[str] = "fault"
    index: Int
    phase: Str  # "added", "start" or "end"
    step: Int
    fault: FaultTable


# --- the launcher and `formation host` daemons (hosts/placement.py, hosts/daemon.py) ---


@dataclass(frozen=True)
class HostStart(Message):
    """Launcher -> host: start these agents of run `run` (the `restart`th time, 0 at first)
    from the resolved scenario's text, which must hash (SHA-256, hex) to `sha256`."""

    TYPE: ClassVar[str] = "host-start"
    MAX_PAYLOAD: ClassVar[int] = 1 << 20
    run: Str
    scenario: Str
    sha256: Str
    agents: Ids
    restart: Int
    mode: Str
    startup_timeout: Float
    log_level: Str  # the run's options, as the launcher's own agents get them (scenario.modes)
    command_max_age: Float
    stream: Str  # a live view's gRPC URL, "" for none
    law: Str = ""  # the scenario's control law, and the distribution and version that provide it
    law_dist: Str = ""
    law_version: Str = ""


@dataclass(frozen=True)
class HostCheck(Message):
    """Launcher -> host, before anything of run `run` starts: has it law `law` from
    distribution `law_dist` at `law_version`? Answered with a HostCheck of its own, or an
    error that names the law."""

    TYPE: ClassVar[str] = "host-check"
    run: Str
    law: Str
    law_dist: Str
    law_version: Str


@dataclass(frozen=True)
class HostSignal(Message):
    """Launcher -> host: send signal `signal` (SIGTERM, SIGKILL) to process `role` of `run`."""

    TYPE: ClassVar[str] = "host-signal"
    run: Str
    role: Str
    signal: Int


@dataclass(frozen=True)
class HostCollect(Message):
    """Launcher -> host: send the files of `run` (answered with `FileChunk`s); with
    `release` = 1, delete them from the host afterwards."""

    TYPE: ClassVar[str] = "host-collect"
    run: Str
    release: Int


@dataclass(frozen=True)
class ProcessState(Message):
    """Host -> launcher: one process of a run (a reply, or put on `host/<name>/exit` when it
    ends). `code` is its exit code (negative: killed by that signal) once `running` is 0."""

    TYPE: ClassVar[str] = "process-state"
    run: Str
    role: Str
    pid: Int
    running: Int
    code: Int
    stopped_by: Str  # "" or the signal the launcher asked for


FILE_CHUNK = 1 << 17  # bytes of file content per FileChunk: well within the links' bound (session.MAX_MESSAGE)


@dataclass(frozen=True)
class FileChunk(Message):
    """Host -> launcher: bytes [offset, offset + len(data)) of file `name` (`size` bytes)."""

    TYPE: ClassVar[str] = "file-chunk"
    MAX_PAYLOAD: ClassVar[int] = FILE_CHUNK + 4096
    run: Str
    name: Str
    offset: Int
    size: Int
    data: Bytes


TYPES: dict[str, type[Message]] = {
    cls.TYPE: cls for cls in (Sensing, Command, LawFailure, Round, Agreed, Evasion, Ack, Status, Progress, State, Stop,
                              StopRequest, FaultRequest, FaultNotice, HostStart, HostCheck, HostSignal, HostCollect,
                              ProcessState, FileChunk)
}


def _wire_fields(cls: type[Message]) -> tuple[tuple[str, str], ...]:
    """(name, kind) of each field `cls` adds to `Message`'s, as declared: the order of the
    map on the wire. TypeError for a field whose type names no wire kind."""
    hints = get_type_hints(cls, include_extras=True)
    header = {f.name for f in dataclasses.fields(Message)}
    out = []
    for f in dataclasses.fields(cls):
        if f.name in header:
            continue
        kinds = [m.name for m in getattr(hints[f.name], "__metadata__", ()) if isinstance(m, _Kind)]
        if len(kinds) != 1:
            raise TypeError(f"{cls.__name__}.{f.name}: a message field's type is one wire kind (Int, Vec, ...)")
        out.append((f.name, kinds[0]))
    return tuple(out)


_WIRE = {cls: _wire_fields(cls) for cls in TYPES.values()}  # class -> its fields' (name, kind), in wire order
_NAMES = {cls: tuple(name for name, _ in spec) for cls, spec in _WIRE.items()}


_LITTLE = sys.byteorder == "little"  # the wire's float64 are little-endian: a memoryview reads them as is
_F8 = np.dtype("<f8")


def _pack_array(kind: str, value):
    # tobytes() writes C order whatever the layout; only another dtype needs converting.
    a = value if type(value) is np.ndarray and value.dtype == _F8 else np.ascontiguousarray(value, dtype="<f8")
    rows, cols = (a.shape if a.ndim == 2 else (1, a.shape[0]) if kind == "vec" else (a.shape[0], 1))
    return [rows, cols, a.tobytes()]


def _pack_ids(value):
    return [int(x) for x in value]


def _pack_fault(value):
    return value.as_table()


def _packer(kind: str):
    """How a field of `kind` goes into the map; None: as it is."""
    if kind in ("rows", "vec", "floats", "table"):
        return lambda value: _pack_array(kind, value)
    return {"ids": _pack_ids, "fault": _pack_fault}.get(kind)


_PACKERS = {cls: tuple((name, _packer(kind)) for name, kind in _WIRE[cls]) for cls in TYPES.values()}


def encode(msg: Message) -> bytes:
    fields = msg.__dict__
    body = {"schema": SCHEMA_VERSION, "type": msg.TYPE, "sender": msg.sender, "seq": msg.seq, "t": msg.t}
    for name, pack in _PACKERS[type(msg)]:
        body[name] = fields[name] if pack is None else pack(fields[name])
    return msgpack.packb(body, use_bin_type=True)


# The world's hot path: every agent's Sensing of a step at once (`encode_sensings`).

_KEYS = {name: msgpack.packb(name)
         for name in ("schema", "type", "sender", "seq", "t", *_NAMES[Sensing], *_NAMES[Command])}
_HEADS: dict[tuple[int, int], bytes] = {}  # (rows, cols) -> what msgpack writes before the array's bytes
_IDS: dict[tuple[int, ...], bytes] = {}  # an id tuple, packed
# rel_obstacles and the fields after it, a Sensing's last: what an agent senses of the world
# (`kinematics.sense_around`), which `encode_sensings` writes last, as `encode` does.
_AROUND = _WIRE[Sensing][_NAMES[Sensing].index("rel_obstacles"):]
_STARTS: dict[type[Message], dict[str, bytes]] = {cls: {} for cls in (Sensing, Command)}  # class -> sender -> start
assert all(5 + len(_WIRE[cls]) <= 15 for cls in (Sensing, Command))  # a msgpack fixmap each


def _start(cls: type[Message], sender: str) -> bytes:
    """What `encode` writes of a `cls` message from `sender` up to the key "seq": the map's
    size, then schema, type and sender, in `encode`'s order."""
    got = _STARTS[cls].get(sender)
    if got is None:
        got = _STARTS[cls][sender] = b"".join((
            bytes((0x80 | (5 + len(_WIRE[cls])),)), _KEYS["schema"], msgpack.packb(SCHEMA_VERSION),
            _KEYS["type"], msgpack.packb(cls.TYPE), _KEYS["sender"], msgpack.packb(sender), _KEYS["seq"]))
    return got


def _array_head(rows: int, cols: int) -> bytes:
    head = _HEADS.get((rows, cols))
    if head is None:
        size = rows * cols * 8
        full = msgpack.packb([rows, cols, bytes(size)], use_bin_type=True)
        head = _HEADS[(rows, cols)] = full[: len(full) - size]
    return head


def _packed_array(kind: str, value) -> bytes:
    """`msgpack.packb(_pack_array(kind, value))`, its head from `_array_head`."""
    rows, cols, data = _pack_array(kind, value)
    return _array_head(rows, cols) + data


def _ids_packed(ids: tuple[int, ...]) -> bytes:
    got = _IDS.get(ids)
    if got is None:
        if len(_IDS) > 4096:  # proximity sets come and go
            _IDS.clear()
        got = _IDS[ids] = msgpack.packb(_pack_ids(ids))
    return got


def encode_sensings(sender: str, seq: int, t: float, step: int, neighbours: list[tuple[int, ...]],
                    rel_neighbours: np.ndarray, ends: list[int], proximity: list[int], rel_proximity: np.ndarray,
                    near_ends: list[int], around: list[tuple[np.ndarray, ...]]) -> list[bytes]:
    """The Sensing of every agent r of one step: for each r, the bytes of
    `encode(Sensing(sender, seq + r, t, step, neighbours[r], rel_neighbours[ends[r]:ends[r + 1]],
    tuple(proximity[a:b]), rel_proximity[a:b], *around[r]))` with a, b = near_ends[r],
    near_ends[r + 1]. Written from parts: what the messages share is packed once, each
    agent's rows are slices of one buffer, and an `around` that is the same object as the
    agent before's is not packed again. A few microseconds less per agent and step."""
    m = rel_neighbours.shape[1]
    row = 8 * m
    head = _start(Sensing, sender)
    when = b"".join((_KEYS["t"], msgpack.packb(t), _KEYS["step"], msgpack.packb(step), _KEYS["neighbours"]))
    nb = _pack_array("rows", rel_neighbours)[2]
    near = _pack_array("rows", rel_proximity)[2]
    k_rel_nb, k_prox, k_rel_prox = _KEYS["rel_neighbours"], _KEYS["proximity"], _KEYS["rel_proximity"]
    no_one_near = b"".join((k_prox, _ids_packed(()), k_rel_prox, _array_head(0, m)))
    out, last, last_packed = [], None, b""
    for r, seen in enumerate(around):
        if seen is not last:
            last, last_packed = seen, b"".join(_KEYS[name] + _packed_array(kind, a) for (name, kind), a in zip(_AROUND, seen))
        a0, a1 = ends[r], ends[r + 1]
        p0, p1 = near_ends[r], near_ends[r + 1]
        close = no_one_near if p0 == p1 else b"".join((
            k_prox, _ids_packed(tuple(proximity[p0:p1])), k_rel_prox, _array_head(p1 - p0, m), near[p0 * row: p1 * row]))
        out.append(b"".join((head, msgpack.packb(seq + r), when, _ids_packed(neighbours[r]),
                             k_rel_nb, _array_head(a1 - a0, m), nb[a0 * row: a1 * row], close, last_packed)))
    return out


_DOUBLE = struct.Struct(">d").pack


def _scalar(x) -> bytes:
    return b"\xcb" + _DOUBLE(x) if type(x) is float else msgpack.packb(x)  # a float as msgpack packs it


def encode_command(sender: str, seq: int, t: float, step: int, v: np.ndarray, sigma: float = 1.0,
                   theta: float = 0.0, evading: int = 0) -> bytes:
    """The bytes of `encode(Command(sender, seq, t, step, v, sigma, theta, evading))`,
    without building the message: an agent's hot path, once a step."""
    rows, cols, data = _pack_array("vec", v)
    k = _KEYS
    return b"".join((_start(Command, sender), msgpack.packb(seq), k["t"], _scalar(t), k["step"], msgpack.packb(step),
                     k["v"], _array_head(rows, cols), data, k["sigma"], _scalar(sigma), k["theta"], _scalar(theta),
                     k["evading"], msgpack.packb(evading)))


# One checker per field kind. `type(x) is int` is `isinstance(x, int) and not a bool`
# for what msgpack returns; the checks are those of the schema, written for speed (the
# decode is most of an agent's Python time per step).


def _int(raw, name: str, dim: int):
    if type(raw) is not int:
        raise WireError("type", f"{name}: expected an integer")
    return raw


def _float(raw, name: str, dim: int):
    if type(raw) is not float and type(raw) is not int:
        raise WireError("type", f"{name}: expected a number")
    if not math.isfinite(raw):
        raise WireError("non-finite", f"{name}: {raw}")
    return float(raw)


def _str(raw, name: str, dim: int):
    if type(raw) is not str:
        raise WireError("type", f"{name}: expected a string")
    return raw


def _ids(raw, name: str, dim: int):
    if type(raw) is not list:
        raise WireError("type", f"{name}: expected a list of integers")
    for x in raw:
        if type(x) is not int:
            raise WireError("type", f"{name}: expected a list of integers")
    return tuple(raw)




def _finite(data: bytes) -> bool:
    """Every float64 in `data` is finite. The sum of finite numbers is finite unless it
    overflows, and one NaN or infinity makes it non-finite: only then is each value
    looked at. A fraction of a microsecond, against several for `np.isfinite(a).all()`."""
    if not _LITTLE:
        return bool(np.isfinite(np.frombuffer(data, dtype="<f8")).all())
    values = memoryview(data).cast("d")
    return math.isfinite(sum(values)) or all(map(math.isfinite, values))


def _read_only(a: np.ndarray) -> np.ndarray:
    a.setflags(write=False)
    return a


# The empty arrays a message carries (no obstacle, no passage in range) are shared; like
# every decoded array they are read-only.
_EMPTY: dict[tuple[int, ...], np.ndarray] = {}


def _empty(shape: tuple[int, ...]) -> np.ndarray:
    a = _EMPTY.get(shape)
    if a is None:
        a = _EMPTY[shape] = _read_only(np.zeros(shape))
    return a


def _array_field(kind: str):
    """The checker of an array field of `kind`: "rows" (k, dim), "vec" (dim,), "floats"
    (k,), "table" (k, any). Its array is a read-only view of the payload's bytes (no copy)."""
    flat = kind in ("vec", "floats")

    def unpack(raw, name: str, dim: int):
        if type(raw) is not list or len(raw) != 3:
            raise WireError("type", f"{name}: expected [rows, cols, bytes]")
        rows, cols, data = raw
        if type(data) is not bytes or type(rows) is not int or type(cols) is not int or rows < 0 or cols < 0:
            raise WireError("type", f"{name}: expected [rows, cols, bytes]")
        want_cols = dim if kind in ("rows", "vec") else 1 if kind == "floats" else cols
        if cols != want_cols or (kind == "vec" and rows != 1) or len(data) != rows * cols * 8:
            raise WireError("shape", f"{name}: shape ({rows}, {cols}) with {len(data)} bytes, dim = {dim}")
        if not rows:
            return _empty((0,) if flat else (0, cols))
        if not _finite(data):
            raise WireError("non-finite", f"{name}: NaN or infinite value")
        a = np.frombuffer(data, dtype="<f8")
        if not _LITTLE:
            a = _read_only(a.astype(float))
        return a if flat else a.reshape(rows, cols)

    unpack.__name__ = f"_{kind}"
    return unpack


_rows, _vec, _floats, _table = (_array_field(kind) for kind in ("rows", "vec", "floats", "table"))


def _bytes(raw, name: str, dim: int):
    if type(raw) is not bytes:
        raise WireError("type", f"{name}: expected bytes")
    return raw


def _fault(raw, name: str, dim: int):
    try:
        return parse_fault(raw, name)
    except ScenarioError as exc:
        raise WireError("type", str(exc)) from None


_UNPACK = {"int": _int, "float": _float, "str": _str, "ids": _ids,
           "rows": _rows, "vec": _vec, "floats": _floats, "table": _table, "fault": _fault,
           "bytes": _bytes}
_FIELDS = {cls: frozenset({"schema", "type", "sender", "seq", "t", *_NAMES[cls]}) for cls in TYPES.values()}
_SPECS = {cls: tuple((name, _UNPACK[kind]) for name, kind in _WIRE[cls]) for cls in TYPES.values()}


_LIMITS: dict = {}  # `expect` -> (the classes, the largest payload they allow)


def _limits(expect) -> tuple[tuple[type[Message], ...], int]:
    got = _LIMITS.get(expect)
    if got is None:
        kinds = expect if isinstance(expect, tuple) else (expect,)
        got = _LIMITS[expect] = (kinds, max(getattr(k, "MAX_PAYLOAD", MAX_PAYLOAD) for k in kinds))
    return got


def decode(payload: bytes, expect: type[Message] | tuple[type[Message], ...], dim: int, sender: str | None = None) -> Message:
    """Decode and validate one message of type `expect` (or one of several) with arrays of
    dimension `dim`. `sender`, if given, is the only sender allowed on the key the message
    came from.
    """
    kinds, limit = _limits(expect)
    if len(payload) > limit:
        raise WireError("oversized", f"{len(payload)} bytes > {limit}")
    try:
        body = msgpack.unpackb(payload, raw=False, strict_map_key=True)
    except Exception as exc:  # msgpack raises several unrelated types on garbage
        raise WireError("not-msgpack", str(exc) or type(exc).__name__) from None
    if type(body) is not dict:
        raise WireError("not-msgpack", "top level is not a map")
    if body.get("schema") != SCHEMA_VERSION:
        raise WireError("schema", f"version {body.get('schema')!r}, expected {SCHEMA_VERSION}")
    type_name = body.get("type")
    cls = TYPES.get(type_name) if isinstance(type_name, str) else None
    if cls not in kinds:
        raise WireError("type", f"message type {body.get('type')!r}, expected {' or '.join(k.TYPE for k in kinds)}")
    if body.keys() != _FIELDS[cls]:
        raise WireError("type", f"fields {sorted(map(str, body))}, expected {sorted(_FIELDS[cls])}")
    if type(body["sender"]) is not str:
        raise WireError("type", "sender: expected a string")
    if sender is not None and body["sender"] != sender:
        raise WireError("sender", f"{body['sender']!r} on a key that belongs to {sender!r}")
    values = {"sender": body["sender"], "seq": _int(body["seq"], "seq", dim), "t": _float(body["t"], "t", dim)}
    for name, unpack in _SPECS[cls]:
        values[name] = unpack(body[name], name, dim)
    # Every field is checked above; a frozen dataclass's __init__ would only set them one
    # by one through object.__setattr__, a few microseconds per message.
    msg = object.__new__(cls)
    msg.__dict__.update(values)
    return msg
