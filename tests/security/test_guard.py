"""The session guard never ends the launcher, and never fails without a word: a link it
could not check is logged with its traceback and counted (`closed["errors"]`, which the
launcher copies into summary.json's `sessions_closed`), and the guard goes on."""

from __future__ import annotations

import logging
import threading
import types

from formation_swarm.security import guard
from formation_swarm.security.guard import SessionGuard


class _Router:
    """Enough of a router session for the guard: a link events listener it never calls."""

    def __init__(self):
        self.undeclared = False
        self.info = types.SimpleNamespace(declare_link_events_listener=lambda callback, history: self)

    def undeclare(self):
        self.undeclared = True


def test_a_check_that_raises_is_logged_counted_and_the_guard_goes_on(monkeypatch, caplog):
    checked: list[tuple[str, str, str]] = []
    second = threading.Event()

    def check(self, zid, src, dst):
        if zid == "bad":
            raise RuntimeError("a bug in the guard")
        checked.append((zid, src, dst))
        second.set()

    monkeypatch.setattr(SessionGuard, "check", check)
    router = _Router()
    caplog.set_level(logging.WARNING, logger=guard.log.name)
    g = SessionGuard(router, None, 1, {})
    try:
        g.events.put(("bad", "tcp/127.0.0.1:7447", "tcp/127.0.0.1:50000"))
        g.events.put(("good", "tcp/127.0.0.1:7447", "tcp/127.0.0.1:50001"))
        assert second.wait(10), "the guard stopped after the error"
    finally:
        g.close()
    assert not g.thread.is_alive() and router.undeclared
    assert checked == [("good", "tcp/127.0.0.1:7447", "tcp/127.0.0.1:50001")]
    assert g.closed == {"unix": 0, "zid": 0, "errors": 1}
    (record,) = [r for r in caplog.records if r.name == guard.log.name]
    assert record.levelno == logging.WARNING
    assert record.getMessage() == ("session guard: could not check the link of zid bad "
                                   "(tcp/127.0.0.1:7447 -> tcp/127.0.0.1:50000); its session stays open")
    assert record.exc_info is not None and record.exc_info[0] is RuntimeError  # with its traceback
    assert "a bug in the guard" in caplog.text


def test_a_check_that_cannot_read_the_sockets_is_counted_not_silent(monkeypatch, caplog):
    """The guard's own code failing (here: /proc/self/fd unreadable) counts the same way."""
    done = threading.Event()

    def no_fds():
        done.set()
        raise PermissionError(13, "Permission denied", "/proc/self/fd")
        yield  # a generator, as `_sockets` is

    monkeypatch.setattr(guard, "_sockets", no_fds)
    caplog.set_level(logging.WARNING, logger=guard.log.name)
    g = SessionGuard(_Router(), "/tmp/x.sock", 1, {})
    try:
        g.events.put(("intruder", "tcp/127.0.0.1:7447", "tcp/127.0.0.1:50002"))
        assert done.wait(10)
    finally:
        g.close()
    assert g.closed["errors"] == 1 and g.closed["zid"] == 0
    assert "could not check the link of zid intruder" in caplog.text
