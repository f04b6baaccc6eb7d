"""Faults: the `[[fault]]` tables of a scenario and of a live request, one codec for both.

`parse_fault` turns a table into a `Fault`, `Fault.as_table` turns it back; the wire
(`bus.wire`) carries the table as a msgpack map and decodes it with `parse_fault`, so a
fault is parsed by this module only (docs/faults.md).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from formation_swarm.scenario.fields import (
    as_bool,
    as_choice,
    as_edges,
    as_integer,
    as_number,
    as_positive,
    check_keys,
    fail,
)

FAULT_KINDS = ("drop-link", "loss", "delay", "kill", "partition")
LAYERS = ("comm", "sensing", "both")
_FAULT_FIELDS = {
    "drop-link": ({"link"}, {"layer", "directed"}),
    "loss": ({"probability"}, {"links"}),
    "delay": ({"seconds"}, {"links", "commands"}),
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
    link: tuple[int, int] | tuple[()] = ()  # () for a kind that names no link
    layer: str = "both"
    directed: bool = False
    links: tuple[tuple[int, int], ...] = ()
    probability: float = 0.0
    seconds: float = 0.0
    agent: int = 0
    restart: bool = False
    agents: tuple[int, ...] = ()
    commands: bool = False  # delay: the agents' commands to the world are held `seconds` of wall time too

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



def parse_fault(t: Any, where: str) -> Fault:
    """One `[[fault]]` table (or a live fault request) into a `Fault`; types only."""
    if not isinstance(t, dict):
        fail(where, f"expected a table, got {type(t).__name__}")
    if "kind" not in t:
        fail(f"{where}.kind", "missing")
    kind = as_choice(t["kind"], f"{where}.kind", FAULT_KINDS)
    required, optional = _FAULT_FIELDS[kind]
    needs_duration = not (kind == "kill" and not t.get("restart", False))
    check_keys(t, where, {"kind", "at"} | required | ({"duration"} if needs_duration else set()),
                optional | {"duration"})
    at = as_number(t["at"], f"{where}.at")
    if at < 0:
        fail(f"{where}.at", f"must be >= 0, got {t['at']!r}")
    fields: dict = {"kind": kind, "at": at}
    if "duration" in t:
        fields["duration"] = as_positive(t["duration"], f"{where}.duration")
    if "link" in t:
        (fields["link"],) = as_edges([t["link"]], f"{where}.link")
    if "layer" in t:
        fields["layer"] = as_choice(t["layer"], f"{where}.layer", LAYERS)
    for name in ("directed", "restart", "commands"):
        if name in t:
            fields[name] = as_bool(t[name], f"{where}.{name}")
    if "links" in t:
        fields["links"] = as_edges(t["links"], f"{where}.links")
    if "probability" in t:
        p = as_number(t["probability"], f"{where}.probability")
        if not 0 <= p <= 1:
            fail(f"{where}.probability", f"must be in [0, 1], got {t['probability']!r}")
        fields["probability"] = p
    if "seconds" in t:
        fields["seconds"] = as_positive(t["seconds"], f"{where}.seconds")
    if "agent" in t:
        fields["agent"] = as_integer(t["agent"], f"{where}.agent")
    if "agents" in t:
        if not isinstance(t["agents"], list):
            fail(f"{where}.agents", f"expected a list of agent ids, got {t['agents']!r}")
        fields["agents"] = tuple(as_integer(x, f"{where}.agents[{k}]") for k, x in enumerate(t["agents"]))
    return Fault(**fields)


def parse_faults(raw: Any) -> tuple[Fault, ...]:
    if not isinstance(raw, list):
        fail("fault", "write each fault as a [[fault]] table")
    return tuple(parse_fault(t, f"fault[{k}]") for k, t in enumerate(raw))


def check_fault(f: Fault, where: str, ids: set[int]) -> None:
    """What a fault names must exist in the scenario (agent ids of `ids`)."""
    pairs = ([f.link] if f.link else []) + list(f.links)
    name = "link" if f.link else "links"
    for i, j in pairs:
        for x in (i, j):
            if x not in ids:
                fail(f"{where}.{name}", f"link [{i}, {j}] names unknown agent {x}")
        if i == j:
            fail(f"{where}.{name}", f"link [{i}, {j}] is a self-loop")
    if f.kind == "kill" and f.agent not in ids:
        fail(f"{where}.agent", f"no agent {f.agent}")
    if f.kind == "partition":
        if len(set(f.agents)) != len(f.agents):
            fail(f"{where}.agents", "duplicate id")
        for x in f.agents:
            if x not in ids:
                fail(f"{where}.agents", f"no agent {x}")
        if not 0 < len(f.agents) < len(ids):
            fail(f"{where}.agents", "a partition cuts a non-empty proper subset of the agents")


