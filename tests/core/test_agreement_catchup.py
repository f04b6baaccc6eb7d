
"""Algorithm 1's instance lifecycle under faults, in the pure core (issue 30): a newer
instance started while an older one runs waits for it, a neighbour's newer result is
adopted, and the run's disagreement is measured and summarised per instance."""

import numpy as np
import pytest

from formation_swarm.core.agreement import algorithm1
from formation_swarm.core.consensus import MaxConsensus, newer
from formation_swarm.core.disagreement import Disagreement, agreement_bound, origins, realtime_bound, summarize
from formation_swarm.rundir.verdict import degraded_reasons

PATH = {1: (2,), 2: (1, 3), 3: (2,)}


def _agent(me, rounds=2):
    sent = []
    return MaxConsensus(me, PATH[me], rounds, lambda inst, r, v: sent.append((inst, r, v))), sent


def test_a_newer_instance_started_while_an_older_runs_waits_for_it_and_never_raises():
    c, sent = _agent(2)
    assert c.start(10, (1.0, 0.0)) is None
    assert c.start(11, (3.0, 0.0)) is None and c.current.id == 10 and c.queued == (11, (3.0, 0.0))
    assert c.take_queued() is None  # not while 10 runs
    for r in (1, 2):
        c.receive(10, r, 1, (2.0, 0.0))
        done = c.receive(10, r, 3, (1.0, 0.0))
    assert done == (2.0, 0.0) and c.latest == (10, (2.0, 0.0))
    assert c.take_queued() == (11, (3.0, 0.0))
    assert c.start(11, (3.0, 0.0)) is None and c.current.id == 11 and sent[-1] == (11, 1, (3.0, 0.0))
    assert c.start(9, (1.0, 0.0)) is None and c.current.id == 11  # older than the result held: over
    # An older one supersedes the current (as agents that hear of both do in real time).
    c, _ = _agent(2)
    c.start(20, (1.0, 0.0))
    assert c.start(19, (1.0, 0.0)) is None and c.current.id == 19 and 20 in c.dropped


def test_a_result_announced_by_a_neighbour_is_adopted_when_newer():
    c, _ = _agent(1)
    assert c.learn(10, (4.0, 0.0)) == (4.0, 0.0) and c.latest == (10, (4.0, 0.0))
    assert c.learn(10, (4.0, 0.0)) is None  # the same: nothing to do
    assert c.learn(9, (8.0, 0.0)) is None  # an older instance never supersedes a newer one
    assert c.learn(10, (5.0, 0.0)) == (5.0, 0.0)  # the same instance's larger max does
    assert newer((11, (1.0, 0.0)), (10, (5.0, 0.0)))  # a newer instance, even a regrow
    # The rounds of an instance already adopted (or older) are not joined afterwards.
    c.receive(10, 1, 2, (4.0, 0.0))
    c.receive(7, 1, 2, (4.0, 0.0))
    assert c.heard_of() == [] and not c.busy
    # While an instance runs an announcement waits, and is weighed when it ends.
    c.start(12, (1.0, 0.0))
    assert c.learn(13, (2.0, 0.0)) is None and c.pending == (13, (2.0, 0.0))
    c.receive(12, 1, 2, (1.0, 0.0))
    assert c.receive(12, 2, 2, (1.0, 0.0)) == (1.0, 0.0) and c.latest == (12, (1.0, 0.0))
    assert c.take_pending() == (13, (2.0, 0.0)) and c.latest == (13, (2.0, 0.0))


def test_announcements_carry_the_max_to_agents_cut_off_during_the_rounds():
    """The path 1-2-3 with 3 cut off during instance 5: 1 and 2 agree on 4; 3 keeps 1. Once
    the link heals, one announcement per hop brings 3 to the instance's result."""
    agents = {i: _agent(i)[0] for i in PATH}
    held = algorithm1({1: (1.0, 0.0), 2: (4.0, 0.0), 3: (1.0, 0.0)}, {1: (2,), 2: (1,), 3: ()}, 2)[-1]
    for i in (1, 2):
        agents[i].latest = (5, held[i])
    assert held[3] == (1.0, 0.0) and agents[3].latest is None
    hops = 0
    while any(a.latest != (5, (4.0, 0.0)) for a in agents.values()):
        hops += 1
        said = {i: a.latest for i, a in agents.items()}
        for i, a in agents.items():
            for j in PATH[i]:
                if said[j] is not None:
                    a.learn(*said[j])
    assert hops == 1


def test_disagreement_intervals_say_who_was_behind():
    d = Disagreement((1, 2, 3))
    up = np.ones(3, dtype=bool)
    old, new = [1.0, 0.0], [4.0, 0.0]
    for k in range(10):
        pairs = np.array([old if k < 2 else new, old if k < 2 else new, old if k < 6 else new])
        d.observe(k, pairs, up)
    d.observe(10, np.array([new, new, old]), np.array([True, True, False]))  # 3 died: not counted
    assert d.finish(10) == [{"from": 2, "to": 6, "steps": 4, "behind": [3]}]
    assert agreement_bound(50, 4) == 104


def test_the_summary_accounts_for_every_instance_and_a_long_disagreement_degrades_the_run():
    records = {1: [{"instance": 5, "started": True, "joined": 5, "ended": 5, "value": [4.0, 0.0], "missing": False}],
               2: [{"instance": 5, "joined": 5, "ended": 5, "value": [1.0, 0.0], "missing": True,
                    "adopted": {"step": 40, "value": [4.0, 0.0], "from": 1}}],
               3: []}
    intervals = [{"from": 6, "to": 40, "steps": 34, "behind": [2, 3]}]
    a = summarize((1, 2, 3), records, intervals, 20, 0.01)
    (inst,) = a["instances"]
    assert inst["started_by"] == [1] and inst["agreed"] == [4.0, 0.0]
    assert inst["in_time"] == [1] and inst["caught_up"] == {"2": 40} and inst["never"] == [3]
    assert inst["disagreement"] == [[6, 40]] and inst["disagreement_steps"] == 34
    assert a["longest"] == {"from": 6, "to": 40, "steps": 34, "t": 0.06, "agents": [2, 3],
                            "after_faults_steps": 34, "after_faults_seconds": 0.34}
    summary = {"status": "completed", "agreement": a}
    (reason,) = degraded_reasons(summary)
    assert "34 steps" in reason and "bound of 0.200 s" in reason
    assert degraded_reasons({"agreement": summarize((1, 2, 3), records, intervals, 40, 0.01)}) == []
    # A split the faults made is measured from when they ended (issue 35): a cut from step 0
    # to 30 leaves 10 steps, within the bound.
    cut = [{"fault": 0, "kind": "comm", "start": 0.0, "end": 0.30}]
    a = summarize((1, 2, 3), records, intervals, 20, 0.01, cut)
    assert a["longest"]["after_faults_steps"] == 10 and degraded_reasons({"agreement": a}) == []
    # Real time: the bound in seconds, P dt + diam (max_age + R ROUND_TIMEOUT).
    assert realtime_bound(250, 0.001, 4, 0.05, 4, 0.2) == pytest.approx(0.25 + 4 * (0.05 + 0.8))
    a = summarize((1, 2, 3), records, intervals, 20, 0.01, (), 0.5)
    assert a["bound_seconds"] == 0.5 and degraded_reasons({"agreement": a}) == []


def test_an_agent_that_missed_an_instance_for_a_newer_one_is_accounted_for_by_the_newer():
    """Under loss two agents may start an instance a few steps apart; one that never heard
    of the first took part in the second: superseded there, not left behind."""
    records = {1: [{"instance": 5, "started": True, "joined": 5, "ended": 5, "value": [4.0, 0.0], "missing": True}],
               2: [{"instance": 8, "started": True, "joined": 8, "ended": 8, "value": [4.0, 0.0], "missing": True}],
               3: [{"instance": 8, "joined": 8, "ended": 8, "value": [4.0, 0.0], "missing": False}]}
    first, second = summarize((1, 2, 3), records, [], 20, 0.01)["instances"]
    assert first["in_time"] == [1] and first["superseded"] == {"2": 8, "3": 8} and first["never"] == []
    assert second["in_time"] == [2, 3] and second["superseded"] == {} and second["never"] == [1]


def test_a_pair_is_traced_to_the_agent_whose_messages_brought_it():
    """Rounds of a made-up instance 9 sent as agent 3 (its real process took the pair only in
    round 2, back from agent 2): the origin is 3. An agent that later joins an instance
    with the pair it adopted is no origin."""
    lie = [1.0, 1.5707963267948966]
    records = {
        2: [{"instance": 9, "ended": 9, "value": lie, "from": 3, "from_round": 1}],
        3: [{"instance": 9, "ended": 9, "value": lie, "from": 2, "from_round": 2}],
        4: [{"instance": 9, "ended": 9, "value": lie, "from": 3, "from_round": 1}],
        1: [{"instance": 9, "ended": 9, "value": lie, "from": 2, "from_round": 2},
            {"instance": 40, "ended": 40, "value": lie, "from": None, "from_round": 0}],
        5: [{"instance": 7, "adopted": {"step": 12, "value": lie, "from": 4}}],
    }
    assert origins(tuple(lie), records) == [3]
    # An honest agent whose own proposal it was is its origin.
    assert origins((4.0, 0.0), {1: [{"instance": 5, "ended": 5, "value": [4.0, 0.0], "from": None}],
                                2: [{"instance": 5, "ended": 5, "value": [4.0, 0.0], "from": 1, "from_round": 1}]}) == [1]
