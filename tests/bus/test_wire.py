from dataclasses import dataclass

import msgpack
import numpy as np
import pytest

from formation_swarm.bus import keys, wire


def sensing(**kw):
    base = dict(sender="world", seq=7, t=0.1 + 0.2, step=300, neighbours=(1, 3),
                rel_neighbours=np.array([[1 / 3, -0.0], [5e-324, 1.7976931348623157e308]]),
                proximity=(4,), rel_proximity=np.array([[0.1, 0.2]]), rel_obstacles=np.zeros((0, 2)),
                rel_circles=np.array([[1.0, 2.0]]), circle_radii=np.array([0.25]), circle_velocities=np.array([[0.0, -1.0]]),
                passages=np.arange(8.0).reshape(1, 8))
    base.update(kw)
    return wire.Sensing(**base)


def test_roundtrip_is_bit_exact():
    msg = sensing()
    back = wire.decode(wire.encode(msg), wire.Sensing, 2, "world")
    assert back.t == msg.t and back.step == 300 and back.neighbours == (1, 3) and back.proximity == (4,)
    assert back.rel_neighbours.tobytes() == msg.rel_neighbours.tobytes()
    assert back.rel_obstacles.shape == (0, 2)
    assert back.circle_radii.tolist() == [0.25] and back.passages.tolist() == [list(range(8))]
    empty = wire.decode(wire.encode(sensing(circle_radii=np.zeros(0), passages=np.zeros((0, 8)))), wire.Sensing, 2)
    assert empty.circle_radii.shape == (0,) and empty.passages.shape == (0, 8)
    cmd = wire.Command("agent-2", 1, 0.5, 3, np.array([np.nextafter(1.0, 2.0), -3.0, 0.25]))
    assert wire.decode(wire.encode(cmd), wire.Command, 3).v.tobytes() == cmd.v.tobytes()


def test_decode_dispatches_on_type():
    stop = wire.encode(wire.Stop("world", 1, 2.0, "done"))
    assert isinstance(wire.decode(stop, (wire.Sensing, wire.Stop), 2, "world"), wire.Stop)
    with pytest.raises(wire.WireError) as e:
        wire.decode(stop, wire.Sensing, 2)
    assert e.value.kind == "type"


def _raw(**override):
    body = msgpack.unpackb(wire.encode(wire.Command("agent-2", 1, 0.5, 3, np.array([1.0, 2.0]))))
    body.update(override)
    return msgpack.packb(body, use_bin_type=True)


@pytest.mark.parametrize(
    "payload, kind",
    [
        (b"\xc1\x00garbage", "not-msgpack"),
        (msgpack.packb([1, 2, 3]), "not-msgpack"),
        (_raw(schema=wire.SCHEMA_VERSION + 1), "schema"),
        (_raw(sender="agent-3"), "sender"),
        (_raw(v=[1, 3, np.zeros(3).tobytes()]), "shape"),
        (_raw(v=[1, 2, b"\x00" * 8]), "shape"),
        (_raw(v=[1, 2, np.array([np.nan, 0.0]).tobytes()]), "non-finite"),
        (_raw(t=float("inf")), "non-finite"),
        (_raw(step="3"), "type"),
        (_raw(extra=1), "type"),
        (b"\x00" * (wire.MAX_PAYLOAD + 1), "oversized"),
    ],
)
def test_garbage_is_rejected_with_its_kind(payload, kind):
    with pytest.raises(wire.WireError) as e:
        wire.decode(payload, wire.Command, 2, "agent-2")
    assert e.value.kind == kind


def test_keys_name_one_agent_each_and_parse_back():
    assert keys.sensing("r1", 3) == "formation/r1/world/sense/3"
    assert keys.agent_of(keys.sensing("r1", 3)) == 3
    assert keys.agent_of(keys.command("r1", 12)) == 12
    assert keys.agent_of(keys.alive_agent("r1", 5)) == 5
    with pytest.raises(ValueError, match="run id"):
        keys.sensing("a/b", 1)


def test_a_fault_crosses_as_its_table_and_is_parsed_by_the_scenario_codec():
    from formation_swarm.scenario import Fault

    f = Fault("drop-link", at=1.5, duration=0.5, link=(2, 3), layer="comm", directed=True)
    payload = wire.encode(wire.FaultNotice("world", 4, 1.5, 0, "added", 1500, f))
    body = msgpack.unpackb(payload)
    assert isinstance(body["fault"], dict) and body["fault"]["link"] == [2, 3]  # a map, not JSON text
    assert wire.decode(payload, wire.FaultNotice, 2, "world").fault == f
    forever = Fault("kill", at=0.0, agent=4)  # no duration: to the end of the run
    assert wire.decode(wire.encode(wire.FaultRequest("x", 1, 0.0, forever)), wire.FaultRequest, 2).fault == forever


def test_a_fault_table_the_scenario_refuses_is_a_wire_error():
    from formation_swarm.scenario import Fault

    body = msgpack.unpackb(wire.encode(wire.FaultRequest("x", 1, 0.0, Fault("loss", 0.0, 1.0, probability=0.5))))
    body["fault"]["probability"] = 2.0
    with pytest.raises(wire.WireError, match="probability"):
        wire.decode(msgpack.packb(body), wire.FaultRequest, 2)


def test_the_worlds_batch_of_sensing_is_byte_for_byte_each_agents_own_encoding():
    rng = np.random.default_rng(3)
    m = 2
    nothing = (np.zeros((0, m)), np.zeros((0, m)), np.zeros(0), np.zeros((0, m)), np.zeros((0, 8)))
    some = (rng.normal(size=(2, m)), rng.normal(size=(1, m)), np.array([0.3]), rng.normal(size=(1, m)),
            rng.normal(size=(1, 8)))
    # 0 to 20 neighbours (20 rows: past msgpack's 8-bit bin length), sequence numbers and
    # steps across msgpack's integer widths, agents that sense obstacles and agents that do not.
    for n, seq, step in ((1, 0, 0), (6, 120, 255), (30, 70_000, 65_536), (4, 2**32 + 5, 2**31)):
        counts = rng.integers(0, 21, n)
        counts[0] = 0
        near_counts = rng.integers(0, 3, n)
        neighbours = [tuple(int(x) for x in rng.choice(100, c, replace=False)) for c in counts]
        rel_nb = rng.normal(size=(int(counts.sum()), m))
        proximity = [int(x) for x in rng.integers(1, 100, int(near_counts.sum()))]
        rel_near = rng.normal(size=(len(proximity), m))
        around = [some if r % 3 == 1 else nothing for r in range(n)]
        ends = [0, *np.cumsum(counts).tolist()]
        near_ends = [0, *np.cumsum(near_counts).tolist()]
        got = wire.encode_sensings("world", seq, 0.1 * step, step, neighbours, rel_nb, ends, proximity, rel_near,
                                   near_ends, around)
        assert len(got) == n
        for r in range(n):
            a, b = near_ends[r], near_ends[r + 1]
            want = wire.encode(wire.Sensing("world", seq + r, 0.1 * step, step, neighbours[r],
                                            rel_nb[ends[r]:ends[r + 1]], tuple(proximity[a:b]), rel_near[a:b],
                                            *around[r]))
            assert got[r] == want


def test_an_agents_command_is_byte_for_byte_its_encoded_message():
    for args in (("agent-2", 1, 0.5, 3, np.array([np.nextafter(1.0, 2.0), -3.0]), 1.0, 0.0, 0),
                 ("agent-17", 70_000, 1e-3 * 70_000, 2**32 + 1, np.array([0.25, -0.0, 5e-324]), 0.75, -1.5, 1),
                 ("agent-3", 5, 0.0, 0, [1, 2], 2, 0, 0)):  # a list and ints: packed as `encode` packs them
        assert wire.encode_command(*args) == wire.encode(wire.Command(*args))


def test_a_commands_bytes_are_pinned():
    """The map's keys in the order the fields are declared, a vec as [1, m, bytes]: the
    schema's bytes, which a refactor of the wire code must not move."""
    payload = wire.encode(wire.Command("agent-2", 1, 0.5, 3, np.array([1.0, -2.0]), 1.0, 0.0, 0))
    assert payload.hex() == (
        "8aa6736368656d6102a474797065a7636f6d6d616e64a673656e646572a76167656e742d32a373657101a174cb3fe00000"
        "00000000a47374657003a176930102c410000000000000f03f00000000000000c0a57369676d61cb3ff0000000000000a5"
        "7468657461cb0000000000000000a765766164696e6700")


def test_a_fields_type_gives_its_wire_kind():
    assert wire._WIRE[wire.Command] == (("step", "int"), ("v", "vec"), ("sigma", "float"), ("theta", "float"),
                                        ("evading", "int"))

    @dataclass(frozen=True)
    class Untyped(wire.Message):
        step: int  # no wire kind

    with pytest.raises(TypeError, match="Untyped.step"):
        wire._wire_fields(Untyped)
