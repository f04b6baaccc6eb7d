"""The receive-side link filter: lost, held and reproducible, for any kind of message."""

from formation_swarm.bus.linkfaults import LinkFilter
from formation_swarm.scenario import Fault


def test_no_faults_delivers_everything():
    f = LinkFilter(2, [], 0.001, seed=1)
    assert f.offer(3, 0, "m") == ["m"] and f.counts == {"lost": 0, "delayed": 0}


def test_a_dropped_comm_link_loses_messages_only_while_down_and_only_on_that_link():
    f = LinkFilter(2, [Fault("drop-link", at=0.01, duration=0.01, link=(2, 3), layer="comm")], 0.001, seed=1)
    assert f.offer(3, 9, "a") == ["a"]
    assert f.offer(3, 10, "b") == [] and f.offer(1, 10, "c") == ["c"]
    assert f.offer(3, 20, "d") == ["d"]
    assert f.counts["lost"] == 1


def test_directed_drop_loses_one_way_only():
    faults = [Fault("drop-link", at=0.0, duration=1.0, link=(2, 3), directed=True)]
    assert LinkFilter(2, faults, 0.1, 0).offer(3, 0, "x") == []
    assert LinkFilter(3, faults, 0.1, 0).offer(2, 0, "x") == ["x"]


def test_a_sensing_only_drop_leaves_the_bus_alone():
    f = LinkFilter(2, [Fault("drop-link", at=0.0, duration=1.0, link=(2, 3), layer="sensing")], 0.1, 0)
    assert f.offer(3, 0, "x") == ["x"]


def test_partition_cuts_across_only():
    faults = [Fault("partition", at=0.0, duration=1.0, agents=(4, 5))]
    f = LinkFilter(4, faults, 0.1, 0)
    assert f.offer(5, 0, "in") == ["in"] and f.offer(1, 0, "across") == []


def test_loss_is_reproducible_from_the_seed_and_near_its_probability():
    faults = [Fault("loss", at=0.0, duration=10.0, probability=0.3)]

    def pattern(seed):
        f = LinkFilter(2, faults, 0.001, seed)
        return [bool(f.offer(1, k, k)) for k in range(2000)]

    a = pattern(7)
    assert a == pattern(7) and a != pattern(8)
    assert 0.25 < 1 - sum(a) / len(a) < 0.35


def test_loss_on_chosen_links_only():
    f = LinkFilter(2, [Fault("loss", at=0.0, duration=10.0, probability=1.0, links=((1, 2),))], 0.001, 0)
    assert f.offer(1, 0, "x") == [] and f.offer(3, 0, "y") == ["y"]


def test_delay_holds_for_whole_steps_in_arrival_order():
    f = LinkFilter(2, [Fault("delay", at=0.0, duration=0.005, seconds=0.003)], 0.001, 0)
    assert f.offer(1, 0, "a") == [] and f.offer(3, 1, "b") == []
    assert f.release(2) == [] and f.release(3) == ["a"] and f.release(4) == ["b"]
    assert f.offer(1, 5, "c") == ["c"]  # the window is over
    assert f.counts["delayed"] == 2


def test_a_live_fault_added_later_applies_from_its_start():
    f = LinkFilter(2, [], 0.001, 0)
    f.add(Fault("drop-link", at=0.1, duration=0.1, link=(2, 1)))
    assert f.offer(1, 99, "x") == ["x"] and f.offer(1, 100, "y") == []
