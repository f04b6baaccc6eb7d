"""Who the world waits for: up, dead, killed and late agents, and the lockstep barrier."""

import numpy as np

from formation_swarm.bus import wire
from formation_swarm.world.health import AgentHealth
from formation_swarm.world.node import Lockstep


def _cmd(agent, step, v):
    return wire.Command(f"agent-{agent}", 1, 0.0, step, np.array(v, float))


def test_a_dead_agent_is_down_until_a_fresh_token():
    h = AgentHealth((1, 2, 3))
    h.token_gone(2, 10)
    assert h.up() == [1, 3] and h.late() == []
    h.token_back(2)  # during a step: up from the next one that begins
    assert h.up() == [1, 3]
    h.admit(50)
    assert h.up() == [1, 2, 3]
    assert h.counts["deaths"] == 1 and h.counts["rejoins"] == 1
    assert [t for _, t in h.take_events()] == [
        "agent 2 died at step 10 (its liveliness token is gone); it stops where it is",
        "agent 2 rejoined at step 50 (a fresh liveliness token)",
    ]
    assert h.take_events() == []


def test_a_killed_agent_stays_killed_when_its_token_goes_and_rejoins_on_a_new_one():
    h = AgentHealth((1, 2))
    h.killed(2, 100)
    h.token_gone(2, 103)
    assert h.down[2] == "killed" and h.counts["kills"] == 1 and h.counts["deaths"] == 1
    h.token_back(2)
    h.admit(900)
    assert h.up() == [1, 2]


def test_a_late_agent_is_not_waited_for_but_heard_and_resumes_when_it_answers():
    h = AgentHealth((1, 2))
    h.missed_deadline([2], 7, 0.5)
    assert h.up() == [1] and h.late() == [2]
    h.step_done(7, {1: True, 2: False})
    h.step_done(8, {1: True, 2: False})
    h.step_done(9, {1: True, 2: True})
    assert h.up() == [1, 2]
    assert h.counts == {"deaths": 0, "rejoins": 0, "deadline_misses": 1, "missed_commands": 2, "resumed": 1,
                        "kills": 0, "watchdog_stops": 0, "watchdog_resumes": 0, "watchdog_steps": 0}


def test_the_watchdog_stops_an_agent_with_a_too_old_command_until_a_fresh_one():
    h = AgentHealth((1, 2, 3))
    h.watchdog({2: 0.08}, [1, 3], 10, 0.05)
    h.watchdog({2: 0.1}, [1, 3], 11, 0.05)  # still stale: one stop, two stopped steps
    assert h.up() == [1, 3] and h.present() == [1, 2, 3] and h.late() == []
    h.watchdog({}, [1, 2, 3], 12, 0.05)
    assert h.up() == [1, 2, 3]
    assert {k: h.counts[f"watchdog_{k}"] for k in ("stops", "resumes", "steps")} == {"stops": 1, "resumes": 1, "steps": 2}
    assert [t for _, t in h.take_events()] == [
        "agent 2: its newest command answers sensing 0.08 s old at step 10 (more than 0.05 s): it stops where it is "
        "until a fresh command comes",
        "agent 2: a fresh command at step 12; it moves again",
    ]


def test_the_watchdog_leaves_dead_agents_dead():
    h = AgentHealth((1, 2))
    h.token_gone(2, 3)
    h.watchdog({}, [2], 4, 0.05)
    assert h.up() == [1] and h.present() == [1]


def test_lockstep_waits_for_expected_takes_accepted_and_zeroes_the_rest():
    ls = Lockstep((1, 2, 3), 2)
    ls.begin(4, expect=[1], accept=[1, 2])
    ls.offer(3, _cmd(3, 4, [9, 9]))  # not accepted: stale
    ls.offer(2, _cmd(2, 4, [2, 2]))
    assert not ls.complete.is_set()
    ls.offer(1, _cmd(1, 4, [1, 1]))
    assert ls.complete.is_set() and ls.stale == 1
    np.testing.assert_array_equal(ls.v, [[1, 1], [2, 2], [0, 0]])


def test_lockstep_with_nobody_up_completes_at_once_and_a_death_releases_the_wait():
    ls = Lockstep((1, 2), 2)
    ls.begin(0, expect=[], accept=[])
    assert ls.complete.is_set()
    ls.begin(1)
    ls.offer(1, _cmd(1, 1, [1, 0]))
    assert not ls.complete.is_set()
    ls.drop(2)
    assert ls.complete.is_set() and ls.received() == {1: True, 2: False}
