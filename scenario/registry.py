"""The control laws installed here: the entry points of group `formation_swarm.laws`
(docs/laws.md). A scenario names one (`[control] law = "NAME"`); `get` resolves the name
to a `Law`, once per process. The built-ins `eq6` and `eq7` are registered by this
project's own pyproject.toml and found the same way.

Only installed code: a scenario names an entry point, never a module, file or path.
"""

from __future__ import annotations

import functools
import importlib.metadata
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from types import MappingProxyType

import numpy as np

from formation_swarm.core import laws as core_laws
from formation_swarm.scenario.fields import ScenarioError, fail

GROUP = "formation_swarm.laws"
OWN_DISTRIBUTION = "formation-swarm"  # the built-ins' distribution


@dataclass(frozen=True)
class Law:
    name: str  # the entry-point name, as `[control] law` gives it
    fn: Callable  # law(x, c) -> v
    validate: Callable | None  # validate(params, dim), raising ValueError("key: reason")
    dist: str  # the distribution that provides it ("" if unknown)
    version: str
    summary: str  # the first line of its docstring
    control_fields: tuple[str, ...] = ()  # the [control] fields its c.params holds (the built-ins')

    @property
    def builtin(self) -> bool:
        return self.dist == OWN_DISTRIBUTION and self.fn.__module__ == core_laws.__name__


def _dist(ep: importlib.metadata.EntryPoint) -> tuple[str, str]:
    d = getattr(ep, "dist", None)
    return (d.metadata["Name"] or "", d.version or "") if d is not None else ("", "")


@functools.cache
def installed() -> dict[str, tuple[importlib.metadata.EntryPoint, ...]]:
    """Every entry point of the group, by name (two distributions may claim one name)."""
    out: dict[str, list] = {}
    for ep in importlib.metadata.entry_points(group=GROUP):
        out.setdefault(ep.name, []).append(ep)
    return {k: tuple(v) for k, v in sorted(out.items())}


def names() -> list[str]:
    return list(installed())


@functools.cache
def get(name: str) -> Law:
    """The installed law `name`; ScenarioError naming control.law when there is none (the
    installed laws listed), when two distributions claim it, or when it cannot be loaded."""
    eps = installed().get(name)
    if not eps:
        fail("control.law", f"no installed law {name!r}; installed: {', '.join(names()) or 'none'} "
                            f"(a law is an entry point of group {GROUP}, docs/laws.md)")
    if len({_dist(ep) for ep in eps}) > 1:
        fail("control.law", f"law {name!r} is provided by several distributions: "
                            f"{', '.join(sorted(d for d, _ in map(_dist, eps)))}")
    ep = eps[0]
    try:
        fn = ep.load()
    except Exception as exc:  # an import error in the user's package, named with the entry point
        fail("control.law", f"law {name!r} ({ep.value}) cannot be loaded: {type(exc).__name__}: {exc}")
    if not callable(fn):
        fail("control.law", f"law {name!r} ({ep.value}) is not callable")
    validate = getattr(fn, "validate", None)
    doc = (fn.__doc__ or "").strip().splitlines()
    dist, version = _dist(ep)
    return Law(name, fn, validate if callable(validate) else None, dist, version, doc[0] if doc else "",
               tuple(getattr(fn, "control_fields", ())))


def freeze_params(table, where: str = "control.params") -> Mapping:
    """[control.params] as a read-only mapping: numbers as floats, arrays of numbers as
    (nested) tuples of floats, so that two scenarios compare equal by value. ScenarioError
    naming the key for anything else."""
    if not isinstance(table, Mapping):
        fail(where, f"expected a table of numbers and arrays of numbers, got {table!r}")
    out = {}
    for k, v in table.items():
        if isinstance(v, (int, float)) and not isinstance(v, bool):
            out[k] = float(v)
            continue
        try:
            arr = np.array(v, dtype=float) if _numbers_only(v) else None
        except ValueError:  # ragged
            arr = None
        if arr is None or arr.ndim == 0:
            fail(f"{where}.{k}", f"expected a number or an array of numbers (rectangular), got {v!r}")
        out[k] = _tuples(arr.tolist())
    return MappingProxyType(out)


def _tuples(v):
    return tuple(_tuples(x) for x in v) if isinstance(v, list) else float(v)


def _numbers_only(v) -> bool:
    if isinstance(v, bool):
        return False
    if isinstance(v, (int, float)):
        return True
    return isinstance(v, (list, tuple)) and len(v) > 0 and all(_numbers_only(x) for x in v)


def law_view(params: Mapping) -> Mapping:
    """What the law gets as c.params: floats, and read-only float64 arrays for the arrays."""
    out = {}
    for k, v in params.items():
        if isinstance(v, tuple):
            v = np.array(v, dtype=float)
            v.flags.writeable = False
        out[k] = v
    return MappingProxyType(out)


def check_params(law: Law, params: Mapping, dim: int) -> None:
    """The law's own `validate(params, dim)`; its ValueError("key: reason") refuses the
    scenario naming control.params.<key> ([control].<key> for a built-in's own field)."""
    if law.validate is None:
        return
    try:
        law.validate(params, dim)
    except ValueError as exc:
        text = str(exc).strip()
        key, sep, reason = text.partition(":")
        key = key.strip()
        if sep and key.isidentifier():
            fail(f"control.{key}" if key in law.control_fields else f"control.params.{key}", reason.strip())
        fail("control.params", text or f"refused by law {law.name}")
    except Exception as exc:  # a validate that fails itself
        fail("control.params", f"law {law.name}'s validate raised {type(exc).__name__}: {exc}")


__all__ = ["GROUP", "Law", "ScenarioError", "check_params", "freeze_params", "get", "installed", "law_view", "names"]
