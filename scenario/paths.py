"""Fields of a scenario by dotted path, as the sweep's axes and `formation run --set` name
them: `control.d`, `agent[2].start[0]`, `fault[0].probability`. A path names a field of the
scenario's TOML tables (`scenario.files.to_tables`); the changed tables are validated by
the scenario model like any file, so an unknown or bad field is refused naming it."""

from __future__ import annotations

import json
import re
import tomllib
from typing import Any

from formation_swarm.scenario.fields import ScenarioError

_STEP = re.compile(r"([A-Za-z_][A-Za-z0-9_]*)((?:\[\d+\])*)")


def parse_path(field: Any) -> tuple[str | int, ...]:
    """`fault[0].probability` -> ("fault", 0, "probability"); ValueError saying why not."""
    if not isinstance(field, str) or not field:
        raise ValueError(f"field: expected a dotted path such as \"control.d\", got {field!r}")
    out: list[str | int] = []
    for part in field.split("."):
        m = _STEP.fullmatch(part)
        if not m:
            raise ValueError(f"field {field!r}: {part!r} is not a name with optional [index]es")
        out.append(m.group(1))
        out += [int(k) for k in re.findall(r"\[(\d+)\]", m.group(2))]
    return tuple(out)


def _show(path: tuple[str | int, ...], upto: int) -> str:
    s = ""
    for step in path[:upto]:
        s += f"[{step}]" if isinstance(step, int) else (f".{step}" if s else step)
    return s


def set_field(tables: dict, path: tuple[str | int, ...], value: Any) -> None:
    """Set a field of the scenario's tables in place; ValueError naming what is missing.
    A new key in an existing table is set: the scenario model then refuses it if unknown."""
    cur: Any = tables
    for k, step in enumerate(path[:-1]):
        here = _show(path, k + 1)
        if isinstance(step, int):
            if not isinstance(cur, list):
                raise ValueError(f"{_show(path, k)} is not an array of tables")
            if step >= len(cur):
                raise ValueError(f"the scenario has no {here} (it has {len(cur)} [[{_show(path, k)}]] tables)")
        elif not isinstance(cur, dict) or step not in cur:
            raise ValueError(f"the scenario has no table {here}")
        cur = cur[step]
    last = path[-1]
    if isinstance(last, int):
        if not isinstance(cur, list) or last >= len(cur):
            raise ValueError(f"the scenario has no {_show(path, len(path))}")
        if isinstance(cur[last], dict):
            raise ValueError(f"{_show(path, len(path))} is a table, not a field")
        cur[last] = value
        return
    if not isinstance(cur, dict):
        raise ValueError(f"{_show(path, len(path) - 1)} is not a table")
    if isinstance(cur.get(last), (dict, list)) and (isinstance(cur.get(last), dict) or
                                                    (cur[last] and isinstance(cur[last][0], dict))):
        raise ValueError(f"{_show(path, len(path))} is a table, not a field")
    cur[last] = value


def plain(v: Any) -> Any:
    """tuples as lists (what tomllib gives), so that tables round-trip through the model."""
    if isinstance(v, dict):
        return {k: plain(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [plain(x) for x in v]
    return v


def parse_assignment(text: str) -> tuple[str, Any]:
    """`FIELD=VALUE` -> (FIELD, VALUE), VALUE read as a TOML value (`0.3`, `[1.0, 2.0]`,
    `true`, `"eq6"`), else taken as a string (`control.law=eq6`)."""
    field, sep, value = text.partition("=")
    field, value = field.strip(), value.strip()
    if not sep or not field:
        raise ValueError(f"expected FIELD=VALUE such as control.d=0.3, got {text!r}")
    parse_path(field)
    try:
        return field, tomllib.loads(f"v = {value}")["v"]
    except tomllib.TOMLDecodeError:
        return field, value


def with_fields(sc, assignments: list[tuple[str, Any]], where: str = "--set"):
    """The scenario `sc` with each (field, value) set, validated as a file is; ScenarioError
    in one line naming the field."""
    from formation_swarm.scenario.files import loads, tables_to_toml, to_tables

    tables = json.loads(json.dumps(plain(to_tables(sc))))
    for field, value in assignments:
        try:
            set_field(tables, parse_path(field), plain(value))
        except ValueError as exc:
            raise ScenarioError(f"{sc.source}: {where} {field}: {exc}") from None
    try:
        return loads(tables_to_toml(tables), sc.source)
    except ScenarioError as exc:
        raise ScenarioError(f"{exc} (after {where} {', '.join(f for f, _ in assignments)})") from None


def flatten(table: dict, prefix: str = "") -> list[tuple[str, Any]]:
    """A sweep spec's `[set]` table as (dotted path, value) pairs: `"control.d" = 0.3` and
    `[set.control] d = 0.3` say the same."""
    out: list[tuple[str, Any]] = []
    for k, v in table.items():
        path = f"{prefix}.{k}" if prefix else k
        out += flatten(v, path) if isinstance(v, dict) else [(path, v)]
    return out
