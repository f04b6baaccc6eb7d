"""Algorithm 1 at one agent under faulty links (issue 30), without processes: an agent that
joins an older instance late and starts its own in the same step, a delayed round value in
lockstep, and the announcements that let an agent left behind catch up."""

import dataclasses
import time

import numpy as np
import pytest

from agents.node import Agent
from agents.record import AgentRecorder
from bus import keys, wire
from bus.faults import DelayLine
from core import step as agent_step
from scenario import Fault, load
from tests.conftest import SCENARIOS

SC = load(SCENARIOS / "algorithm1-path6.toml")  # communication graph: the path 1-2-...-6
ME, LEFT, RIGHT = 3, 2, 4


class _Sample:
    def __init__(self, key: str, payload: bytes):
        self.key_expr, self.payload, self.kind = key, self, None
        self._bytes = payload

    def to_bytes(self):
        return self._bytes


class _Pub:
    def __init__(self, cls):
        self.cls, self.sent = cls, []

    def put(self, payload):
        self.sent.append(wire.decode(payload, self.cls, SC.run.dim, keys.sender_name(ME)))


def _agent(tmp_path, mode="lockstep", faults=()):
    sc = dataclasses.replace(SC, faults=tuple(faults))
    a = Agent(sc, ME, "r", tmp_path, 5.0, mode=mode)
    a.rec = AgentRecorder(tmp_path / "a.rrd", "r", ME, SC.run.dim, a.params.neighbours, SC.run.dt)
    a.state = agent_step.initial_state(a.params, {j: SC.agent(j).offset for j in a.params.neighbours})
    a.commands = []
    a.cmd_line = DelayLine(a.commands.append)
    a.round_pub = _Pub(wire.Round)
    if hasattr(wire, "Agreed"):
        a.agreed_pub = _Pub(wire.Agreed)
    return a


def _sensing(step: int, passage: bool = False) -> bytes:
    none = np.zeros((0, SC.run.dim))
    nb = SC.agent_params(ME).neighbours
    passages = np.array([[0, 1.0, 0.0, 1.0, 0.0, 1.0, 1.0, 0.0]]) if passage else np.zeros((0, 8))
    return wire.encode(wire.Sensing("world", step + 1, step * SC.run.dt, step, nb, np.ones((len(nb), SC.run.dim)),
                                    (), none, none, none, np.zeros(0), none, passages))


def _round(sender: int, instance: int, round_: int, value=(2.0, 0.0)) -> _Sample:
    msg = wire.Round(keys.sender_name(sender), 1, instance * SC.run.dt, instance, round_, *value)
    return _Sample(keys.round_("r", sender), wire.encode(msg))


def test_an_agent_that_joins_an_older_instance_late_and_starts_its_own_in_that_step_goes_on(tmp_path):
    # A delay of one step on the link from the left neighbour: its round value of instance
    # 4 (begun at step 4) reaches this agent only with the sensing of step 5, in which the
    # agent senses a passage and starts instance 5 itself.
    delay = Fault(kind="delay", at=0.0, duration=5 * SC.run.dt, seconds=SC.run.dt, links=((ME, LEFT),))  # steps 0-4
    agent = _agent(tmp_path, faults=[delay])
    try:
        for k in range(5):
            agent.handle_sensing(_sensing(k))
        agent.on_round(_round(LEFT, 4, 1))  # held by the delay
        assert not agent.consensus.busy
        time.sleep(3 * SC.run.dt)
        agent.handle_sensing(_sensing(5, passage=True))
        assert agent.failure == [] and not agent.stop.is_set(), agent.failure
        assert agent.consensus.busy
        # Both instances are taken part in, the older first; the command of step 5 waits
        # for the one it started.
        for inst, value in ((4, (5.0, 0.0)), (5, (20.0, 0.0))):
            assert agent.consensus.current.id == inst and agent.withheld is not None
            for r in range(1, SC.agreement_rounds + 1):
                agent.on_round(_round(LEFT, inst, r, value=value))
                agent.on_round(_round(RIGHT, inst, r, value=value))
            assert agent.failure == []
        assert not agent.consensus.busy and agent.withheld is None
        assert [m.instance for m in agent.round_pub.sent if m.round == 1] == [4, 5]
        assert agent.state.agreed == (20.0, 0.0)
        assert [wire.decode(c, wire.Command, SC.run.dim, agent.name).step for c in agent.commands] == [0, 1, 2, 3, 4, 5]
    finally:
        agent.rec.close()
