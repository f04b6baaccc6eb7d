"""No agent left behind (issue 30): `paper-fig6` at 200 Hz with a comm fault over its
Algorithm 1 instance near t = 1.57 s, in lockstep and in real time. Once the fault ends,
every agent holds the instance's (σ, θ) = (4, 0) within the bound, and summary.json's
`agreement` section says who took part in time, who caught up and when."""

import json
from pathlib import Path

import numpy as np
import pytest

from formation_swarm.core import metrics
from formation_swarm.core.reference import run_reference
from formation_swarm.recording.read import read_scalars, read_trajectories
from formation_swarm.scenario import load
from tests.conftest import SCENARIOS, run_scenario, variant

AT, UNTIL = 1.0, 2.0  # the fault window (s): the 1.0-3.0 s, shortened for the test time
ROWS = {
    "none": ("", 6),
    "loss-seed1": ('kind = "loss"\nprobability = 0.9\n', 1),
    "loss-seed2": ('kind = "loss"\nprobability = 0.9\n', 2),
    "delay": ('kind = "delay"\nseconds = 0.01\n', 6),
    "drop-2-3": ('kind = "drop-link"\nlink = [2, 3]\nlayer = "comm"\n', 6),
    "partition-5": ('kind = "partition"\nagents = [5]\nlayer = "comm"\n', 6),
    "drop-1-2": ('kind = "drop-link"\nlink = [1, 2]\nlayer = "comm"\n', 6),
}
DT = 0.005  # 200 Hz: the real-time rate, and lockstep at the same dt


def _scenario(tmp: Path, name: str) -> Path:
    fault, seed = ROWS[name]
    path = variant(SCENARIOS / "paper-fig6.toml", tmp / f"{name}.toml", dt=str(DT), duration="2.6", seed=str(seed))
    if fault:
        path.write_text(path.read_text() + f"\n[[fault]]\nat = {AT}\nduration = {UNTIL - AT}\n" + fault)
    return path


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("catchup")
    done = {}

    def get(name: str, mode: str):
        if (name, mode) not in done:
            path = _scenario(tmp, name)
            run_dir = tmp / f"{name}-{mode}"
            out = run_scenario(path, run_dir, "--mode", mode, "--step-deadline", "5", timeout=180)
            assert out.returncode in (0, 4), out.stderr[-3000:]  # completed, or degraded
            done[(name, mode)] = (run_dir, load(path), out)
        return done[(name, mode)]
    return get


def _pairs(run_dir):
    """(recorded steps, σ (steps, agents), θ (steps, agents)), agents by id."""
    rrd = run_dir / "recording.rrd"
    sig, th = read_scalars(rrd, "metrics/sigma"), read_scalars(rrd, "metrics/theta")
    names = sorted(sig, key=lambda e: int(e.rsplit("_", 1)[1]))
    steps = sig[names[0]][0]
    return (steps, np.hstack([sig[e][1] for e in names]),
            np.hstack([th[e.replace("sigma", "theta")][1] for e in names]))


@pytest.mark.parametrize("mode", ["lockstep", "realtime"])
@pytest.mark.parametrize("name", list(ROWS))
def test_after_a_comm_fault_every_agent_holds_the_agreed_pair_within_the_bound(runs, name, mode):
    run_dir, sc, out = runs(name, mode)
    summary = json.loads((run_dir / "summary.json").read_text())
    a = summary["agreement"]
    bound = a["bound_steps"]
    assert bound == 2 * 50 + sc.agreement_rounds  # two retry periods of 0.25 s and a hop per round
    first = a["instances"][0]
    healed = first["start_step"] if name == "none" else round(UNTIL / DT)
    steps, sigma, theta = _pairs(run_dir)
    after = steps > healed + bound
    assert (sigma[after] == 4.0).all() and (theta[after] == 0.0).all(), sigma[after][:3]
    # Every instance is accounted for; the first (near t = 1.57 s) names every agent.
    assert 1.4 < first["t"] < 1.7 and first["agreed"] == [4.0, 0.0] and first["started_by"], first
    # (Under loss two agents may start an instance each, a few steps apart: who missed the
    # first but took part in the second is accounted for by the second.)
    assert first["never"] == [] and set(first["in_time"]) | {int(i) for i in first["caught_up"]} | {
        int(i) for i in first["superseded"]} == set(sc.ids)
    if mode == "lockstep":  # (in real time one that kept the same pair from an older instance may not adopt it)
        assert [iv for iv in a["instances"] if not iv["abandoned"]][-1]["never"] == []
    assert all(k <= healed + bound for k in first["caught_up"].values()), first
    assert all(to is not None and to <= healed + bound + 1 for iv in a["instances"] for _, to in iv["disagreement"])
    assert a["disagreement_steps"] == sum(iv["disagreement_steps"] for iv in a["instances"])
    # Longer than the bound (during the fault, in real time it can be) is a degraded reason;
    # a loaded machine's missed real-time deadlines are another (issue 29), not this test's.
    # Measured from the end of the fault (issue 35), against the bound in seconds (real time:
    # P dt + diam x (max_age + R x ROUND_TIMEOUT)).
    if mode == "lockstep":
        assert a["bound_seconds"] == pytest.approx(bound * DT)
    else:
        assert a["bound_seconds"] > bound * DT
    left_behind = a["longest"] is not None and a["longest"]["after_faults_seconds"] > a["bound_seconds"] * (1 + 1e-9)
    said = [r for r in summary.get("degraded", []) if "held different (sigma, theta)" in r]
    assert bool(said) == left_behind, (summary.get("degraded"), a["longest"])
    assert summary["status"] == ("degraded" if left_behind else summary["status"])
    assert ("agreement: " in out.stderr) and (f"bound {a['bound_seconds']:.3f} s" in out.stderr)
    if name in ("none", "delay"):  # a delay is not a loss: the rounds wait, and all take part in time
        assert first["in_time"] == list(sc.ids) and first["caught_up"] == {}, first
    if name == "partition-5" or name.startswith("drop"):
        cut = {"partition-5": {5}, "drop-2-3": {1, 2}, "drop-1-2": {1}}[name]
        if mode == "lockstep":
            assert cut <= {int(i) for i in first["caught_up"]}, first  # they missed it, then caught up
        else:  # in real time a cut-off agent may also end its own rounds with the same pair, or start a newer one
            assert cut <= set(first["in_time"]) | {int(i) for i in first["caught_up"]} | {
                int(i) for i in first["superseded"]}, first
    if mode == "lockstep":
        if name in ("none", "delay"):  # as if nothing happened: the reference, to the bit
            assert a["disagreement_steps"] == 0 and summary["status"] == "completed"
            assert np.abs(read_trajectories(run_dir).s - run_reference(sc).s).max() <= 1e-9
        if name == "partition-5" or name.startswith("drop"):
            # deterministic: the first announcement after the fault ends (step 400, a retry
            # step) reaches the cut-off side at the next step and crosses one hop per step
            assert max(first["caught_up"].values()) <= healed + 1 + sc.agreement_rounds, first
    tr = read_trajectories(run_dir)
    assert min(metrics.min_distance(s)[0] for s in tr.s) > 0.1


def test_the_smallest_case_agent_5_partitioned_for_a_tenth_of_a_second(tmp_path):
    """The issue's deterministic case: `paper-fig6` (dt = 1 ms) for 4 s, agent 5 cut off on
    the bus from 1.5 s for 0.1 s, while agents 3 and 4 start the instance at 1.568 s."""
    path = variant(SCENARIOS / "paper-fig6.toml", tmp_path / "p5.toml", duration="4.0")
    path.write_text(path.read_text() + '\n[[fault]]\nat = 1.5\nduration = 0.1\nkind = "partition"\n'
                                       'agents = [5]\nlayer = "comm"\n')
    run_dir = tmp_path / "run"
    out = run_scenario(path, run_dir, timeout=240)
    assert out.returncode == 0, out.stderr[-3000:]
    summary = json.loads((run_dir / "summary.json").read_text())
    a = summary["agreement"]
    bound, healed = a["bound_steps"], 1600
    assert bound == 2 * 250 + 4
    steps, sigma, _ = _pairs(run_dir)
    assert (sigma[steps > healed + bound] == 4.0).all()
    (inst,) = a["instances"]
    assert inst["agreed"] == [4.0, 0.0] and inst["in_time"] == [1, 2, 3, 4] and inst["never"] == []
    # Agent 5 caught up with the first announcement after the partition ended (step 1750,
    # a retry step), from the next step on; until then it alone held σ = 1.
    assert inst["caught_up"] == {"5": 1751}, inst
    assert inst["disagreement"] == [[inst["start_step"] + 1, 1751]] and a["longest"]["agents"] == [5]
    assert (sigma[(steps > inst["start_step"] + 1) & (steps <= 1751), 4] == 1.0).all()
    agent5 = json.loads((run_dir / "agent_5.json").read_text())["algorithm1_instances"]
    assert agent5 == [{"instance": inst["start_step"], "adopted": {"step": 1751, "value": [4.0, 0.0], "from": 4}}]
    assert summary["status"] == "completed" and "agreement: 1 instance(s)" in out.stderr
