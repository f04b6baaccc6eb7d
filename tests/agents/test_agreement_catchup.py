"""Algorithm 1 at one agent under faulty links (issue 30), without processes: an agent that
joins an older instance late and starts its own in the same step, a delayed round value in
lockstep, and the announcements that let an agent left behind catch up."""

import time

import numpy as np

from formation_swarm.bus import keys, wire
from formation_swarm.scenario import Fault
from tests.agents.one_agent import (
    LEFT,
    ME,
    RIGHT,
    SC,
    Sample,
    make_agent as _agent,
    round_value as _round,
    sensing as _sensing,
)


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
        for inst, value in ((4, (2.4, 0.0)), (5, (4.0, 0.0))):
            assert agent.consensus.current.id == inst and agent.withheld is not None
            for r in range(1, SC.agreement_rounds + 1):
                agent.on_round(_round(LEFT, inst, r, value=value))
                agent.on_round(_round(RIGHT, inst, r, value=value))
            assert agent.failure == []
        assert not agent.consensus.busy and agent.withheld is None
        assert [m.instance for m in agent.round_pub.sent if m.round == 1] == [4, 5]
        assert agent.state.agreed == (4.0, 0.0)
        assert [wire.decode(c, wire.Command, SC.run.dim, agent.name).step for c in agent.commands] == [0, 1, 2, 3, 4, 5]
    finally:
        agent.rec.close()


def _agreed_msg(sender: int, step: int, instance: int, value) -> Sample:
    msg = wire.Agreed(keys.sender_name(sender), 1, step * SC.run.dt, step, instance, *value)
    return Sample(keys.agreed("r", sender), wire.encode(msg))


def test_an_agent_that_missed_an_instance_adopts_a_neighbours_result_from_its_next_step(tmp_path):
    agent = _agent(tmp_path)
    try:
        for k in range(4):
            agent.handle_sensing(_sensing(k))
        agent.on_agreed(_agreed_msg(LEFT, 3, 2, (4.0, 0.0)))  # instance 2, which this agent never heard of
        assert agent.state.agreed == (1.0, 0.0)  # not before its next step
        agent.handle_sensing(_sensing(4))
        assert agent.state.agreed == (4.0, 0.0) and not agent.consensus.busy
        cmd = wire.decode(agent.commands[-1], wire.Command, SC.run.dim, agent.name)
        assert (cmd.step, cmd.sigma) == (4, 4.0)
        # ... and passes it on at once, then every retry period.
        (said,) = agent.agreed_pub.sent
        assert (said.step, said.instance, said.sigma, said.theta) == (4, 2, 4.0, 0.0)
        assert agent.instances[2] == {"instance": 2, "adopted": {"step": 4, "value": [4.0, 0.0], "from": LEFT}}
        agent.on_agreed(_agreed_msg(RIGHT, 4, 1, (3.2, 0.0)))  # an older instance: not adopted
        agent.on_round(_round(RIGHT, 2, 1))  # a straggler of the adopted instance: not joined
        for k in range(5, agent.params.retry_steps + 1):
            agent.handle_sensing(_sensing(k))
        assert agent.state.agreed == (4.0, 0.0) and not agent.consensus.busy
        assert [m.step for m in agent.agreed_pub.sent] == [4, agent.params.retry_steps]
    finally:
        agent.rec.close()


def test_an_announcement_outside_the_bounds_is_refused_and_counted(tmp_path):
    agent = _agent(tmp_path)
    try:
        for k in range(4):
            agent.handle_sensing(_sensing(k))
        sigma_max = agent.params.rule.sigma_max
        agent.on_agreed(_agreed_msg(LEFT, 3, 2, (2.0 * sigma_max, 0.0)))  # shrunk offsets would collide
        agent.on_agreed(_agreed_msg(RIGHT, 3, 2, (1.0, 4.0)))  # |θ| > π
        agent.handle_sensing(_sensing(4))
        assert agent.state.agreed == (1.0, 0.0) and 2 not in agent.instances
        assert agent.bad.senders[keys.sender_name(LEFT)]["agreement"] == 1
        assert agent.bad.senders[keys.sender_name(RIGHT)]["agreement"] == 1
    finally:
        agent.rec.close()


def test_a_forged_far_future_instance_does_not_freeze_later_agreements(tmp_path):
    """Issue 35, item 2: an `Agreed` of instance 10**15 (with the always-allowed (1, 0))
    used to be adopted, settle every later instance and leave the agent's command withheld
    for good. It is refused; the next passage is agreed and every step is answered."""
    agent = _agent(tmp_path)
    try:
        for k in range(4):
            agent.handle_sensing(_sensing(k))
        agent.on_agreed(_agreed_msg(LEFT, 3, 10**15, (1.0, 0.0)))
        agent.on_agreed(_agreed_msg(RIGHT, 3, 4 + agent.window.ahead + 1, (1.0, 0.0)))  # later than its step
        agent.handle_sensing(_sensing(4))
        assert agent.consensus.latest is None
        assert agent.bad.senders[keys.sender_name(LEFT)]["window"] == 1
        assert agent.bad.senders[keys.sender_name(RIGHT)]["window"] == 1
        agent.handle_sensing(_sensing(5, passage=True))  # it starts instance 5 itself
        assert agent.consensus.busy and agent.withheld is not None
        for r in range(1, SC.agreement_rounds + 1):
            agent.on_round(_round(LEFT, 5, r, value=(4.0, 0.0)))
            agent.on_round(_round(RIGHT, 5, r, value=(4.0, 0.0)))
        assert not agent.consensus.busy and agent.withheld is None and agent.state.agreed == (4.0, 0.0)
        agent.handle_sensing(_sensing(6, passage=True))
        steps = [wire.decode(c, wire.Command, SC.run.dim, agent.name).step for c in agent.commands]
        assert steps == [0, 1, 2, 3, 4, 5, 6]
    finally:
        agent.rec.close()


def test_a_newer_smaller_result_does_not_undo_a_contraction_the_agent_still_needs(tmp_path):
    """Issue 35, item 3: max semantics. Inside the passage (it senses it), an announced newer
    instance's (1, 0), a regrow the other side of a partition agreed, used to replace the
    larger σ. Now the agent keeps max(announced, its own proposal); once it no longer
    needs the passage, a newer smaller result is taken."""
    agent = _agent(tmp_path)
    try:
        for k in range(4):
            agent.handle_sensing(_sensing(k))
        agent.handle_sensing(_sensing(4, passage=True))  # starts instance 4 with its own need
        need = agent.proposal[1]
        assert need[0] > 1.0 and agent.consensus.busy
        for r in range(1, SC.agreement_rounds + 1):
            agent.on_round(_round(LEFT, 4, r, value=need))
            agent.on_round(_round(RIGHT, 4, r, value=need))
        assert agent.state.agreed == need
        agent.handle_sensing(_sensing(5, passage=True))
        agent.on_agreed(_agreed_msg(RIGHT, 5, 5, (1.0, 0.0)))  # newer, smaller
        agent.handle_sensing(_sensing(6, passage=True))
        assert agent.state.agreed == need
        # Holding (5, need) it says so: the neighbour that regrew takes the larger value back.
        assert (agent.agreed_pub.sent[-1].instance, agent.agreed_pub.sent[-1].sigma) == (5, need[0])
    finally:
        agent.rec.close()


def test_in_lockstep_a_delayed_round_value_is_waited_for_not_lost(tmp_path, monkeypatch):
    from formation_swarm.agents import protocol
    monkeypatch.setattr(protocol, "ROUND_TIMEOUT", 0.0)  # only the delay's own hold is waited for
    delay = Fault(kind="delay", at=0.0, duration=1.0, seconds=0.01, links=((ME, LEFT),))
    agent = _agent(tmp_path, faults=[delay])
    try:
        for k in range(6):
            agent.handle_sensing(_sensing(k))
        for r in range(1, SC.agreement_rounds + 1):
            agent.on_round(_round(RIGHT, 5, r))
            agent.on_round(_round(LEFT, 5, r))  # each held 10 ms
        assert agent.consensus.busy
        deadline = time.monotonic() + 5.0
        while agent.consensus.busy and time.monotonic() < deadline:
            agent._turn()
        assert not agent.consensus.busy and agent.disagreements == 0, agent.consensus.finished[5].missing
        assert agent.state.agreed == (2.4, 0.0) and agent.links.counts["delayed"] == SC.agreement_rounds
    finally:
        agent.rec.close()


def test_the_announcement_crosses_the_wire_bit_exact():
    msg = wire.Agreed("agent-2", 7, 0.5, 500, 312, np.nextafter(4.0, 5.0), -0.25)
    assert wire.decode(wire.encode(msg), wire.Agreed, 2, "agent-2") == msg
