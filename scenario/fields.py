"""Typed readers for raw TOML values, and the error every scenario check raises.

Every reader names the field it reads (`where`), so a user reads `file: field: reason`.
"""

from __future__ import annotations

import math
from typing import Any, NoReturn


class ScenarioError(ValueError):
    """A scenario that cannot run; the message is `file: field: reason`."""


def fail(where: str, reason: str) -> NoReturn:
    raise ScenarioError(f"{where}: {reason}")


# --- typed readers for raw TOML values -------------------------------------------------


def check_keys(table: Any, where: str, required: set[str], optional: set[str]) -> dict:
    if not isinstance(table, dict):
        fail(where, f"expected a table, got {type(table).__name__}")
    for key in table:
        if key not in required | optional:
            allowed = ", ".join(sorted(required | optional))
            fail(f"{where}.{key}", f"unknown key (allowed: {allowed})")
    for key in sorted(required):
        if key not in table:
            fail(f"{where}.{key}", "missing")
    return table


def as_number(value: Any, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        fail(where, f"expected a number, got {value!r}")
    if not math.isfinite(value):
        fail(where, f"must be finite, got {value!r}")
    return float(value)


def as_positive(value: Any, where: str) -> float:
    x = as_number(value, where)
    if x <= 0:
        fail(where, f"must be positive, got {value!r}")
    return x


def as_integer(value: Any, where: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        fail(where, f"expected an integer, got {value!r}")
    return value


def as_choice(value: Any, where: str, choices: tuple[str, ...]) -> str:
    if value not in choices:
        fail(where, f"expected one of {', '.join(map(repr, choices))}, got {value!r}")
    return value


def as_vector(value: Any, where: str, dim: int) -> tuple[float, ...]:
    if not isinstance(value, list):
        fail(where, f"expected a list of {dim} numbers, got {value!r}")
    if len(value) != dim:
        fail(where, f"expected {dim} numbers (dim = {dim}), got {len(value)}")
    return tuple(as_number(x, f"{where}[{k}]") for k, x in enumerate(value))


def as_edges(value: Any, where: str) -> tuple[tuple[int, int], ...]:
    if not isinstance(value, list):
        fail(where, f"expected a list of [i, j] pairs, got {value!r}")
    out = []
    for k, edge in enumerate(value):
        if not isinstance(edge, list) or len(edge) != 2:
            fail(f"{where}[{k}]", f"expected a pair [i, j], got {edge!r}")
        i, j = (as_integer(x, f"{where}[{k}]") for x in edge)
        out.append((i, j))
    return tuple(out)



def as_bool(value: Any, where: str) -> bool:
    if not isinstance(value, bool):
        fail(where, f"expected true or false, got {value!r}")
    return value

