"""Well-formed lies on an agent's own keys (issue 29, attacks 2 and 4), sent with that
agent's credentials while paper-fig4 runs in lockstep:

- a flood: 30,000 Algorithm 2 notices for step 10^15 on agent 1's evasion key and 30,000
  Algorithm 1 rounds, each of a new far-future instance, on agent 3's round key. Before,
  the receivers kept every one and rescanned them per message and per step: every agent
  missed its deadlines and the formation never converged (final error 4.97 m, 5.76 m);
- a made-up agreement: rounds 1 to L_G of an instance with (σ, θ) = (1, π/2), in a
  scenario with no passage, on agent 3's round key. Before issue 29, all five agents
  turned the formation by 90° and the world did not see it.

The flood changes nothing: the run equals the in-process reference, and the summary
counts what each receiver dropped, by sender. The made-up agreement is, since issue 35,
within the bounds that need no map (the agents hold no map of the passages): with the
paper's Algorithm 1 (`[agreement] tolerate = 0`) the agents take it, and the world, the
judge, ends the run `degraded`, naming agent 3 as whose value it was
(tests/swarm/test_liar.py runs the lie that `tolerate = 1` outvotes)."""

import json
import threading

import numpy as np
import zenoh

from formation_swarm.bus import access, keys, wire
from formation_swarm.bus.session import client_config
from formation_swarm.core.reference import run_reference
from formation_swarm.recording.read import read_trajectories
from formation_swarm.scenario import load
from tests.conftest import SCENARIOS, run_pids, variant

FLOOD = 30_000


def _session(run_dir, router, agent: int):
    cred = access.read_credential(access.credential_path(run_dir, f"agent-{agent}"))
    # One of the agent's own session slots: any other zid the router's session guard closes.
    return zenoh.open(access.authenticate(client_config(router), cred, slot=0))


def _publisher(session, key):
    return session.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK)


def _run_attacked(tmp_path, launcher, liar: tuple[int, ...], attack, *extra: str, clean: bool = True):
    """paper-fig4 for 2 s in lockstep; `attack(sessions, rid, sc, step)` is called with each
    step agent 1's sensing tells, `sessions` holding one session per agent of `liar`, each
    with that agent's credentials. Checks that the run equals the unattacked one."""
    path = variant(SCENARIOS / "paper-fig4.toml", tmp_path / "attacked.toml", duration="2.0")
    sc = load(path)
    run_dir = tmp_path / "run"
    lz = launcher(["run", str(path), "--out", str(run_dir), *extra], run_dir)
    lz.wait_for(lambda: "world" in run_pids(run_dir), 60, "the run's processes")  # its router is up
    info = json.loads((run_dir / "run.json").read_text())
    rid, router = info["run_id"], info["router"]
    steps: list[int] = []
    sessions = {i: _session(run_dir, router, i) for i in set(liar) | {1}}
    try:
        def on_sensing(sample):
            msg = wire.decode(sample.payload.to_bytes(), (wire.Sensing, wire.Stop), sc.run.dim, "world")
            if isinstance(msg, wire.Sensing):
                steps.append(msg.step)
                attack(sessions, rid, sc, msg.step)

        sub = sessions[1].declare_subscriber(keys.sensing(rid, 1), on_sensing)
        out = lz.wait(180)
        del sub
    finally:
        for s in sessions.values():
            s.close()
    assert len(steps) > 100, "the attacker heard too few steps to attack them"
    summary = json.loads((run_dir / "summary.json").read_text())
    if not clean:
        return sc, summary, out
    assert out.returncode == 0, out.stderr[-2000:]
    assert summary["status"] == "completed", summary.get("degraded") or summary.get("failure")
    # Nothing reached the algorithm: the run is the unattacked one, to the bit (lockstep),
    # converged, and no agent missed a deadline.
    np.testing.assert_allclose(read_trajectories(run_dir).s, run_reference(sc).s, rtol=0, atol=1e-9)
    assert summary["final_formation_error"] <= summary["formation_error_band"]
    assert summary["convergence_time"] is not None
    assert summary["faults"]["deadline_misses"] == 0 and summary["faults"]["missed_commands"] == 0
    return sc, summary


def test_a_flood_of_well_formed_notices_and_rounds_is_dropped_and_counted_per_sender(tmp_path, launcher):
    # Encoded before the run, so that the flood goes out in a fraction of it (the took 0.4 s).
    notices = [wire.encode(wire.Evasion("agent-1", 10**6 + n, 0.0, 10**15, 1)) for n in range(FLOOD)]
    rounds = [wire.encode(wire.Round("agent-3", 10**6 + n, 0.0, 10**12 + n, 1, 1.0, 0.0)) for n in range(FLOOD)]
    sent = {"notices": 0, "rounds": 0}
    started = {"notices": threading.Event(), "rounds": threading.Event()}
    done = threading.Event()

    def attack(sessions, rid, sc, step):
        # The two attacks, 30,000 each, as two bursts: the notices at step 20, the
        # rounds at step 600 once the receivers have read the first.
        kind = "notices" if 20 <= step < 600 else "rounds" if step >= 600 else None
        if kind is None or started[kind].is_set():
            return
        started[kind].set()

        def send():  # off the callback's thread: the watcher keeps hearing steps
            if kind == "notices":
                on_1 = _publisher(sessions[1], keys.evasion(rid, 1))
                for notice in notices:
                    on_1.put(notice)
                    sent["notices"] += 1
            else:
                on_3 = _publisher(sessions[3], keys.round_(rid, 3))
                for round_ in rounds:
                    on_3.put(round_)
                    sent["rounds"] += 1
                done.set()

        threading.Thread(target=send, daemon=True).start()

    # Every message of the flood is still read and dropped, about 15 µs of Python each
    # beside zenoh's own: each receiver spends a second or more on the burst, with five
    # agents on 2 cores. The step deadline is not what this test measures.
    sc, summary = _run_attacked(tmp_path, launcher, (1, 3), attack, "--step-deadline", "10")
    assert done.is_set() and sent == {"notices": FLOOD, "rounds": FLOOD}
    by_sender = summary["faults"]["agent_bad_messages"]["by_sender"]
    # Every agent that senses agent 1 dropped every notice, each communication neighbour of 3 every round.
    assert by_sender == {"agent-1": {"window": FLOOD * len(sc.in_neighbours(1))},
                         "agent-3": {"window": FLOOD * len(sc.comm_neighbours(3))}}
    assert [p["sigma"] for p in summary["agreed_pairs"]] == [1.0]


def test_an_agreement_no_passage_implies_ends_the_run_degraded_naming_its_sender(tmp_path, launcher):
    forged: list[int] = []
    pubs: dict = {}

    def attack(sessions, rid, sc, step):
        if not pubs:
            pubs[3] = _publisher(sessions[3], keys.round_(rid, 3))
        if step % 100 == 50:  # a made-up instance, named by the next step (within every window)
            for r in range(1, sc.agreement_rounds + 1):
                pubs[3].put(wire.encode(wire.Round("agent-3", 10**6 + step * 10 + r, (step + 1) * sc.run.dt,
                                                   step + 1, r, 1.0, np.pi / 2)))
            forged.append(step)

    sc, summary, out = _run_attacked(tmp_path, launcher, (3,), attack, clean=False)
    pubs.clear()
    assert len(forged) >= 10
    assert out.returncode == 4 and summary["status"] == "degraded", summary.get("failure")
    (turn,) = [p for p in summary["agreed_pairs"] if not p["legitimate"]]
    assert (turn["sigma"], turn["theta"], turn["passage"]) == (1.0, np.pi / 2, None)
    assert turn["origin"] == [3]
    (reason,) = [r for r in summary["degraded"] if "no passage implies" in r]
    assert "the value of agent(s) [3]" in reason
