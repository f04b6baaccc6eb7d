"""The in-process engine of the experiments (`formation sweep SPEC --engine inprocess`, the
falsifier): each run by `core.reference.run_reference`, the same pure step the agent
processes run, with the world's bookkeeping and recording fed from its steps, so that a
run leaves an ordinary run folder (summary.json, world.json, scenario.toml and
recording.rrd: the world's view, positions, σ, θ, distances and formation error) that
`formation report`, `export`, `view` and `open_run` read like a swarm's.

What the world computes of a run is the world's own code here: its recorder
(world/recorder.py: the metrics and the recording), its checks (world/checks.py: the speed
limit, Assumptions 1 and 3, what makes a run unsafe), its fault log (world/faultlog.py),
world.json (world/numbers.py), and the summary's builder (rundir/assemble.py, the
launcher's too) with its verdict (rundir/verdict.py). A row of results.csv therefore means
the same whichever engine made it.

The reference does not model everything a swarm can do; `refusal` names the first field
of a scenario it cannot reproduce exactly (real time, a kill with restart, a ROS 2 world,
message loss and delay), and such a scenario is refused before anything runs.
"""

from __future__ import annotations

import json
import logging
import multiprocessing
import queue
import time
import uuid
from collections.abc import Callable
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from pathlib import Path

import numpy as np

from formation_swarm import recording
from formation_swarm.core.agreement import retry_steps
from formation_swarm.core.disagreement import Disagreement, agreement_bound
from formation_swarm.core.kinematics import clip_speed
from formation_swarm.core.reference import run_reference
from formation_swarm.core.step import AgentState
from formation_swarm.experiments.spec import PlannedRun, SpecError
from formation_swarm.rundir import assemble
from formation_swarm.rundir.folder import SCENARIO_FILE
from formation_swarm.rundir.summary import EXIT_CODE, SUMMARY_FILE, Status
from formation_swarm.rundir.verdict import judge
from formation_swarm.scenario import dumps, loads
from formation_swarm.world.checks import Checks, unsafe_reasons
from formation_swarm.world.faultlog import FaultLog
from formation_swarm.world.health import AgentHealth, Presence
from formation_swarm.world.numbers import world_json
from formation_swarm.world.recorder import WorldRecorder

ENGINES = ("swarm", "inprocess")
ENGINE = "inprocess"  # summary.json `engine` of a run made here
VERIFY_TOLERANCE = 1e-9  # m: `--verify` fails a sweep whose swarm and in-process trajectories differ more


class NotReproducible(SpecError):
    """A scenario the in-process reference cannot run exactly as a swarm would: one line
    naming the field."""


def refusal(sc, mode: str = "lockstep") -> str | None:
    """Why the reference cannot reproduce a swarm run of `sc` in `mode`, naming the field;
    None when it can (lockstep, a simulated world, sensing and comm cuts, kills that stay)."""
    if mode != "lockstep":
        return f"mode {mode}: the in-process engine steps in lockstep only (real time depends on the wall clock)"
    if sc.world.kind != "sim":
        return f"world.kind = {sc.world.kind!r}: the in-process engine simulates the world; robots need a swarm"
    if sc.agreement.tolerate:
        return (f"agreement.tolerate = {sc.agreement.tolerate}: with a trimmed max the agents' announcements can "
                f"spread a value after an instance; the in-process engine does not model them")
    for n, f in enumerate(sc.faults):
        if f.kind == "kill" and f.restart:
            return (f"fault[{n}].restart: a killed agent that restarts rejoins with a fresh state in a swarm; "
                    f"the in-process engine does not model it")
        if f.kind in ("loss", "delay"):
            return (f"fault[{n}].kind = {f.kind!r}: message {f.kind} depends on the bus; the in-process engine "
                    f"does not model it")
    return None


def check(sc, mode: str = "lockstep", where: str = "") -> None:
    why = refusal(sc, mode)
    if why is not None:
        raise NotReproducible(f"{where or sc.source}: {why}")


def check_runs(runs: list[PlannedRun]) -> None:
    """Refuse a sweep with a run the in-process engine cannot reproduce (the first, named)."""
    for r in runs:
        check(loads(r.text, r.name), where=f"--engine inprocess: {r.name}")


def verify_runs(runs: list[PlannedRun], k: int) -> list[PlannedRun]:
    """The `--verify K` runs: the K of lowest seed (ties by name), so that the same spec
    always checks the same runs."""
    return sorted(runs, key=lambda r: (r.seed, r.name))[:k]


def trajectory_difference(a: Path, b: Path) -> float:
    """The largest difference (m) between two run folders' recorded positions; inf when
    their steps or agents differ."""
    from formation_swarm.recording.read import read_trajectories

    ta, tb = read_trajectories(a), read_trajectories(b)
    if ta.ids != tb.ids or np.shape(ta.s) != np.shape(tb.s):
        return float("inf")
    return float(np.max(np.abs(np.asarray(ta.s) - np.asarray(tb.s)))) if np.size(ta.s) else 0.0


def verify(sw, k: int, stream=None) -> list[dict]:
    """`--verify K`: K of the sweep's runs (by seed) again as swarms, into DIR/verify/<run>;
    each with the largest difference of its trajectory from the in-process one."""
    from formation_swarm.experiments import run as swarm_run

    out = []
    for r in verify_runs(sw.runs, k):
        where = sw.out / "verify" / r.name
        got = swarm_run(sw.scenario_file(r), out=where)
        diff = trajectory_difference(sw.run_dir(r), where)
        out.append({"run": r.name, "seed": r.seed, "swarm_status": got.status, "max_difference": diff,
                    "ok": diff <= VERIFY_TOLERANCE})
        if stream is not None:
            stream.write(f"[verify] {r.name} (seed {r.seed}): swarm {got.status}, largest trajectory difference "
                         f"{diff:.3g} m ({'ok' if diff <= VERIFY_TOLERANCE else f'above {VERIFY_TOLERANCE:g} m'})\n")
    return out


class _Quiet:
    """A publisher or queue the in-process world has none of."""

    stale = 0

    def put(self, *_args) -> None:
        pass

    def empty(self) -> bool:
        return True


class ReplayWorld(FaultLog, Checks):
    """The world's books (`world.node.World`'s) kept over a reference run's steps."""

    def __init__(self, sc, rec):
        self.sc = sc
        self.mode, self.realtime, self.step_deadline = "lockstep", None, None
        from formation_swarm.core.faultschedule import FaultSchedule

        self.schedule = FaultSchedule(sc.faults, sc.run.dt, sc.ids)
        self.health, self.presence = AgentHealth(sc.ids), Presence(sc.ids)
        self.requests: queue.Queue = queue.Queue()
        self.fault_counts = {"scheduled": len(sc.faults), "live": 0, "refused": 0, "started": {}, "ended": {}}
        self.fault_intervals: list[dict] = []
        self.lockstep, self.fault_pub = _Quiet(), _Quiet()
        self.bad: dict[str, int] = {}
        self.resent = self.stop_resent = self.seq = 0
        self.steps_done = 0
        self.t_first = self.t_last = None
        self.split = Disagreement(sc.ids) if sc.passages else None
        self.last_agreed: tuple | None = None
        self.recorder = WorldRecorder(rec, sc)
        self.init_checks(sc)

    def publish_fault(self, n: int, phase: str, k: int, f) -> None:
        pass  # no bus: the recording's event line is all

    def note(self, k: int, text: str, level: str = "INFO") -> None:
        self.recorder.event(k, text, level=level)

    def agreement_numbers(self) -> dict | None:
        if self.split is None:
            return None
        sc = self.sc
        return {"bound_steps": agreement_bound(retry_steps(sc.run.dt), sc.agreement_rounds),
                "intervals": self.split.finish(max(self.steps_done - 1, 0), *(self.last_agreed or ()))}

    def replay(self, s: np.ndarray, v: np.ndarray, agreed: np.ndarray, evading: np.ndarray,
               down: list[set[int]]) -> None:
        """The world's step body (`World.begin_step`, `end_step`) over the reference's
        positions s (K+1, n, m), commanded velocities v (K, n, m), reported (σ, θ) (K, n, 2),
        Ω_i (K, n) and the agents down at each step."""
        sc = self.sc
        event = f"all {sc.n} agents ready; {sc.run.steps} steps of {sc.run.dt:g} s (in-process)"
        self.recorder.event(0, event)
        self.recorder.record(0, s[0])
        self.t_first = self.t_first or time.time()
        for k in range(len(v)):
            self.apply_faults(k)
            self.check_assumptions(k, evading[k])
            vk, over = clip_speed(v[k], sc.control.max_speed)
            if over.any():
                self.note_clips(k + 1, over)
            self.recorder.record(k + 1, s[k + 1], vk, agreed[k])
            if self.split is not None:
                mask = np.array([i not in down[k] for i in sc.ids])
                self.split.observe(k, agreed[k], mask)
                self.last_agreed = (agreed[k], mask)
            self.steps_done = k + 1
        self.t_last = time.time()

    def finish(self, failures: dict[int, str]) -> dict:
        """world.json, as `World.finish` writes it for a run that went to its end."""
        for i, why in sorted(failures.items()):
            self.health.law_failures[i] = why
        self.recorder.flush()
        numbers = self.recorder.numbers(self.steps_done)
        unsafe = unsafe_reasons(numbers)
        status, reason = (Status.UNSAFE.value, "; ".join(unsafe)) if unsafe else (Status.COMPLETED.value, None)
        done = self.steps_done
        self.recorder.event(done, f"{status}: {done} steps, t = {done * self.sc.run.dt:g} s"
                                  + (f"; {reason}" if reason else ""),
                            level="INFO" if status == Status.COMPLETED else "WARN")
        return world_json(self, status, reason, unsafe, numbers)


class _Observer:
    """What the world would have received each step: the commands' v, (σ, θ) and Ω_i, and
    each agent's Algorithm 1 instances (as agent_<i>.json lists them)."""

    def __init__(self, sc):
        K, n, m = sc.run.steps, sc.n, sc.run.dim
        self.ids = sc.ids
        self.v = np.zeros((K, n, m))
        self.agreed = np.tile([1.0, 0.0], (K, n, 1))
        self.evading = np.zeros((K, n), dtype=bool)
        self.last = [-1] * n
        self.instances: dict[int, list[dict]] = {i: [] for i in sc.ids}

    def __call__(self, k: int, v: np.ndarray, states: list[AgentState]) -> None:
        self.v[k] = v
        for r, st in enumerate(states):
            self.agreed[k, r] = st.agreed
            self.evading[k, r] = st.evading
            if st.last_instance != self.last[r] and st.last_instance >= 0:  # an instance of step k-1 ended
                self.last[r] = st.last_instance
                self.instances[self.ids[r]].append({"instance": st.last_instance, "joined": st.last_instance,
                                                    "ended": k, "value": list(st.agreed)})


def _no_catch_up(sc, seen: _Observer, schedule) -> None:
    """Refuse a run in which an Algorithm 1 instance began while a comm cut was on and the
    cut ended before the run did: in a swarm the agents it left behind catch up on the
    agreement when the link is back (agents/protocol.py); the reference does not model it."""
    begun = sorted({r["instance"] for recs in seen.instances.values() for r in recs})
    for n, (f, (k0, k1)) in enumerate(zip(schedule.faults, schedule.windows)):
        if f.comm and k1 < sc.run.steps and any(k0 <= k < k1 for k in begun):
            raise NotReproducible(
                f"{sc.source}: fault[{n}] ({f.kind}, layer {f.layer}): an Algorithm 1 instance began at step "
                f"{next(k for k in begun if k0 <= k < k1)} while it cut messages, and it ends before the run: a swarm's "
                f"agents catch up on the agreement then; the in-process engine does not model it")


def _instances(sc, seen: _Observer, schedule, failed: dict[int, int]) -> tuple[dict, dict[str, int]]:
    """Each agent's Algorithm 1 instance records (agent_<i>.json `algorithm1_instances`) and
    summary.json `faults.agreement_warnings`, as the agent processes would write them.

    The reference runs an instance's rounds over every agent at once; on the bus only the
    agents its messages reach take part: the connected part of the communication graph
    (links not cut, agents not down) around the agents whose (σ, θ) the instance changed.
    An agent warns when it has no value from a neighbour in the instance's rounds because the
    link is cut or the neighbour down. In a swarm an agent further along may warn too, when
    its neighbour waited out a round for the missing value and its own round timed out
    first: that depends on the wall clock (2 or 3 warnings in repeats of one run), so the
    count here is the part every swarm run has."""
    records: dict[int, list[dict]] = {i: [] for i in sc.ids}
    warnings: dict[str, int] = {}
    comm = {i: sc.agent_params(i).comm for i in sc.ids}
    K = len(seen.agreed)
    for k in sorted({r["instance"] for recs in seen.instances.values() for r in recs}):
        cut = schedule.comm_cut(k)
        gone = set(schedule.killed(k)) | {i for i, k0 in failed.items() if k0 <= k}
        after = seen.agreed[min(k + 1, K - 1)]
        changed = [i for r, i in enumerate(sc.ids) if tuple(after[r]) != tuple(seen.agreed[k][r])]
        part, todo = set(changed), list(changed)
        while todo:  # the agents the instance's messages reach
            i = todo.pop()
            for j in comm[i]:
                if j not in part and j not in gone and (i, j) not in cut:
                    part.add(j)
                    todo.append(j)
        gap = {i for i in part if any((i, j) in cut or j in gone for j in comm[i])}
        for i in sorted(part):
            rec = next((r for r in seen.instances[i] if r["instance"] == k), {"instance": k, "joined": k})
            missing = i in gap
            records[i].append(rec | ({"missing": True} if missing else {}))
            if missing:
                warnings[f"agent_{i}"] = warnings.get(f"agent_{i}", 0) + 1
    return records, warnings


def run_folder(sc, run_dir: Path) -> dict:
    """Run `sc` in this process into the run folder `run_dir` (made; files of an earlier
    run there are replaced) and return its summary (also in summary.json)."""
    return run_with_signals(sc, run_dir)[0]


def run_with_signals(sc, run_dir: Path) -> tuple[dict, dict | None]:
    """`run_folder`, and the run's signals (experiments/requirement.py; None if it failed)."""
    from formation_swarm.experiments.requirement import signals

    check(sc)
    t_launch = time.time()
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    for old in ("recording.rrd", SUMMARY_FILE, "world.json"):
        (run_dir / old).unlink(missing_ok=True)
    (run_dir / SCENARIO_FILE).write_text(dumps(sc))
    run_id = uuid.uuid4().hex
    rec = recording.open_stream(run_dir / "recording.rrd", run_id, recording.blueprint(sc.run.dim))
    records, warnings, sig = None, {}, None
    try:
        world = ReplayWorld(sc, rec)
        seen = _Observer(sc)
        world.t_first = time.time()  # the steps' pace: the reference's and the books' together
        tr = run_reference(sc, observe=seen)
        _no_catch_up(sc, seen, world.schedule)
        failed_at = {}  # the step each law failure began (its velocity zero from then on)
        for i in tr.law_failures or {}:
            moving = np.flatnonzero(np.abs(seen.v[:, sc.index(i)]).sum(axis=1))
            failed_at[i] = int(moving[-1]) + 1 if len(moving) else 0
        down = [set(world.schedule.killed(k)) | {i for i, k0 in failed_at.items() if k0 <= k}
                for k in range(sc.run.steps)]
        world.replay(tr.s, seen.v, seen.agreed, seen.evading, down)
        numbers = world.finish(dict(tr.law_failures or {}))
        records, warnings = _instances(sc, seen, world.schedule, failed_at)
        sigma = np.concatenate([[1.0], seen.agreed[:, :, 0].min(axis=1)]) if sc.passages else None
        sig = signals(sc, tr.s, world.recorder.errors[: len(tr.s)], sigma)
    except NotReproducible:
        recording.close_stream(rec)
        rec = None
        for old in ("recording.rrd", SCENARIO_FILE):
            (run_dir / old).unlink(missing_ok=True)
        raise
    except Exception as exc:  # the run fails as a swarm whose world failed: a summary that says why
        numbers = {"status": Status.FAILED.value, "reason": f"in-process run failed: {type(exc).__name__}: {exc}"}
    finally:
        if rec is not None:
            recording.close_stream(rec)
    (run_dir / "world.json").write_text(json.dumps(numbers, indent=2))
    merged = {"ok": numbers.get("status") != Status.FAILED.value, "parts": ["recording.rrd"]}
    summary = assemble.build(sc, run_dir, run_id, [], t_launch, [], None, merged)
    summary["engine"] = ENGINE
    summary["faults"] = assemble.fault_summary(run_dir, [], set()) | {"agreement_warnings": warnings}
    summary["agreement"] = assemble.agreement(sc, run_dir, records)
    summary["sessions_closed"] = {}
    judge(summary)
    (run_dir / SUMMARY_FILE).write_text(json.dumps(summary, indent=2))
    return summary, sig


def _quiet_worker() -> None:
    """A worker's world logs nothing to stderr (its events are in the recording)."""
    logging.getLogger("world").addHandler(logging.NullHandler())
    logging.getLogger("world").propagate = False


def run_text(text: str, name: str, run_dir: str) -> tuple[str, int]:
    """A sweep's run in a worker process: its status and the exit code `formation run` would give."""
    summary = run_folder(loads(text, name), Path(run_dir))
    return summary["status"], EXIT_CODE[Status(summary["status"])]


def pool(jobs: int) -> ProcessPoolExecutor:
    """`jobs` worker processes, started fresh (spawn): the parent may hold rerun's threads,
    which a fork would copy half of."""
    return ProcessPoolExecutor(max_workers=jobs, mp_context=multiprocessing.get_context("spawn"),
                               initializer=_quiet_worker)


class InProcessBackend:
    """A sweep's runs in `jobs` worker processes, each run by the in-process engine."""

    def __init__(self, jobs: int):
        self.jobs = jobs

    def run(self, sw, todo: list[PlannedRun], on_end: Callable[[PlannedRun], None]) -> None:
        with pool(self.jobs) as ex:
            running = {}
            pending = list(todo)
            try:
                while pending or running:
                    while pending and len(running) < self.jobs:
                        r = pending.pop(0)
                        sw.begin(r, started=time.time(), where="inprocess")
                        running[ex.submit(run_text, r.text, r.name, str(sw.run_dir(r)))] = r
                    done, _ = wait(list(running), return_when=FIRST_COMPLETED)
                    for fut in done:
                        r = running.pop(fut)
                        try:
                            _status, code = fut.result()
                            sw.end(r, exit_code=code)
                        except NotReproducible:
                            sw.end(r, exit_code=2)
                            raise
                        except Exception as exc:  # the worker died: the run failed, the sweep goes on
                            sw.end(r, exit_code=1, failure=f"in-process run failed: {exc}")
                        on_end(r)
            except BaseException:
                for fut in running:
                    fut.cancel()
                for r in running.values():
                    sw.end(r, exit_code=130)
                raise
