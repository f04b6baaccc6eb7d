"""Run a sweep: expand and validate the spec, keep the runs already finished in `--out`,
run the others as `formation run` processes (here, `jobs` at a time, or as tasks on a Dask
cluster), and write results.csv, points.csv, report.png and sweep.json.

The output folder:

    DIR/sweep.json           the spec's hash, the project version, --jobs or --cluster, each
                             run's start and end (and where it ran)
    DIR/scenarios/<run>.toml the expanded scenario that `formation run` was given
    DIR/runs/<run>/          an ordinary run folder (`formation report`, `export`, `view`)
    DIR/logs/<run>.log       what that `formation run` printed
    DIR/results.csv, DIR/points.csv, DIR/report.png
"""

from __future__ import annotations

import importlib.metadata
import json
import os
import shutil
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from formation_swarm.bus.access import write_file
from formation_swarm.experiments import results
from formation_swarm.experiments.backends import Backend, LocalBackend
from formation_swarm.experiments.spec import PlannedRun, Spec, SpecError, expand, load_spec
from formation_swarm.rundir.folder import UserError, own_folder
from formation_swarm.rundir.progress import clock
from formation_swarm.rundir.summary import Status
from formation_swarm.scenario import loads

SWEEP_FILE = "sweep.json"
SUB_FOLDERS = ("scenarios", "runs", "logs")
OUR_NAMES = (SWEEP_FILE, *SUB_FOLDERS, "results.csv", "points.csv", "report.png")
# Measured (`python -m bench`, docs/experiments.md "How many at once"): on a quiet 2-core
# machine with full-length runs one swarm at a time was the fastest (0.98 of the runs one
# after another; two at once 1.06); two won only while other work loaded the machine.
DEFAULT_JOBS = 1


def version() -> str:
    try:
        return importlib.metadata.version("formation-swarm")
    except importlib.metadata.PackageNotFoundError:
        return "unknown (not installed)"


class SweepProgress:
    """One line: runs done / total, failed, unsafe, elapsed, ETA (from this invocation's pace)."""

    def __init__(self, total: int, done: int, stream=sys.stderr):
        self.total, self.done, self.kept = total, done, done
        self.failed = self.unsafe = 0
        self.t0 = time.monotonic()
        self.stream = stream
        self.tty = hasattr(stream, "isatty") and stream.isatty()
        self.last = ""

    def count(self, status: str) -> None:
        self.done += 1
        self.failed += status not in (*results.SAFE, Status.UNSAFE)
        self.unsafe += status == Status.UNSAFE

    def line(self) -> str:
        elapsed = time.monotonic() - self.t0
        s = (f"[sweep] {self.done}/{self.total} done, {self.failed} failed, {self.unsafe} unsafe, "
             f"elapsed {clock(elapsed)}")
        ran = self.done - self.kept
        if ran and self.done < self.total:
            s += f", ETA {clock(elapsed / ran * (self.total - self.done))}"
        return s

    def show(self, final: bool = False) -> None:
        if self.stream is None:
            return
        line = self.line()
        if self.tty:
            self.stream.write("\r\033[K" + line + ("\n" if final else ""))
        elif line != self.last:  # a log: a line when something changed
            self.stream.write(line + "\n")
        self.last = line
        self.stream.flush()


@dataclass
class Sweep:
    spec: Spec
    out: Path
    runs: list[PlannedRun]
    record: dict = field(default_factory=dict)  # sweep.json

    def run_dir(self, run: PlannedRun) -> Path:
        return self.out / "runs" / run.name

    def scenario_file(self, run: PlannedRun) -> Path:
        return self.out / "scenarios" / f"{run.name}.toml"

    def log_file(self, run: PlannedRun) -> Path:
        return self.out / "logs" / f"{run.name}.log"

    def begin(self, run: PlannedRun, **fields) -> None:
        """A run starts (or starts again from nothing: an unfinished one's folder goes)."""
        if self.run_dir(run).exists():
            shutil.rmtree(self.run_dir(run))
        self.record["runs"][run.name] = {"point": run.point, "repeat": run.repeat, "seed": run.seed, "started": None,
                                         "ended": None, **fields}

    def end(self, run: PlannedRun, **fields) -> None:
        """A run has ended (`fields`: its exit code, where it ran, or why it failed)."""
        self.record["runs"][run.name] |= {"ended": time.time(), **fields}

    def save(self) -> None:
        write_file(self.out / SWEEP_FILE, json.dumps(self.record, indent=2))

    def todo(self) -> list[PlannedRun]:
        return [r for r in self.runs if not results.finished(self.run_dir(r))]

    def rows(self) -> list[dict]:
        """A row per run that has ended (finished, or failed without a summary here)."""
        out = []
        for r in self.runs:
            rec = self.record["runs"].get(r.name)
            ended_here = rec and rec.get("ended") and (rec.get("failure") or rec.get("exit_code") not in (None, 130))
            if results.finished(self.run_dir(r)) or ended_here:
                out.append(results.row(self.spec, r, self.run_dir(r), rec))
        return out

    def write_tables(self, figure: bool = True) -> tuple[list[dict], list[dict]]:
        rows = self.rows()
        pts = results.point_rows(self.spec, rows)
        results.write_csv(self.out / "results.csv", rows, results.run_columns(self.spec))
        results.write_csv(self.out / "points.csv", pts, results.point_columns(self.spec))
        if figure and rows:
            from formation_swarm.experiments import figure as fig

            fig.draw(self.out / "report.png", self.spec, rows, pts,
                     loads(self.runs[0].text, self.runs[0].name).control.collision_distance)
        return rows, pts


def open_sweep(spec_path: Path, out: Path, fresh: bool = False) -> Sweep:
    """Expand and validate the whole spec, then make or reuse `out`. Refusals (SpecError)
    come before any folder is made; a changed spec is refused unless `fresh`.

    `out` and its scenarios/, runs/ and logs/ are checked as `formation run --out` checks
    a run folder (rundir.folder.own_folder: this user's, no symlink, writable by nobody
    else, 0700), before anything in them is read; every file goes through the run's writer
    (bus.access.write_file: new, then renamed into place, 0640 whatever the umask)."""
    spec = load_spec(spec_path)
    runs = expand(spec)
    out = Path(out)
    try:
        own_folder(out)
    except UserError as exc:
        raise SpecError(str(exc)) from None
    record = None
    if any(out.iterdir()):
        try:
            record = json.loads((out / SWEEP_FILE).read_text())
        except (OSError, ValueError):
            raise SpecError(f"--out {out}: holds files and no {SWEEP_FILE} of a sweep; choose a new or empty "
                            f"folder") from None
        changed = record.get("spec_sha256") != spec.sha256 or record.get("scenario_sha256") != spec.scenario_sha256
        if changed and not fresh:
            raise SpecError(f"--out {out}: holds a sweep of another spec (the spec or its scenario changed); "
                            f"give --fresh to delete its runs and start again, or another --out")
        if fresh:
            for name in OUR_NAMES:  # only what a sweep writes there
                p = out / name
                if p.is_dir() and not p.is_symlink():
                    shutil.rmtree(p)
                elif p.exists():
                    p.unlink()
            record = None
    try:
        for sub in SUB_FOLDERS:
            own_folder(out / sub, what=f"its {sub}/", top=out)
    except UserError as exc:
        raise SpecError(str(exc)) from None
    if record is None:
        record = {"spec": str(spec.path), "spec_sha256": spec.sha256, "scenario": str(spec.scenario_path),
                  "scenario_sha256": spec.scenario_sha256, "created": time.time(), "runs": {}}
    record["version"] = version()
    record["axes"] = [a.field for a in spec.axes]
    record["total"] = len(runs)
    sw = Sweep(spec, out, runs, record)
    for r in runs:
        write_file(sw.scenario_file(r), r.text)
    sw.save()
    return sw


def execute(sw: Sweep, jobs: int | None = None, cluster: str | None = None, stream=sys.stderr,
            security=None, engine: str = "swarm") -> list[dict]:
    """Run what is missing or unfinished (as swarms, or `engine="inprocess"`: by the
    in-process reference, experiments/inprocess.py); write the tables and the figure; the rows.
    `security`: the cluster's (experiments.cluster.check_address)."""
    if engine == "inprocess":
        from formation_swarm.experiments import inprocess

        inprocess.check_runs(sw.runs)  # before anything runs: a scenario it cannot reproduce, named
        if cluster:
            raise SpecError("--engine inprocess: runs on this machine (--jobs); --cluster runs swarms")
    todo = sw.todo()
    jobs = None if cluster else jobs or (os.cpu_count() or 1 if engine == "inprocess" else DEFAULT_JOBS)
    sw.record |= {"jobs": jobs, "cluster": cluster, "engine": engine}  # this invocation's
    progress = SweepProgress(len(sw.runs), len(sw.runs) - len(todo), stream)
    if stream is not None and len(todo) < len(sw.runs):
        stream.write(f"[sweep] {sw.out}: {len(sw.runs) - len(todo)} of {len(sw.runs)} runs already finished, "
                     f"running {len(todo)}\n")
    progress.show()

    def on_end(r: PlannedRun) -> None:
        rec = sw.record["runs"][r.name]
        progress.count(results.row(sw.spec, r, sw.run_dir(r), rec)["status"])
        sw.save()
        progress.show()

    backend: Backend
    if engine == "inprocess":
        backend = inprocess.InProcessBackend(jobs or 1)
    elif cluster:
        from formation_swarm.experiments.cluster import ClusterBackend

        backend = ClusterBackend(cluster, security)
    else:
        backend = LocalBackend(jobs)
    try:
        backend.run(sw, todo, on_end)
    except BaseException:
        sw.save()
        sw.write_tables(figure=False)  # the finished runs' rows
        raise
    progress.show(final=True)
    rows, _ = sw.write_tables()
    # The CPU of this process (for `formation sweep`: the sweep's own work, not its runs').
    sw.record |= {"finished": time.time(), "process_cpu_seconds": time.process_time()}
    sw.save()
    return rows
