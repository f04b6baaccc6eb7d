"""Agent 3 of `algorithm1-path6` (the path 1-2-...-6) without processes: its messages are
handed to it as zenoh would, its publishers keep what it sent, decoded. For the tests of
Algorithm 1 at one agent (real time, faulty links)."""

from __future__ import annotations

import dataclasses

import numpy as np

from formation_swarm.agents.node import Agent
from formation_swarm.agents.record import AgentRecorder
from formation_swarm.bus import keys, wire
from formation_swarm.bus.linkfaults import DelayLine
from formation_swarm.core import step as agent_step
from formation_swarm.scenario import load
from tests.conftest import SCENARIOS

SC = load(SCENARIOS / "algorithm1-path6.toml")  # communication graph: the path 1-2-...-6
ME, LEFT, RIGHT = 3, 2, 4


class Sample:
    """What a zenoh callback gets: the key and the payload's bytes."""

    def __init__(self, key: str, payload: bytes):
        self.key_expr, self.payload, self.kind = key, self, None
        self._bytes = payload

    def to_bytes(self):
        return self._bytes


class Pub:
    """A publisher that keeps each message it was given, decoded as `cls`."""

    def __init__(self, cls):
        self.cls, self.sent = cls, []

    def put(self, payload):
        self.sent.append(wire.decode(payload, self.cls, SC.run.dim, keys.sender_name(ME)))


def make_agent(tmp_path, mode: str = "lockstep", faults=()) -> Agent:
    """Agent ME as its process would set it up, recording to tmp_path; close `rec` after."""
    sc = dataclasses.replace(SC, faults=tuple(faults))
    a = Agent(sc, ME, "r", tmp_path, 5.0, mode=mode)
    a.rec = AgentRecorder(tmp_path / "a.rrd", "r", ME, SC.run.dim, a.params.neighbours, SC.run.dt)
    a.state = agent_step.initial_state(a.params, {j: SC.agent(j).offset for j in a.params.neighbours})
    a.commands = []
    a.cmd_line = DelayLine(a.commands.append)
    a.round_pub = Pub(wire.Round)
    a.agreed_pub = Pub(wire.Agreed)
    return a


def sensing(step: int, passage: bool = False) -> bytes:
    """Sensing of `step`; with `passage`, a narrow passage 1 m ahead (the agent would
    start an agreement of its own)."""
    none = np.zeros((0, SC.run.dim))
    nb = SC.agent_params(ME).neighbours
    passages = np.array([[0, 1.0, 0.0, 1.0, 0.0, 1.0, SC.passages[0].width, 0.0]]) if passage else np.zeros((0, 8))
    return wire.encode(wire.Sensing("world", step + 1, step * SC.run.dt, step, nb, np.ones((len(nb), SC.run.dim)),
                                    (), none, none, none, np.zeros(0), none, passages))


def round_value(sender: int, instance: int, round_: int, value=(2.4, 0.0)) -> Sample:
    """A neighbour's round value: one the scenario's passage implies (σ = 2 ||δ_j|| / (2.9 - 2d)),
    as any other is refused (`Scenario.agreement_pairs`)."""
    msg = wire.Round(keys.sender_name(sender), 1, instance * SC.run.dt, instance, round_, *value)
    return Sample(keys.round_("r", sender), wire.encode(msg))
