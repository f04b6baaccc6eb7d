"""The messages and keys between the launcher and `formation host` daemons."""

import pytest

from formation_swarm.bus import keys, wire


def test_host_messages_roundtrip():
    start = wire.HostStart("launcher", 1, 0.0, "r1", "[run]\n", "ab" * 32, (2, 3), 0, "lockstep", 60.0, "INFO", 0.05, "",
                           "linear", "formation-linear-law", "0.1.0")
    assert wire.decode(wire.encode(start), (wire.HostStart, wire.HostSignal, wire.HostCollect), 0, "launcher") == start
    check = wire.HostCheck("launcher", 2, 0.0, "r1", "linear", "formation-linear-law", "0.1.0")
    assert wire.decode(wire.encode(check), (wire.HostStart, wire.HostCheck), 0, "launcher") == check
    state = wire.ProcessState("host-a", 2, 0.0, "r1", "agent-2.r1", 4242, 0, -9, "SIGKILL")
    assert wire.decode(wire.encode(state), wire.ProcessState, 0, "host-a") == state


def test_only_a_file_chunk_may_exceed_64_kib():
    data = bytes(range(256)) * (wire.FILE_CHUNK // 256)
    chunk = wire.FileChunk("host-a", 3, 0.0, "r1", "agent_2.rrd", 0, len(data), data)
    payload = wire.encode(chunk)
    assert len(payload) > wire.MAX_PAYLOAD
    assert wire.decode(payload, wire.FileChunk, 0, "host-a").data == data
    with pytest.raises(wire.WireError) as e:
        wire.decode(payload, wire.ProcessState, 0, "host-a")
    assert e.value.kind == "oversized"


def test_a_file_chunk_must_carry_bytes():
    bad = wire.encode(wire.FileChunk("host-a", 3, 0.0, "r1", "agent_2.rrd", 0, 1, "x"))  # a str, not bytes
    with pytest.raises(wire.WireError, match="data: expected bytes"):
        wire.decode(bad, wire.FileChunk, 0)


def test_host_keys():
    assert keys.host_request("lab-2") == "formation/host/lab-2/request"
    assert keys.host_of(keys.host_alive("b_1")) == "b_1"
    assert keys.alive_launcher("r1") == "formation/r1/alive/launcher"
    for bad in ("", "a/b", "a*", "é", "a b", "$x"):
        with pytest.raises(ValueError, match="host name"):
            keys.host_request(bad)
