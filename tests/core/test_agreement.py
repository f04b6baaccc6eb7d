import numpy as np
import pytest

from formation_swarm.core import agreement
from formation_swarm.core.consensus import MaxConsensus


def test_rotate_is_R_theta_delta_eq10_without_the_mirror():
    np.testing.assert_allclose(agreement.rotate(np.array([[1.0, 0.0]]), np.pi / 2), [[0.0, 1.0]], atol=1e-15)
    np.testing.assert_allclose(agreement.rotate(np.array([1.0, 0.0, 2.0]), np.pi), [-1.0, 0.0, 2.0], atol=1e-15)


def test_proposal_fits_the_diameter_in_the_width_less_d_each_side():
    D = agreement.enclosing_diameter(np.array([[0.0, 0.0], [1.0, 1.0], [-1.0, 1.0]]))  # 2 sqrt 2
    ahead = np.array([[0, 3.0, 0.0, 1.0, 0.0, 2.0, 0.2 * 2 + np.sqrt(2) / 2, 0.3]])
    (sigma, theta), memory = agreement.passage_proposal(ahead, D, 0.2, {})
    assert sigma == pytest.approx(4.0) and theta == 0.3
    # out of range again after being seen ahead: still needed
    assert agreement.passage_proposal(np.zeros((0, 8)), D, 0.2, memory)[0][0] == pytest.approx(4.0)
    # seen behind, then out of range: passed for good
    behind = ahead.copy()
    behind[0, 1] = -1.0
    _, memory = agreement.passage_proposal(behind, D, 0.2, memory)
    value, memory = agreement.passage_proposal(np.zeros((0, 8)), D, 0.2, memory)
    assert value == (1.0, 0.0) and agreement.passed_any(memory)
    assert agreement.passage_proposal(behind, D, 0.2, memory)[0] == (1.0, 0.0)


def _passage(pid, along, width, rotation):
    """A passage row (`kinematics.passage_rows`, relative to the agent) `along` m ahead on +x."""
    return [pid, along, 0.0, 1.0, 0.0, 2.0, width, rotation]


OFFSETS = np.array([[0.0, 0.0], [1.0, 1.0], [-1.0, 1.0]])  # D = 2 sqrt 2
D_OFFSETS = agreement.enclosing_diameter(OFFSETS)


@pytest.mark.parametrize("rotation", [-0.5, 0.5])
def test_a_passage_rotation_of_either_sign_is_proposed(rotation):
    (sigma, theta), _ = agreement.passage_proposal(np.array([_passage(0, 3.0, 3.0, rotation)]), D_OFFSETS, 0.2, {})
    assert theta == rotation and sigma == pytest.approx(2 * np.sqrt(2) / 2.6)


def test_a_wide_passage_with_a_negative_rotation_still_turns_the_formation():
    # No scaling needed (sigma = 1): only the turn; a max over theta alone would keep 0.
    (sigma, theta), _ = agreement.passage_proposal(np.array([_passage(0, 3.0, 10.0, -0.5)]), D_OFFSETS, 0.2, {})
    assert (sigma, theta) == (1.0, -0.5)
    assert agreement.should_start((1.0, -0.5), (1.0, 0.0), 1, 250, False)


def test_of_two_passages_the_one_needing_the_larger_sigma_is_proposed_with_its_own_theta():
    # Passage 0 needs sigma 4 and turns by -0.5; passage 1 needs about 1.33 and turns by +0.3.
    narrow, wide = 0.4 + np.sqrt(2) / 2, 0.4 + 3 * np.sqrt(2) / 2
    rows = np.array([_passage(0, 3.0, narrow, -0.5), _passage(1, 2.0, wide, 0.3)])
    (sigma, theta), _ = agreement.passage_proposal(rows, D_OFFSETS, 0.2, {})
    assert sigma == pytest.approx(4.0) and theta == -0.5  # never (4, 0.3): no mix of the two
    (sigma, theta), _ = agreement.passage_proposal(rows[::-1].copy(), D_OFFSETS, 0.2, {})
    assert sigma == pytest.approx(4.0) and theta == -0.5  # the order of sensing does not matter


def test_the_agreed_pair_is_one_agents_proposal():
    values = {1: (1.0, 0.0), 2: (2.0, -0.5), 3: (1.5, 0.8), 4: (2.0, 0.25), 5: (1.0, -0.9)}
    result = agreement.algorithm1(values, _path(5), rounds=4)[-1]
    assert set(result.values()) == {(2.0, -0.5)}  # equal sigma: the larger turn |theta| wins
    # sigma 1 everywhere: a turn wins over none, of either sign
    assert agreement.algorithm1({1: (1.0, 0.0), 2: (1.0, -0.5)}, _path(2), 1)[-1] == {1: (1.0, -0.5), 2: (1.0, -0.5)}


def test_should_start_on_need_and_retries_regrow_only_after_a_pass():
    assert agreement.should_start((4.0, 0.0), (1.0, 0.0), 1, 250, False)
    assert not agreement.should_start((1.0, 0.0), (4.0, 0.0), 1000, 250, False)  # never saw a passage
    assert not agreement.should_start((1.0, 0.0), (4.0, 0.0), 100, 250, True)  # too soon
    assert agreement.should_start((1.0, 0.0), (4.0, 0.0), 250, 250, True)
    assert not agreement.should_start((4.0, 0.0), (4.0, 0.0), 9999, 250, True)


def _path(n):
    return {i: tuple(j for j in (i - 1, i + 1) if 1 <= j <= n) for i in range(1, n + 1)}


def test_algorithm1_agrees_after_exactly_the_diameter_on_a_path_proposition1():
    values = {i: (1.0, 0.0) for i in range(1, 7)}
    values[6] = (4.0, 0.5)
    history = agreement.algorithm1(values, _path(6), rounds=5)
    assert all(v == (4.0, 0.5) for v in history[5].values())
    assert history[4][1] == (1.0, 0.0)  # agent 1 is 5 hops from agent 6


def test_message_rounds_match_the_synchronous_algorithm_in_any_arrival_order():
    rng = np.random.default_rng(3)
    n, rounds = 6, 5
    values = {i: (float(rng.uniform(1, 5)), float(rng.uniform(0, 1))) for i in range(1, n + 1)}
    expected = agreement.algorithm1(values, _path(n), rounds)[-1]
    wire: list[tuple[int, int, int, tuple]] = []
    nodes = {i: MaxConsensus(i, _path(n)[i], rounds, lambda inst, r, v, i=i: wire.append((i, inst, r, v)))
             for i in range(1, n + 1)}
    results = {}
    order = list(range(1, n + 1))
    rng.shuffle(order)
    for i in order:
        done = nodes[i].start(17, values[i])
        if done:
            results[i] = done
        while wire:  # deliver in a shuffled order, each message to the sender's neighbours
            sender, inst, r, v = wire.pop(int(rng.integers(len(wire))))
            for j in _path(n)[sender]:
                if j not in order[: order.index(i) + 1]:
                    nodes[j].receive(inst, r, sender, v)  # not joined yet: kept
                    continue
                done = nodes[j].receive(inst, r, sender, v)
                if done:
                    results[j] = done
    assert results == expected
    assert all(len(nodes[i].finished[17].log) == rounds for i in nodes)


def test_consensus_rejects_zero_rounds_and_ignores_strangers():
    with pytest.raises(ValueError, match="rounds"):
        MaxConsensus(1, (2,), 0, lambda *a: None)
    node = MaxConsensus(1, (2,), 1, lambda *a: None)
    assert node.receive(5, 1, 9, (9.0, 9.0)) is None and node.heard_of() == []
    assert node.receive(5, 1, 2, (3.0, 0.0)) is None and node.heard_of() == [5]
    assert node.start(5, (1.0, 0.0)) == (3.0, 0.0)


@pytest.mark.parametrize("rotation", [0.5, -0.5])
def test_agreed_rotation_turns_the_formation_about_the_leader_eq10(tmp_path, rotation):
    from formation_swarm.core.reference import run_reference
    from formation_swarm.scenario import load
    from tests.conftest import SCENARIOS, variant

    path = variant(SCENARIOS / "paper-fig6.toml", tmp_path / "rot.toml", duration="4.0", width="3.0")
    text = path.read_text().replace("width = 3.0", f"width = 3.0\nrotation = {rotation}")
    path.write_text(text)
    sc = load(path)
    tr = run_reference(sc)
    # sigma = D / (3 - 2 d) = 2 sqrt 2 / 2.6; the followers sit at R(theta) δ / σ
    sigma = 2 * np.sqrt(2) / (3.0 - 2 * 0.2)
    want = agreement.rotate(sc.delta, rotation) / sigma
    got = tr.s[-1] - tr.s[-1, sc.index(1)]
    np.testing.assert_allclose(got, want, atol=0.02)


def test_an_expired_round_goes_on_without_the_missing_value_and_says_who_was_missing():
    sent = []
    node = MaxConsensus(2, (1, 3), 2, lambda inst, r, v: sent.append((inst, r, v)))
    node.start(7, (1.0, 0.0))
    assert node.receive(7, 1, 1, (3.0, 0.0)) is None  # agent 3's value never comes
    assert node.expire() is None  # round 1 ends with what came: max(1, 3)
    assert sent[-1] == (7, 2, (3.0, 0.0))
    node.receive(7, 2, 1, (3.0, 0.0))
    assert node.expire() == (3.0, 0.0)
    assert node.finished[7].missing == {1: (3,), 2: (3,)}


def test_what_a_neighbour_sent_of_an_instance_it_gave_up_for_an_older_one_is_not_heard_of():
    node = MaxConsensus(2, (1, 3), 2, lambda *a: None)
    node.receive(8, 1, 1, (2.0, 0.0))  # agent 1 started instance 8 ...
    node.receive(9, 1, 3, (2.0, 0.0))  # (agent 3 one of its own)
    assert node.heard_of() == [8, 9]
    node.receive(7, 1, 1, (3.0, 0.0))  # ... then gave it up for instance 7
    assert node.heard_of() == [7, 9]  # 8 will never go on; 9 may
    node.receive(7, 1, 3, (3.0, 0.0))
    assert node.heard_of() == [7]
    node.receive(10, 1, 1, (2.0, 0.0))  # a newer one after an older is a new instance
    assert node.heard_of() == [7, 10]
