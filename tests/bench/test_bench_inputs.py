"""The benchmark is not part of the suite, but what it sends and the scenarios it
generates must stay valid as the wire format and the scenario file change, and its
fan-out floor must run the message pattern it claims."""

from pathlib import Path

from bench import rtt
from bench.scenarios import circle_toml, column_toml, write_circle
from formation_swarm.bus import keys, wire
from formation_swarm.core.reference import run_reference
from formation_swarm.scenario import loads


def test_the_floor_sends_what_the_world_sends_each_agent_of_the_circle():
    sc = loads(circle_toml(6, 1.0))
    payloads = rtt.sensing_payloads(sc)
    assert sorted(payloads) == list(sc.ids)
    for i, raw in payloads.items():
        msg = wire.decode(raw, wire.Sensing, 2, "world")
        assert msg.neighbours == sc.out_neighbours(i)
        assert msg.rel_neighbours.shape == (len(sc.out_neighbours(i)), 2)
    assert wire.decode(rtt.command_payload(4, 2), wire.Command, 2, keys.sender_name(4)).v.shape == (2,)


def _gone(pid: int) -> bool:
    try:
        return "State:\tZ" in Path(f"/proc/{pid}/status").read_text()
    except FileNotFoundError:
        return True


def test_the_fanout_floor_gets_every_reply_decoded_and_stops_its_processes(tmp_path):
    path = write_circle(tmp_path, 2, 1.0)
    res = rtt.fanout(path, tmp_path / "floor", rounds=40, warmup=5, max_seconds=60.0)
    assert (res["n"], res["rounds"]) == (2, 40)
    assert res["replies_decoded"] == res["replies_expected"] == 45 * 2
    assert res["rate_hz"] > 0
    assert len(res["pids"]) == 3 and all(_gone(p) for p in res["pids"])  # two repliers and the sender
    assert not (tmp_path / "floor" / "secrets").exists()  # the run's credentials are removed


def test_generated_scenarios_are_valid_and_the_column_agrees_on_sigma_4():
    assert loads(circle_toml(10, 1.0)).n == 10
    path = loads(column_toml(10, "path"))
    ring = loads(column_toml(10, "ring"))
    assert (path.communication_diameter, ring.communication_diameter) == (9, 5)
    tr = run_reference(ring)
    gaps = tr.s[-1, 1:, 0] - tr.s[-1, :-1, 0]
    assert gaps.min() < 0.3  # sigma = 4 was agreed: the column shrinks from 1 m spacing towards 1 / 4


def test_the_targets_are_judged_from_the_numbers_of_the_run():
    from bench.__main__ import derive

    def lock(sps, startup, pss):
        return {"steps_per_second": sps, "agent_steps_per_second": sps * 5, "startup_seconds": startup,
                "memory": {"pss_mb": {"world": 90.0, "agent_mean": pss, "agent_max": pss, "polls": 3}}}

    def rt(miss):
        return {"deadline_miss_rate": miss}

    res = {"sizes": [5, 50, 100], "floor": {"median_us": 200.0},
           "fanout": {5: {"rate_hz": 1000.0}, 50: {"rate_hz": 100.0}, 100: {"error": "no reply"}},
           "lockstep": {5: lock(800.0, 3.0, 30.0), 50: lock(60.0, 4.0, 45.0), 100: lock(20.0, 12.0, 35.0)},
           "realtime": {5: rt(0.0), 50: rt(0.005), 100: rt(0.2)},
           "algorithm1": {"path": {"round_median_s": 300e-6}, "ring": {"round_median_s": 500e-6}}}
    derive(res)
    met = {t["target"].split(":")[0]: t["met"] for t in res["targets"]}
    assert met["lockstep, 5 agents"] is True and met["lockstep, 50 agents"] is False  # 0.8 and 0.6
    assert met["lockstep, 100 agents"] is None  # its floor failed: no ratio
    assert (met["start-up, 50 agents"], met["start-up, 100 agents"]) == (True, False)
    assert met["peak PSS per agent process under 40 MB (goal; largest over the lockstep runs)"] is False
    assert met["real time at 100 Hz, 50 agents"] is True and res["realtime_largest_n_within_goal"] == 50
    assert (met["Algorithm 1, path of 10"], met["Algorithm 1, ring of 10"]) == (True, False)  # 1.5 and 2.5


def test_pss_counts_the_polls_up_to_the_last_step_only(tmp_path):
    """After the last step the agents exit one by one and a survivor's PSS doubles with its
    RSS unchanged (the others' shares of the libraries become its own): not its peak."""
    import threading

    from bench.__main__ import Memory

    mem = Memory(tmp_path, threading.Event(), 0.0)
    mem.hwm = {"world": 120 * 1024, "agent-1": 116 * 1024, "agent-2": 114 * 1024}
    mem.pss_polls = [(10.0, {"world": 29 * 1024, "agent-1": 21 * 1024, "agent-2": 22 * 1024}),
                     (11.0, {"world": 30 * 1024, "agent-1": 21 * 1024, "agent-2": 21 * 1024}),
                     (11.02, {"world": 31 * 1024, "agent-1": 55 * 1024, "agent-2": 48 * 1024})]
    got = mem.numbers(until=11.01)
    assert got["pss_mb"] == {"world": 30.0, "agent_mean": 21.5, "agent_max": 22.0, "polls": 2}
    assert got["peak_rss_mb"]["agent_max"] == 116.0  # the kernel's peak, whenever it was


def test_the_shipped_scenarios_it_runs_exist_and_have_obstacles():
    from bench.__main__ import ROOT, SHIPPED
    from formation_swarm.scenario import load

    for name in SHIPPED:
        sc = load(ROOT / "scenarios" / f"{name}.toml")
        assert sc.all_obstacles, name  # what the section is there to measure


def test_the_sweep_benchmark_sweeps_eight_runs_of_paper_fig4(tmp_path):
    from bench import sweep as sweep_bench
    from formation_swarm.experiments.spec import expand, load_spec
    from formation_swarm.scenario import load

    fig4 = load(Path(sweep_bench.ROOT) / "scenarios" / "paper-fig4.toml")
    for duration, want in ((None, fig4.run.duration), (0.5, 0.5)):
        runs = expand(load_spec(sweep_bench.write_inputs(tmp_path / f"d{duration}", duration)))
        assert len(runs) == sweep_bench.RUNS and len({r.seed for r in runs}) == sweep_bench.RUNS
        for r in runs:  # paper-fig4 with its own seed and nothing else changed
            sc = loads(r.text, r.name)
            assert sc.run.duration == want and sc.run.seed == r.seed
            assert sc.agents == fig4.agents and sc.control == fig4.control and sc.faults == ()
