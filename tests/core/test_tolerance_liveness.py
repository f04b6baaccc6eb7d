"""The price of `[agreement] tolerate = 1` (issue 35): how much later every follower holds the
passage's σ than with the paper's max, by the in-process reference. The numbers are the
ones docs/obstacles-and-agreement.md quotes; this test is where they come from."""

import dataclasses
from pathlib import Path

import pytest

from formation_swarm.core.reference import run_reference
from formation_swarm.scenario import load
from tests.conftest import SCENARIOS

DOC = Path(__file__).resolve().parents[2] / "docs" / "obstacles-and-agreement.md"


def shrink_times(name: str, tolerate: int, duration: float) -> tuple[float, float | None]:
    """(first follower, every follower) holding σ > 1, in s."""
    sc = load(SCENARIOS / f"{name}.toml")
    sc = dataclasses.replace(sc, run=dataclasses.replace(sc.run, dt=0.002, duration=duration),
                             agreement=dataclasses.replace(sc.agreement, tolerate=tolerate))
    tr = run_reference(sc)
    followers = [r for r, i in enumerate(sc.ids) if i != sc.leader.id]
    shrunk = tr.agreed[:, followers, 0] > 1.0
    every = shrunk.all(axis=1)
    return float(shrunk.any(axis=1).argmax() * sc.run.dt), (float(every.argmax() * sc.run.dt) if every.any() else None)


@pytest.mark.parametrize("name, duration", [("paper-fig6", 4.2), ("hexagon-passage", 2.0)])
def test_a_tolerated_liar_costs_this_much_liveness_as_the_docs_say(name, duration):
    first, every0 = shrink_times(name, 0, duration)
    first1, every1 = shrink_times(name, 1, duration)
    assert first1 == first and every0 == first  # F = 0: all at once; F = 1 the first as soon
    assert every1 is not None and every1 > every0
    row = f"| `{name}` |"
    (line,) = [ln for ln in DOC.read_text().splitlines() if ln.startswith(row)]
    assert line.endswith(f"| {first:.3f} s | {every0:.3f} s | {every1:.3f} s |"), (line, first, every0, every1)
