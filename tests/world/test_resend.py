"""Lockstep sensing lost on the way (it is published drop-when-congested): the world sends
that step's sensing again to the agents it still waits for, and an agent that already
answered the step ignores the copy. The stop at the end is sent again, too, to each agent
whose liveliness token is still up."""

import json
import tempfile
import threading
from pathlib import Path

import numpy as np
import zenoh

from formation_swarm.agents.node import Agent
from formation_swarm.agents.record import AgentRecorder
from formation_swarm.bus import keys, wire
from formation_swarm.bus.linkfaults import DelayLine
from formation_swarm.core import step as agent_step
from formation_swarm.scenario import load
from formation_swarm.scenario.modes import RunOptions
from formation_swarm.world import lockstep, node
from formation_swarm.world.node import World
from tests.conftest import SCENARIOS


class Sample:
    def __init__(self, key: str, payload: bytes):
        self.key_expr, self.payload = key, self

    def to_bytes(self):
        return self.data


def _sample(key: str, payload: bytes) -> Sample:
    s = Sample(key, payload)
    s.data = payload
    return s


def _pubs(ids, answer, lose_first_to=None):
    """A publisher per agent that keeps each payload put (`puts`) and hands it to
    `answer(agent, payload)`, the agent's side, except the first one to `lose_first_to`,
    which never arrives. Returns (publishers, puts)."""
    puts = {i: [] for i in ids}

    class Pub:
        def __init__(self, i):
            self.i = i

        def put(self, payload):
            puts[self.i].append(payload)
            if not (self.i == lose_first_to and len(puts[self.i]) == 1):
                answer(self.i, payload)

    return {i: Pub(i) for i in ids}, puts


def _answer(world: World, i: int, payload: bytes) -> None:
    """Agent i's side: a command for the sensing it got, to the world's callback 10 ms later."""
    dim = world.sc.run.dim
    msg = wire.decode(payload, wire.Sensing, dim, "world")
    cmd = wire.encode(wire.Command(keys.sender_name(i), 1, msg.t, msg.step, np.zeros(dim)))
    threading.Timer(0.01, world.on_command, [_sample(keys.command("r", i), cmd)]).start()


def test_a_lost_sensing_message_is_sent_again_and_the_step_completes(monkeypatch):
    monkeypatch.setattr(lockstep, "RESEND_AFTER", 0.05)
    sc = load(SCENARIOS / "paper-fig4.toml")
    world = World(sc, "r", Path(tempfile.mkdtemp()), RunOptions())
    lost = sc.ids[2]

    world.pubs, puts = _pubs(sc.ids, lambda i, payload: _answer(world, i, payload), lose_first_to=lost)
    world.lockstep.begin(0)
    world.publish_sensing(0, sc.start)
    assert lockstep._wait_commands(world, 0)
    assert len(puts[lost]) == 2 and puts[lost][0] == puts[lost][1]  # the same message again
    assert all(len(puts[i]) == 1 for i in sc.ids if i != lost)
    assert world.resent == 1 and world.lockstep.got.all()


def test_real_time_sends_a_lost_step_0_again_before_the_clock_starts(monkeypatch):
    from formation_swarm.world import realtime

    monkeypatch.setattr(realtime, "RESEND_AFTER", 0.05)
    sc = load(SCENARIOS / "paper-fig4.toml")
    world = World(sc, "r", Path(tempfile.mkdtemp()), RunOptions(mode="realtime"))
    world.lockstep = latest = realtime.Latest(sc.ids, sc.run.dim, sc.run.steps)
    lost = sc.ids[2]

    world.pubs, puts = _pubs(sc.ids, lambda i, payload: _answer(world, i, payload), lose_first_to=lost)
    latest.sent[0] = 0.0
    world.publish_sensing(0, sc.start)
    realtime._first_answers(world, latest)
    assert (latest.step == 0).all()  # every agent answered step 0, the lost one from the copy
    assert len(puts[lost]) == 2 and puts[lost][0] == puts[lost][1] and world.resent == 1


def test_real_time_does_not_wait_for_an_agent_that_dies_before_it_answers_step_0():
    from formation_swarm.world import realtime

    sc = load(SCENARIOS / "paper-fig4.toml")
    world = World(sc, "r", Path(tempfile.mkdtemp()), RunOptions(mode="realtime", step_deadline=600.0))
    world.lockstep = latest = realtime.Latest(sc.ids, sc.run.dim, sc.run.steps)
    dead = sc.ids[1]

    def answer(i, payload):  # all answer but `dead`, whose token then goes
        if i == dead:
            threading.Timer(0.05, world.health.token_gone, [dead, 0]).start()
        else:
            _answer(world, i, payload)

    world.pubs, _ = _pubs(sc.ids, answer)
    latest.sent[0] = 0.0
    world.publish_sensing(0, sc.start)
    waiter = threading.Thread(target=realtime._first_answers, args=(world, latest), daemon=True)
    waiter.start()
    waiter.join(30.0)  # not the 600 s step deadline
    assert not waiter.is_alive()
    assert [i for i in sc.ids if latest.step[latest.row[i]] < 0] == [dead]


def test_an_agent_ignores_a_copy_of_the_step_it_answered(tmp_path):
    sc = load(SCENARIOS / "paper-fig4.toml")
    i = sc.ids[1]
    agent = Agent(sc, i, "r", tmp_path, 5.0)
    agent.rec = AgentRecorder(tmp_path / "a.rrd", "r", i, sc.run.dim, agent.params.neighbours, sc.run.dt)
    agent.state = agent_step.initial_state(agent.params, {j: sc.agent(j).offset for j in agent.params.neighbours})
    sent = []
    agent.cmd_line = DelayLine(sent.append)
    none = np.zeros((0, sc.run.dim))
    payload = wire.encode(wire.Sensing("world", 1, 0.0, 0, agent.params.neighbours,
                                       np.ones((len(agent.params.neighbours), sc.run.dim)), (), none, none, none,
                                       np.zeros(0), none, np.zeros((0, 8))))
    agent.handle_sensing(payload)
    agent.handle_sensing(payload)
    agent.rec.close()
    assert len(sent) == 1 and agent.last_step == 0
    assert agent.bad.counts == {}  # a copy is no bad message


class Token:  # a liveliness sample of an agent's token
    def __init__(self, agent: int, kind):
        self.key_expr, self.kind = keys.alive_agent("r", agent), kind


def _world_with_agents_up(sc, tmp_path) -> World:
    world = World(sc, "r", tmp_path, RunOptions())
    for i in sc.ids:
        world.on_alive(Token(i, zenoh.SampleKind.PUT))
    return world


def test_a_lost_stop_is_sent_again_until_the_agents_token_goes(monkeypatch, tmp_path):
    monkeypatch.setattr(node, "RESEND_AFTER", 0.05)
    sc = load(SCENARIOS / "paper-fig4.toml")
    world = _world_with_agents_up(sc, tmp_path)
    lost = sc.ids[3]

    def answer(i, payload):  # each agent exits on the stop: its token goes
        assert isinstance(wire.decode(payload, wire.Stop, sc.run.dim, "world"), wire.Stop)
        threading.Timer(0.01, world.on_alive, [Token(i, zenoh.SampleKind.DELETE)]).start()

    world.pubs, puts = _pubs(sc.ids, answer, lose_first_to=lost)
    world.finish()
    assert world.alive == set()
    assert len(puts[lost]) == 2 and puts[lost][0] == puts[lost][1]
    assert all(len(puts[i]) == 1 for i in sc.ids if i != lost)
    assert json.loads((tmp_path / "world.json").read_text())["stop_resent"] == 1


def test_the_world_stops_sending_the_stop_after_its_bound(monkeypatch, tmp_path):
    monkeypatch.setattr(node, "RESEND_AFTER", 0.05)
    monkeypatch.setattr(node, "STOP_RESEND_FOR", 0.3)
    sc = load(SCENARIOS / "paper-fig4.toml")
    world = _world_with_agents_up(sc, tmp_path)
    deaf = sc.ids[0]

    def answer(i, payload):  # `deaf` never exits; the others do on their first stop
        if i != deaf:
            world.on_alive(Token(i, zenoh.SampleKind.DELETE))

    world.pubs, puts = _pubs(sc.ids, answer)
    world.finish()  # returns: the launcher stops what is left
    assert world.alive == {deaf}
    assert 3 <= len(puts[deaf]) <= 8 and all(len(puts[i]) == 1 for i in sc.ids if i != deaf)
