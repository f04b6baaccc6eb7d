"""A lying neighbour, live (issue 35): a process holding agent 4's own credentials speaks as
agent 4 beside its real process while `hexagon-passage` runs in lockstep. Every follower
of the hexagon talks to the leader and its two ring neighbours, so with `[agreement]
tolerate = 1` each honest agent hears at most one liar among three or more neighbours.

- F = 1: the liar announces the largest σ the bounds accept with θ = π/2, sends it as
  every round value, and announces instance 10**15, before and during the passage. No
  honest agent takes its values or stalls, the formation still shrinks to the sensed
  σ = 2.5 before the walls and passes, and the summary names agent 4.
- F = 0, the paper's Algorithm 1: the far-future instance changes nothing (the bounds),
  the large σ is taken and the run ends degraded, naming agent 4 as whose value it was.
"""

import json

import numpy as np
import pytest
import zenoh

from formation_swarm.bus import access, keys, wire
from formation_swarm.bus.session import client_config
from formation_swarm.core.reference import run_reference
from formation_swarm.recording.read import read_trajectories
from formation_swarm.scenario import load
from tests.conftest import SCENARIOS, run_pids, run_scenario

LIAR = 4
HEXAGON = SCENARIOS / "hexagon-passage.toml"


def _session(run_dir, router, agent: int):
    cred = access.read_credential(access.credential_path(run_dir, f"agent-{agent}"))
    return zenoh.open(access.authenticate(client_config(router), cred, slot=0))


def _lie(tmp_path, launcher, attack, *extra: str) -> tuple:
    """hexagon-passage in lockstep with `extra` CLI arguments; `attack(pubs, sc, step)` is
    called at each step agent 1's sensing tells, `pubs` agent 4's round and announcement
    publishers under its own credentials. Returns (scenario, summary, run folder, exit code)."""
    sc = load(HEXAGON)
    run_dir = tmp_path / "run"
    lz = launcher(["run", str(HEXAGON), "--out", str(run_dir), *extra], run_dir)
    lz.wait_for(lambda: "world" in run_pids(run_dir), 60, "the run's processes")
    info = json.loads((run_dir / "run.json").read_text())
    rid, router = info["run_id"], info["router"]
    sessions = {i: _session(run_dir, router, i) for i in (1, LIAR)}
    pubs = {kind: sessions[LIAR].declare_publisher(key(rid, LIAR), congestion_control=zenoh.CongestionControl.BLOCK)
            for kind, key in (("round", keys.round_), ("agreed", keys.agreed))}
    steps: list[int] = []
    try:
        def on_sensing(sample):
            msg = wire.decode(sample.payload.to_bytes(), (wire.Sensing, wire.Stop), sc.run.dim, "world")
            if isinstance(msg, wire.Sensing):
                steps.append(msg.step)
                attack(pubs, sc, msg.step)

        sub = sessions[1].declare_subscriber(keys.sensing(rid, 1), on_sensing)
        out = lz.wait(240)
        del sub
    finally:
        pubs.clear()
        for s in sessions.values():
            s.close()
    assert len(steps) > 100, "the liar heard too few steps to lie in them"
    return sc, json.loads((run_dir / "summary.json").read_text()), run_dir, out


def _liar(sigma: float, every: int = 25):
    """Every `every` steps: rounds 1..R of an instance named by the next step with (σ, π/2),
    and announcements of that pair for that instance and for instance 10**15."""
    def attack(pubs, sc, step):
        if step % every:
            return
        t = (step + 1) * sc.run.dt
        name = keys.sender_name(LIAR)
        for r in range(1, sc.agreement_rounds + 1):
            pubs["round"].put(wire.encode(wire.Round(name, 10**6 + step * 10 + r, t, step + 1, r, sigma, np.pi / 2)))
        for instance in (step, 10**15):
            pubs["agreed"].put(wire.encode(wire.Agreed(name, 10**7 + step, step * sc.run.dt, step, instance,
                                                       sigma, np.pi / 2)))
    return attack


def test_with_f_1_no_honest_agent_takes_a_liars_values_and_the_hexagon_passes(tmp_path, launcher):
    sc = load(HEXAGON)
    sc, summary, run_dir, out = _lie(tmp_path, launcher, _liar(sc.sigma_max))
    assert out.returncode == 0, out.stderr[-2000:]
    assert summary["status"] == "completed", summary.get("degraded") or summary.get("failure")
    assert summary["steps"] == sc.run.steps  # nobody stalled
    pairs = summary["agreed_pairs"]
    assert all(p["legitimate"] for p in pairs), pairs
    assert all(p["theta"] == 0.0 and p["sigma"] <= 2.5 * (1 + 1e-9) for p in pairs), pairs
    shrunk = [p for p in pairs if p["sigma"] == pytest.approx(2.5)]
    assert shrunk and shrunk[0]["agents"] == list(sc.ids)  # every agent shrank, the liar's real process too
    # ... before the walls, and through: no collision, never inside a wall.
    assert summary["collisions"]["pairs"] == 0
    assert summary["inside_obstacle"]["steps"] == 0 and summary["min_obstacle_distance"]["value"] > 0
    s = read_trajectories(run_dir).s
    assert s[-1, :, 0].min() > 5.5  # all past the corridor's exit
    # The liar is named: its values were discarded, far more than any honest agent's (an
    # honest value is discarded too while fewer than F + 1 neighbours hold it yet).
    discarded = summary["faults"]["agreement_discarded"]
    assert max(discarded, key=discarded.get) == keys.sender_name(LIAR), discarded
    by_sender = summary["faults"]["agent_bad_messages"]["by_sender"]
    assert set(by_sender) == {keys.sender_name(LIAR)}  # the far-future instance: refused by the bounds


def test_with_f_0_a_far_future_instance_changes_nothing(tmp_path, launcher):
    """The paper's Algorithm 1 (tolerate = 0) on 1.5 s of the hexagon, before the passage:
    announcements of instance 10**15 (with the always-admissible (1, 0)) are refused by
    the bounds; the run is the unattacked in-process reference to the bit."""
    def attack(pubs, sc, step):
        if step % 25 == 0:
            pubs["agreed"].put(wire.encode(wire.Agreed(keys.sender_name(LIAR), 10**7 + step, step * sc.run.dt, step,
                                                       10**15, 1.0, 0.0)))

    sc, summary, run_dir, out = _lie(tmp_path, launcher, attack, "--set", "agreement.tolerate=0",
                                     "--set", "scenario.duration=1.5")
    assert out.returncode == 0, out.stderr[-2000:]
    assert summary["status"] == "completed", summary.get("degraded") or summary.get("failure")
    ref = load(HEXAGON)
    import dataclasses
    ref = dataclasses.replace(ref, run=dataclasses.replace(ref.run, duration=1.5),
                              agreement=dataclasses.replace(ref.agreement, tolerate=0))
    np.testing.assert_allclose(read_trajectories(run_dir).s, run_reference(ref).s, rtol=0, atol=1e-9)
    refused = summary["faults"]["agent_bad_messages"]["by_sender"][keys.sender_name(LIAR)]
    assert refused == {"window": refused["window"]} and refused["window"] > 0


def test_with_f_0_a_liars_large_sigma_is_taken_and_the_run_names_it(tmp_path, launcher):
    """σ_max shrinks the closest offsets to the collision distance: the formation collapses
    into the repulsion and blows apart (`unsafe`); the summary still names the lie."""
    sc = load(HEXAGON)
    sc, summary, run_dir, out = _lie(tmp_path, launcher, _liar(sc.sigma_max, every=50), "--set", "agreement.tolerate=0",
                                     "--set", "scenario.duration=1.0")
    assert summary["status"] in ("degraded", "unsafe"), summary.get("failure")
    assert out.returncode in (3, 4)
    forged = [p for p in summary["agreed_pairs"] if not p["legitimate"]]
    assert forged and all(p["origin"] == [LIAR] for p in forged), forged
    assert any(f"the value of agent(s) [{LIAR}]" in reason for reason in summary["degraded"])


@pytest.mark.parametrize("tolerate", [1, 0])
def test_a_silent_neighbour_stalls_nobody(tmp_path, tolerate):
    """With F = 1 and with the paper's F = 0, the liar goes silent (a partition of agent 4 on the communication layer, from the
    start, before and during the passage): each round waits ROUND_TIMEOUT for it and goes
    on; the other followers still have two or more neighbours that speak, so they agree on
    the sensed σ = 2.5 and every step is answered. With F = 0 the run equals the in-process
    reference, which models the cut links."""
    text = HEXAGON.read_text().replace("duration = 7.0", "duration = 2.0").replace(
        "tolerate = 1", f"tolerate = {tolerate}").replace(
        "[graph]", '[[fault]]\nkind = "partition"\nagents = [4]\nlayer = "comm"\nat = 0.0\nduration = 2.0\n\n[graph]')
    path = tmp_path / "silent.toml"
    path.write_text(text)
    run_dir = tmp_path / "run"
    out = run_scenario(path, run_dir)
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["status"] in ("completed", "degraded"), summary.get("failure")
    assert summary["steps"] == load(path).run.steps
    sigma = _sigma_at_end(run_dir)
    assert all(sigma[i] == 2.5 for i in (1, 2, 3, 5, 6, 7)), sigma
    if tolerate == 0:  # with F >= 1 the announcements, which the reference does not model, can spread a value too
        np.testing.assert_allclose(read_trajectories(run_dir).s, run_reference(load(path)).s, rtol=0, atol=1e-9)
    assert out.returncode in (0, 4)


def _sigma_at_end(run_dir) -> dict[int, float]:
    from formation_swarm.recording.read import read_scalars

    series = read_scalars(run_dir / "recording.rrd", "metrics/sigma")
    return {int(e.rsplit("_", 1)[1]): float(v[-1, 0]) for e, (_, v) in series.items()}
