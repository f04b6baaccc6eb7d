"""Algorithm 1 in real time, where the agents are not in step: an agent that hears of an
instance after it has answered that step still takes part, and a round whose neighbour
never answers ends after ROUND_TIMEOUT even while sensing comes every step. (In a
500 Hz run of paper-fig6 three agents once held their commands for the last 4.5 s: a
neighbour already past the instance's step never joined, and the round's timeout was
only looked at when no sensing was waiting.)"""

import pytest

from formation_swarm.agents import protocol
from formation_swarm.bus import wire
from tests.agents.one_agent import LEFT, RIGHT, SC, make_agent, round_value as _round, sensing as _sensing


@pytest.fixture
def agent(request, tmp_path):
    a = make_agent(tmp_path, request.param)
    yield a
    a.rec.close()


def _step_commands(agent) -> list[int]:
    return [wire.decode(c, wire.Command, SC.run.dim, agent.name).step for c in agent.commands]


@pytest.mark.parametrize("agent", ["realtime"], indirect=True)
def test_in_real_time_an_agent_past_the_step_joins_and_the_instance_completes(agent):
    for k in range(6):
        agent.handle_sensing(_sensing(k))
    assert agent.last_step == 5 and not agent.consensus.busy
    agent.on_round(_round(LEFT, 3, 1))  # instance 3 started by a neighbour, heard at step 5
    assert agent.consensus.busy and agent.round_pub.sent[0].instance == 3
    for r in range(1, SC.agreement_rounds + 1):
        agent.on_round(_round(RIGHT, 3, r))
        if r > 1:
            agent.on_round(_round(LEFT, 3, r))
    assert not agent.consensus.busy and agent.disagreements == 0  # no round waited out
    assert agent.state.agreed == (2.4, 0.0)
    assert [m.round for m in agent.round_pub.sent] == list(range(1, SC.agreement_rounds + 1))


@pytest.mark.parametrize("agent", ["lockstep"], indirect=True)
def test_in_lockstep_only_the_step_it_answered_last_is_joined(agent):
    for k in range(6):
        agent.handle_sensing(_sensing(k))
    agent.on_round(_round(LEFT, 3, 1))  # lockstep never gets here: the world waits for step 3's agreement
    assert not agent.consensus.busy and agent.round_pub.sent == []
    agent.on_round(_round(LEFT, 5, 1))
    assert agent.consensus.busy and agent.round_pub.sent[0].instance == 5


@pytest.mark.parametrize("agent", ["realtime"], indirect=True)
def test_in_real_time_a_round_ends_after_its_timeout_while_sensing_keeps_coming(agent, monkeypatch):
    monkeypatch.setattr(protocol, "ROUND_TIMEOUT", 0.0)  # every round has waited long enough
    agent.handle_sensing(_sensing(0))
    agent.on_round(_round(LEFT, 0, 1))  # joined; its neighbours will never answer
    assert agent.consensus.busy
    k = 0
    while agent.consensus.busy and k < 100:
        k += 1
        agent.latest.offer(_sensing(k))  # sensing of every step, as in real time
        agent._turn()
    assert not agent.consensus.busy and k == SC.agreement_rounds
    assert agent.disagreements == 1  # said so: the neighbours' values never came
    # Held while the instance ran; then only the newest sensing is acted on, not every step missed.
    assert _step_commands(agent) == [0, k] and agent.last_step == k


@pytest.mark.parametrize("agent", ["realtime"], indirect=True)
def test_in_real_time_of_two_instances_started_at_once_the_older_supersedes_the_newer(agent):
    for k in range(6):
        agent.handle_sensing(_sensing(k))
    agent.on_round(_round(RIGHT, 5, 1))  # the right neighbour's instance, at step 5
    assert agent.consensus.current.id == 5
    agent.on_round(_round(LEFT, 4, 1, value=(3.2, 0.0)))  # the left one had started its own at step 4
    assert agent.consensus.current.id == 4 and agent.round_pub.sent[-1].instance == 4
    agent.on_round(_round(RIGHT, 5, 2))  # the newer instance is no longer heard
    for r in range(1, SC.agreement_rounds + 1):
        if r > 1:
            agent.on_round(_round(LEFT, 4, r, value=(3.2, 0.0)))
        agent.on_round(_round(RIGHT, 4, r, value=(3.2, 0.0)))
    assert not agent.consensus.busy and agent.disagreements == 0 and agent.state.agreed == (3.2, 0.0)
    agent.on_round(_round(RIGHT, 5, 3))  # a straggler of the superseded one: not joined again
    assert not agent.consensus.busy and 5 not in agent.consensus.heard_of()
    assert [m.instance for m in agent.round_pub.sent] == [5] + [4] * SC.agreement_rounds


@pytest.mark.parametrize("agent", ["realtime"], indirect=True)
def test_in_real_time_an_instance_begun_before_the_last_agreement_ended_is_not_joined_after_it(agent):
    for k in range(8):
        agent.handle_sensing(_sensing(k))
    agent.on_round(_round(LEFT, 6, 1))  # heard at step 7: joined late
    for r in range(1, SC.agreement_rounds + 1):
        if r > 1:
            agent.on_round(_round(LEFT, 6, r))
        agent.on_round(_round(RIGHT, 6, r))
    assert not agent.consensus.busy and agent.agreed_at == 7
    for k in (8, 9):
        agent.handle_sensing(_sensing(k))
    # Instance 7 began while 6 ran (its agents gave way to 6 when they heard of it): not joined now.
    agent.on_round(_round(RIGHT, 7, 1))
    assert not agent.consensus.busy and {m.instance for m in agent.round_pub.sent} == {6}
    agent.on_round(_round(RIGHT, 8, 1))  # one begun after it ended is
    assert agent.consensus.current.id == 8


@pytest.mark.parametrize("agent", ["realtime"], indirect=True)
def test_in_real_time_an_agent_that_skipped_an_instances_step_joins_it_rather_than_start_its_own(agent):
    for k in range(4):
        agent.handle_sensing(_sensing(k))
    agent.on_round(_round(LEFT, 5, 1, value=(1.0, 0.0)))  # heard while behind: joined when it reaches step 5 ...
    assert not agent.consensus.busy
    agent.handle_sensing(_sensing(8, passage=True))  # ... which it skips, sensing a passage itself
    assert agent.consensus.current.id == 5 and agent.round_pub.sent[0].instance == 5
    own = agent.proposal[1]
    assert own[0] > 1.0  # its own need (above its neighbour's), carried into instance 5
    for r in range(1, SC.agreement_rounds + 1):
        agent.on_round(_round(RIGHT, 5, r, value=own))
        if r > 1:
            agent.on_round(_round(LEFT, 5, r, value=own))
    assert not agent.consensus.busy and agent.disagreements == 0 and agent.state.agreed == own
    assert {m.instance for m in agent.round_pub.sent} == {5}
    assert _step_commands(agent) == [0, 1, 2, 3, 8]  # step 8's command waited for the agreement


@pytest.mark.parametrize("agent", ["realtime"], indirect=True)
def test_in_real_time_a_straggler_of_a_superseded_instance_does_not_stop_the_current_one(agent):
    for k in range(8):
        agent.handle_sensing(_sensing(k))
    agent.on_round(_round(LEFT, 6, 1))
    for r in range(1, SC.agreement_rounds + 1):
        if r > 1:
            agent.on_round(_round(LEFT, 6, r))
        agent.on_round(_round(RIGHT, 6, r))
    assert agent.agreed_at == 7
    for k in (8, 9):
        agent.handle_sensing(_sensing(k))
    agent.on_round(_round(RIGHT, 9, 1))
    assert agent.consensus.current.id == 9
    agent.on_round(_round(LEFT, 7, 1))  # begun while 6 ran, so 6 superseded it: older, but not joined
    assert agent.consensus.current.id == 9 and {m.instance for m in agent.round_pub.sent} == {6, 9}
