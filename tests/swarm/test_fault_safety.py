"""Safety under faults, on the in-process reference (which applies sensing faults and kill
windows exactly as the world does; tests/launcher/test_faults_swarm.py checks that the
distributed run equals it): the repulsion of eq. (7)-(8) still acts on what each agent
senses, so no agents collide."""

from dataclasses import replace

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

from formation_swarm.core import metrics
from formation_swarm.core.reference import run_reference
from formation_swarm.scenario import Fault, load, loads
from tests.conftest import SCENARIOS

COLLISION = 0.05  # m: closer than this is a collision

FIG4 = load(SCENARIOS / "paper-fig4.toml")
SHORT = replace(FIG4, run=replace(FIG4.run, duration=2.0))


def _closest(tr) -> float:
    return min(metrics.min_distance(s)[0] for s in tr.s)


def _single_sensing_drops():
    for i, j in FIG4.graph.sensing:
        for directed in (False, True):
            yield Fault("drop-link", at=0.0, duration=1.0, link=(i, j), layer="sensing", directed=directed)
    yield Fault("partition", at=0.0, duration=1.0, agents=(4, 5), layer="sensing")
    yield Fault("kill", at=0.05, agent=1)  # the leader stops near the moment 2 would cross it


@pytest.mark.parametrize("fault", list(_single_sensing_drops()), ids=lambda f: f"{f.kind}-{f.link or f.agents or f.agent}"
                         + ("-directed" if f.directed else ""))
def test_fig4_has_no_collision_under_any_single_sensing_fault(fault):
    tr = run_reference(SHORT, faults=[fault])
    assert _closest(tr) > 0.3  # the fault-free run keeps 0.47 m; repulsion still acts


def test_a_sensing_drop_changes_the_run_and_a_comm_fault_does_not():
    base = run_reference(SHORT, steps=600)
    drop = run_reference(SHORT, steps=600, faults=[Fault("drop-link", at=0.1, duration=0.2, link=(2, 1),
                                                         layer="sensing")])
    comm = run_reference(SHORT, steps=600, faults=[Fault("drop-link", at=0.1, duration=0.2, link=(2, 1),
                                                         layer="comm")])
    assert np.array_equal(base.s[:101], drop.s[:101]) and not np.array_equal(base.s, drop.s)
    assert np.array_equal(base.s, comm.s)


# --- random formations, graphs and fault schedules ---------------------------------------


@st.composite
def formation_texts(draw):
    n = draw(st.integers(3, 5))
    ids = list(range(1, n + 1))
    # Starts on a jittered grid 0.8 m apart; offsets on a ring of radius >= 1 m.
    cells = draw(st.permutations(range(9)))[:n]
    jitter = draw(st.lists(st.tuples(st.floats(-0.15, 0.15), st.floats(-0.15, 0.15)), min_size=n, max_size=n))
    starts = [(0.8 * (c % 3) + dx, 0.8 * (c // 3) + dy) for c, (dx, dy) in zip(cells, jitter)]
    radius = draw(st.floats(1.0, 1.6))
    phase = draw(st.floats(0, 6.28))
    offsets = [(0.0, 0.0)] + [(float(radius * np.cos(phase + 6.283 * k / (n - 1))), float(radius * np.sin(phase + 6.283 * k / (n - 1))))
                              for k in range(n - 1)]
    # Sensing: each follower senses an earlier agent (a tree into the leader), plus extras.
    sensing = {(i, draw(st.sampled_from(ids[: i - 1]))) for i in ids[1:]}
    extras = draw(st.lists(st.tuples(st.sampled_from(ids[1:]), st.sampled_from(ids)), max_size=3))
    sensing |= {(i, j) for i, j in extras if i != j}
    comm = [(i, i + 1) for i in ids[:-1]]
    faults = draw(st.lists(st.one_of(
        st.builds(lambda e, at, dur, dr: {"kind": "drop-link", "link": list(e), "layer": "sensing", "directed": dr,
                                          "at": at, "duration": dur},
                  st.sampled_from(sorted(sensing)), st.floats(0, 1.0), st.floats(0.05, 1.0), st.booleans()),
        st.builds(lambda a, at, dur: {"kind": "partition", "agents": [a], "at": at, "duration": dur},
                  st.sampled_from(ids), st.floats(0, 1.0), st.floats(0.05, 1.0)),
        st.builds(lambda a, at: {"kind": "kill", "agent": a, "at": at}, st.sampled_from(ids), st.floats(0, 1.0)),
    ), max_size=3))
    agents = "".join(f"[[agent]]\nid = {i}\nstart = [{s[0]!r}, {s[1]!r}]\noffset = [{o[0]!r}, {o[1]!r}]\n"
                     for i, s, o in zip(ids, starts, offsets))
    fault_text = ""
    for f in faults:
        fault_text += "[[fault]]\n" + "".join(f"{k} = {_toml(v)}\n" for k, v in f.items())
    text = f"""[scenario]
name = "random"
dim = 2
dt = 0.001
duration = 1.5
[control]
law = "eq7"
alpha = 1.0
beta = 2.0
d = 0.5
[leader]
id = 1
trajectory = "sine"
velocity = [0.5, 0.0]
amplitude = [0.0, 0.5]
omega = 1.0
{agents}
[graph]
sensing = {[list(e) for e in sorted(sensing)]}
communication = {[list(e) for e in comm]}
{fault_text}"""
    return text


def formations():
    return formation_texts().map(lambda text: loads(text, "random.toml"))


def _toml(v):
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return f'"{v}"'
    return repr(v)


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(formations())
def test_random_formations_under_random_faults_do_not_collide(sc):
    tr = run_reference(sc)
    assert np.isfinite(tr.s).all()
    assert _closest(tr) > COLLISION


@settings(max_examples=2, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(formation_texts())
def test_random_swarms_under_random_faults_finish_and_equal_the_reference(text):
    """The same property on real processes: the run ends (no hang), nobody collides, no
    process is left, and the trajectories are the reference's (every kill here is without
    restart, so the run is deterministic)."""
    import json
    import shutil
    import tempfile
    from pathlib import Path

    from formation_swarm.recording.read import read_trajectories
    from tests.conftest import pid_alive, run_pids, run_scenario

    tmp = Path(tempfile.mkdtemp(prefix="swarm-property-"))
    path = tmp / "random.toml"
    path.write_text(text.replace("duration = 1.5", "duration = 0.6", 1))
    out = run_scenario(path, tmp / "run", timeout=180)
    s = json.loads((tmp / "run" / "summary.json").read_text())
    # A random formation under random kills need not converge: `degraded` for that reason only.
    assert (out.returncode, s["status"]) in ((0, "completed"), (4, "degraded")), out.stderr
    assert all(r.startswith("the formation never converged") for r in s.get("degraded", [])), s["degraded"]
    assert not [r for r, pid in run_pids(tmp / "run").items() if pid_alive(pid)]
    tr = read_trajectories(tmp / "run")
    assert _closest(tr) > COLLISION
    assert np.abs(tr.s - run_reference(loads(path.read_text(), str(path))).s).max() <= 1e-9
    shutil.rmtree(tmp)  # kept when the example fails, for a look


FIG5 = load(SCENARIOS / "paper-fig5.toml")
FIG5_SHORT = replace(FIG5, run=replace(FIG5.run, duration=7.0, dt=0.002))


@pytest.mark.parametrize("fault", [
    Fault("drop-link", at=1.5, duration=1.5, link=(3, 1), layer="sensing"),  # while 3 passes obstacle 0
    Fault("drop-link", at=4.0, duration=2.0, link=(4, 1), layer="sensing", directed=True),  # 4 at obstacle 1
    Fault("partition", at=1.5, duration=1.5, agents=(2, 3), layer="sensing"),
], ids=["drop-3-1", "drop-4-1-directed", "partition-2-3"])
def test_fig5_has_no_collision_with_agents_or_obstacles_under_a_sensing_fault(fault):
    from formation_swarm.core.kinematics import obstacle_distances, obstacles_at

    tr = run_reference(FIG5_SHORT, faults=[fault])
    assert _closest(tr) > 0.3
    gaps = min(obstacle_distances(s, obstacles_at(FIG5.all_obstacles, t)).min() for s, t in zip(tr.s[::5], tr.t[::5]))
    assert gaps > 0.2  # f_o acts on the closest points the agent still senses
