"""Presence per process (issue 29): a second liveliness token under an agent's key, held
by anyone with that agent's credentials, neither hides the death of the agent's process
nor blocks its restart."""

from formation_swarm.world.health import Presence


def test_a_second_token_neither_hides_a_death_nor_blocks_the_restart():
    p = Presence((1, 3))
    assert not p.put(3, "a")  # agent 3's process, before the run starts
    assert not p.put(1, "l")
    p.start()
    assert not p.put(3, "x")  # the insider's token, while 3 is present: counted, standing for nothing
    assert p.second_tokens == 1 and p.present() == {1, 3}
    assert p.delete(3, "a")  # 3's process goes: its death, though "x" is still there
    assert p.present() == {1}
    assert p.put(3, "b")  # the restart's token: back
    assert p.present() == {1, 3}
    assert not p.delete(3, "x")  # the insider's token going is no death of 3
    assert p.present() == {1, 3}
    assert p.delete(3, "b")


def test_a_token_seen_twice_is_one_token():
    p = Presence((2,))
    p.put(2, "a")
    p.start()
    assert not p.put(2, "a") and p.second_tokens == 0
    assert not p.delete(2, "zz")  # one it never saw
    assert p.delete(2, "a") and p.present() == set()


def test_a_second_token_before_the_run_starts_stands_for_nothing_either():
    """An insider racing the agent's own process to declare first: only one token stands."""
    p = Presence((4,))
    assert not p.put(4, "a")  # agent 4's process
    assert not p.put(4, "x")  # the insider's, while the world still gathers agents
    assert p.second_tokens == 1
    p.start()
    assert p.delete(4, "a")  # 4's process goes: its death, though "x" is still there
    assert p.present() == set()
    assert p.put(4, "b") and p.present() == {4}  # the restart is admitted
