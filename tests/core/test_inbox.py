"""What an agent keeps of its neighbours' rounds and notices (issue 29): only within a
window of its own step, a few per sender, and only (σ, θ) pairs within the bounds that
need no map (issue 35); the rest is refused and reported by sender. The world's map of
the pairs a passage implies is the judge's (`agreement.Pairs`)."""

import numpy as np
import pytest

from formation_swarm.core import agreement
from formation_swarm.core.consensus import MaxConsensus
from formation_swarm.core.inbox import FULL, PER_SENDER, WINDOW, NoticeBox, Window
from formation_swarm.core.kinematics import passage_rows
from formation_swarm.core.step import initial_state
from formation_swarm.scenario import load
from tests.conftest import SCENARIOS

SMALL = Window(2, 2)  # two steps behind and ahead


def _node(window=SMALL, sigma_max=float("inf"), neighbours=(1, 3), rounds=4):
    refused = []
    node = MaxConsensus(2, neighbours, rounds, lambda *a: None, window=window, sigma_max=sigma_max,
                        on_drop=lambda j, kind, why: refused.append((j, kind)))
    return node, refused


def test_rounds_outside_the_window_or_the_instances_rounds_are_refused_by_sender():
    node, refused = _node()
    node.at_step(100)
    for instance in (97, 10**12):  # behind by 3, far ahead
        assert node.receive(instance, 1, 3, (1.0, 0.0)) is None
    node.receive(101, 9, 1, (1.0, 0.0))  # an instance has rounds 1 to 4
    assert refused == [(3, WINDOW), (3, WINDOW), (1, WINDOW)] and node.heard_of() == []
    for instance in (98, 102):  # the window's edges
        node.receive(instance, 1, 3, (1.0, 0.0))
    assert node.heard_of() == [98, 102] and node.heard(102) and not node.heard(101)
    node.at_step(99, newest=101)  # ahead counts from the newest sensing heard
    node.receive(103, 1, 1, (1.0, 0.0))
    assert node.heard(103) and len(refused) == 3
    node.at_step(103)  # what falls behind, never joined, is pruned
    assert node.heard_of() == [102, 103] and node.oldest_heard(100, 200) == 102


def test_a_flood_inside_the_window_keeps_a_few_instances_per_sender():
    node, refused = _node(window=Window(1000, 1000))
    node.at_step(5000)
    for n in range(30_000):
        node.receive(5000 + n % 900, 1 + n % 4, 3, (1.0, 0.0))
    assert len(node.heard_of()) == PER_SENDER and len(node.inbox) <= PER_SENDER * 4
    # Refused: every value of a ninth instance or later (the first eight's are kept, or replaced).
    assert {kind for _, kind in refused} == {FULL} and len(refused) == sum(n % 900 >= PER_SENDER for n in range(30_000))
    node.receive(5001, 1, 1, (1.0, 0.0))  # the other neighbour is heard as before
    assert node.heard(5001)
    assert node.start(5000, (1.0, 0.0)) is None and node.busy  # the instance it joins still completes
    for r in range(1, 5):  # the flooder's own instance 5000 is one of those it may go on with
        node.receive(5000, r, 3, (1.0, 0.0))
        done = node.receive(5000, r, 1, (1.0, 0.0))
    assert done == (1.0, 0.0) and 5000 not in node.heard_of()


@pytest.mark.parametrize("value", [(12.0, 0.0), (0.5, 0.0), (2.0, 4.0), (float("nan"), 0.0), (2.0, float("inf"))])
def test_a_value_outside_the_bounds_is_refused_and_the_instance_goes_on_without_it(value):
    node, refused = _node(sigma_max=10.0, rounds=1)
    node.start(10, (1.0, 0.0))
    assert node.receive(10, 1, 3, value) is None
    assert refused == [(3, "agreement")]
    assert node.receive(10, 1, 1, (4.0, 0.0)) is None and node.expire() == (4.0, 0.0)


def test_a_sensed_value_no_passage_of_the_file_implies_is_taken():
    """No map in the agents: a σ 1 ppm off the file's (a noisy width) is max-consensus's."""
    node, refused = _node(rounds=1)
    node.start(10, (1.0, 0.0))
    node.receive(10, 1, 3, (3.99998, 0.0))
    assert node.receive(10, 1, 1, (4.0000001, 0.0)) == (4.0000001, 0.0) and refused == []


def test_the_pairs_tolerate_the_last_bits_of_sigma_only():
    pairs = agreement.Pairs({(1.0, 0.0): None, (2.4, 0.3): 0, (4.0, 0.0): 1})
    assert pairs.passage((2.4 * (1 + 1e-12), 0.3)) == 0 and pairs.passage((4.0, 0.0)) == 1
    for value in [(2.4 * (1 + 1e-6), 0.3), (2.4, 0.3 + 1e-12), (1.0, np.pi / 2), (float("nan"), 0.0), (3.0, 0.0)]:
        assert not pairs.allows(value), value
    with pytest.raises(KeyError):
        pairs.passage((1.0, 0.5))


@pytest.mark.parametrize("name", ["algorithm1-path6", "paper-fig6"])
def test_every_proposal_an_agent_can_make_is_one_of_the_scenarios_pairs(name):
    """`passage_proposal` with any agent's D, whatever subset of its neighbours' offsets
    it knows (a restarted agent may know only its own), gives a pair of the scenario's."""
    sc = load(SCENARIOS / f"{name}.toml")
    rows = passage_rows(sc.passages)
    seen = set()
    for i in sc.ids:
        p = sc.agent_params(i)
        offsets = {j: np.array(sc.agent(j).offset, float) for j in p.neighbours}
        for known in [offsets, {}]:
            D = initial_state(p, known, unknown=frozenset(set(p.neighbours) - set(known))).model.diameter
            for row in rows:
                rel = row.copy()
                rel[1:3] = row[3:5]  # the passage's centre 1 m ahead
                proposal, _ = agreement.passage_proposal(rel[None], D, p.d, {}, p.rule)
                assert sc.agreement_pairs.passage(proposal) == (None if proposal == (1.0, 0.0) else int(row[0]))
                seen.add(proposal)
    assert len(seen) > 1


def test_notices_wait_for_their_step_a_few_per_sender_and_the_latest_of_each_applies():
    box = NoticeBox()
    for step, evading in [(5, 1), (7, 0), (6, 1)]:
        box.put(1, step, (step, evading))
    box.put(3, 4, (4, 1))
    assert box.due(3) == {} and len(box) == 4
    assert box.due(6) == {1: (6, 1), 3: (4, 1)} and len(box) == 1
    for step in range(10, 10 + PER_SENDER - 1):
        box.put(1, step, (step, 1))
    assert box.full(1, 1000) and not box.full(1, 10) and not box.full(3, 1000)
    assert box.due(10**6) == {1: (10 + PER_SENDER - 2, 1)} and len(box) == 0


def test_a_window_before_the_first_step_holds_every_step():
    w = Window(2, 3)
    assert w.holds(10**15, -1) and w.holds(8, 10) and not w.holds(7, 10)
    assert w.holds(13, 10) and not w.holds(14, 10) and w.holds(16, 10, newest=13)
    with pytest.raises(ValueError, match="window"):
        Window(-1, 0)
