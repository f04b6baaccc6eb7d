"""The benchmark is not part of the suite, but what it sends and the scenarios it
generates must stay valid as the wire format and the scenario file change, and its
fan-out floor must run the message pattern it claims."""

from pathlib import Path

from bench import rtt
from bench.scenarios import column_toml, circle_toml, write_circle
from bus import keys, wire
from scenario import loads
from core.reference import run_reference


def test_the_floor_sends_what_the_world_sends_each_agent_of_the_circle():
    sc = loads(circle_toml(6, 1.0))
    payloads = rtt.sensing_payloads(sc)
    assert sorted(payloads) == list(sc.ids)
    for i, raw in payloads.items():
        msg = wire.decode(raw, wire.Sensing, 2, "world")
        assert msg.neighbours == sc.out_neighbours(i)
        assert msg.rel_neighbours.shape == (len(sc.out_neighbours(i)), 2)
    assert wire.decode(rtt.command_payload(4, 2), wire.Command, 2, keys.sender_name(4)).v.shape == (2,)


def _gone(pid: int) -> bool:
    try:
        return "State:\tZ" in Path(f"/proc/{pid}/status").read_text()
    except FileNotFoundError:
        return True


def test_the_fanout_floor_gets_every_reply_decoded_and_stops_its_processes(tmp_path):
    path = write_circle(tmp_path, 2, 1.0)
    res = rtt.fanout(path, tmp_path / "floor", rounds=40, warmup=5, max_seconds=60.0)
    assert (res["n"], res["rounds"]) == (2, 40)
    assert res["replies_decoded"] == res["replies_expected"] == 45 * 2
    assert res["rate_hz"] > 0
    assert len(res["pids"]) == 3 and all(_gone(p) for p in res["pids"])  # two repliers and the sender
    assert not (tmp_path / "floor" / "secrets").exists()  # the run's credentials are removed


def test_generated_scenarios_are_valid_and_the_column_agrees_on_sigma_4():
    assert loads(circle_toml(10, 1.0)).n == 10
    path = loads(column_toml(10, "path"))
    ring = loads(column_toml(10, "ring"))
    assert (path.communication_diameter, ring.communication_diameter) == (9, 5)
    tr = run_reference(ring)
    gaps = tr.s[-1, 1:, 0] - tr.s[-1, :-1, 0]
    assert gaps.min() < 0.3  # sigma = 4 was agreed: the column shrinks from 1 m spacing towards 1 / 4
