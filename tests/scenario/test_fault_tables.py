"""`[[fault]]` tables: parsed into `Fault`s, and every malformed one refused naming the field."""

import math

import pytest

from formation_swarm.scenario import ScenarioError, loads
from tests.conftest import SCENARIOS

GOOD = (SCENARIOS / "paper-fig4.toml").read_text()


def with_faults(*tables: str) -> str:
    return GOOD + "".join(f"\n[[fault]]\n{t}\n" for t in tables)


def test_each_kind_parses_with_its_fields():
    sc = loads(with_faults(
        'at = 2.0\nduration = 1.5\nkind = "drop-link"\nlink = [2, 3]\nlayer = "sensing"',
        'at = 0.5\nduration = 1.0\nkind = "loss"\nprobability = 0.25',
        'at = 0.5\nduration = 1.0\nkind = "delay"\nlinks = [[1, 2]]\nseconds = 0.01',
        'at = 3.0\nkind = "kill"\nagent = 4',
        'at = 3.0\nduration = 2.0\nkind = "kill"\nagent = 5\nrestart = true',
        'at = 1.0\nduration = 2.0\nkind = "partition"\nagents = [4, 5]',
    ))
    drop, loss, delay, kill, restart, part = sc.faults
    assert drop.link == (2, 3) and drop.layer == "sensing" and not drop.directed and drop.sensing and not drop.comm
    assert drop.end == 3.5
    assert loss.links == () and loss.probability == 0.25 and loss.comm and not loss.sensing
    assert delay.links == ((1, 2),) and delay.seconds == 0.01
    assert kill.agent == 4 and not kill.restart and math.isinf(kill.duration)
    assert restart.restart and restart.duration == 2.0
    assert part.agents == (4, 5) and part.layer == "both" and part.comm and part.sensing


def test_a_fault_round_trips_through_its_table():
    from formation_swarm.scenario import parse_fault

    sc = loads(with_faults('at = 2.0\nduration = 1.5\nkind = "drop-link"\nlink = [2, 3]\ndirected = true',
                           'at = 3.0\nkind = "kill"\nagent = 4'))
    for f in sc.faults:
        assert parse_fault(f.as_table(), "live") == f


@pytest.mark.parametrize(
    "table, message",
    [
        ('at = 1.0\nduration = 1.0\nkind = "flood"', r"fault\[0\]\.kind: expected one of"),
        ('at = 1.0\nduration = 1.0\nkind = "loss"\nprobability = 0.5\nlink = [1, 2]', r"fault\[0\]\.link: unknown key"),
        ('duration = 1.0\nkind = "loss"\nprobability = 0.5', r"fault\[0\]\.at: missing"),
        ('at = 1.0\nkind = "loss"\nprobability = 0.5', r"fault\[0\]\.duration: missing"),
        ('at = 1.0\nduration = 0\nkind = "loss"\nprobability = 0.5', r"fault\[0\]\.duration: must be positive"),
        ('at = -1.0\nduration = 1.0\nkind = "loss"\nprobability = 0.5', r"fault\[0\]\.at: must be >= 0"),
        ('at = nan\nduration = 1.0\nkind = "loss"\nprobability = 0.5', r"fault\[0\]\.at: must be finite"),
        ('at = 1.0\nduration = 1.0\nkind = "loss"\nprobability = 1.5', r"fault\[0\]\.probability: must be in \[0, 1\]"),
        ('at = 1.0\nduration = 1.0\nkind = "loss"\nprobability = "high"', r"fault\[0\]\.probability: expected a number"),
        ('at = 1.0\nduration = 1.0\nkind = "delay"\nseconds = -0.1', r"fault\[0\]\.seconds: must be positive"),
        ('at = 1.0\nduration = 1.0\nkind = "drop-link"\nlink = [2, 9]', r"fault\[0\]\.link: link \[2, 9\] names unknown agent 9"),
        ('at = 1.0\nduration = 1.0\nkind = "drop-link"\nlink = [2]', r"fault\[0\]\.link\[0\]: expected a pair"),
        ('at = 1.0\nduration = 1.0\nkind = "drop-link"\nlink = [2, 2]', r"fault\[0\]\.link: .*self-loop"),
        ('at = 1.0\nduration = 1.0\nkind = "drop-link"\nlink = [2, 3]\nlayer = "radio"', r"fault\[0\]\.layer: expected one of"),
        ('at = 1.0\nduration = 1.0\nkind = "drop-link"\nlink = [2, 3]\ndirected = 1', r"fault\[0\]\.directed: expected true or false"),
        ('at = 1.0\nduration = 1.0\nkind = "loss"\nprobability = 0.5\nlinks = [[1, 7]]', r"fault\[0\]\.links: link \[1, 7\] names unknown agent 7"),
        ('at = 1.0\nkind = "kill"\nagent = 8', r"fault\[0\]\.agent: no agent 8"),
        ('at = 1.0\nkind = "kill"\nagent = 2\nrestart = true', r"fault\[0\]\.duration: missing"),
        ('at = 1.0\nduration = 1.0\nkind = "partition"\nagents = [1, 2, 3, 4, 5]', r"fault\[0\]\.agents: .*proper subset"),
        ('at = 1.0\nduration = 1.0\nkind = "partition"\nagents = [4, 4]', r"fault\[0\]\.agents: duplicate id"),
        ('at = 1.0\nduration = 1.0\nkind = "partition"\nagents = 4', r"fault\[0\]\.agents: expected a list"),
    ],
)
def test_bad_fault_tables_are_refused_naming_the_field(table, message):
    with pytest.raises(ScenarioError, match=r"^x\.toml: " + message):
        loads(with_faults(table), "x.toml")


def test_the_second_bad_fault_is_named_by_its_index():
    good = 'at = 1.0\nduration = 1.0\nkind = "loss"\nprobability = 0.5'
    with pytest.raises(ScenarioError, match=r"^x\.toml: fault\[1\]\.kind: missing"):
        loads(with_faults(good, "at = 1.0"), "x.toml")


def test_fault_as_a_plain_table_is_refused():
    with pytest.raises(ScenarioError, match=r"^x\.toml: fault: write each fault as a \[\[fault\]\] table"):
        loads(GOOD + '\n[fault]\nat = 1.0\n', "x.toml")
