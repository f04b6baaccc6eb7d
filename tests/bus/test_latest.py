"""The real-time mailbox: the newest sample wins, a wait is bounded, a stop wakes it."""

import threading

from formation_swarm.bus.latest import LatestSample


def test_take_returns_the_newest_and_counts_the_overwritten():
    box = LatestSample()
    for k in range(3):
        box.offer(k)
    assert box.take(0.1) == 2 and box.overwritten == 2
    assert box.take(0.01) is None  # nothing new: no stale item is handed out twice


def test_wake_ends_a_wait_without_an_item():
    box = LatestSample()
    threading.Timer(0.05, box.wake).start()
    assert box.take(5.0) is None


def test_take_says_how_long_the_item_waited_in_the_slot(monkeypatch):
    from formation_swarm.bus import latest

    clock = iter([10.0, 10.25])
    monkeypatch.setattr(latest.time, "monotonic", lambda: next(clock))
    box = LatestSample()
    box.offer("sensing")  # arrives at 10.0
    assert box.take(0.0) == "sensing" and box.waited == 0.25  # taken at 10.25
