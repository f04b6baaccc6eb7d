"""The benchmark is not part of the suite, but what it sends and the scenarios it
generates must stay valid as the wire format and the scenario file change."""

from bench import rtt
from bench.scenarios import column_toml, circle_toml
from bus import wire
from scenario import loads
from core.reference import run_reference


def test_the_floor_sends_real_messages():
    assert wire.decode(rtt.sensing_payload(), wire.Sensing, 2, "world").step == 1
    assert wire.decode(rtt.command_payload(), wire.Command, 2).v.shape == (2,)


def test_generated_scenarios_are_valid_and_the_column_agrees_on_sigma_4():
    assert loads(circle_toml(10, 1.0)).n == 10
    path = loads(column_toml(10, "path"))
    ring = loads(column_toml(10, "ring"))
    assert (path.communication_diameter, ring.communication_diameter) == (9, 5)
    tr = run_reference(ring)
    gaps = tr.s[-1, 1:, 0] - tr.s[-1, :-1, 0]
    assert gaps.min() < 0.3  # sigma = 4 was agreed: the column shrinks from 1 m spacing towards 1 / 4
