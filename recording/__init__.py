"""Rerun recordings: one stream per process, batched logging, the blueprint, merging and
reading a run back.

Every process logs to its own `.rrd` under one application id and the run's recording
id. Per-step data is buffered and sent with `send_columns` (a call per row with `rr.log`
would cost more than the step itself). Simulated time is kept as integer nanoseconds
(`step * dt_ns`) on the `sim_time` timeline, beside the `step` sequence timeline.
"""

from __future__ import annotations

import importlib.util
import logging
import os
import shutil
import subprocess
import sys
import weakref
from pathlib import Path

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

APP_ID = "formation-swarm"
# Steps buffered between send_columns calls (and file flushes). Each flush stalls its
# process for about half a millisecond, the whole swarm in lockstep: fast runs (over 1,000
# steps/s) flush on this count, slower ones once a FLUSH_PERIOD.
FLUSH_EVERY = 1000
FLUSH_PERIOD = 1.0  # s of wall time: every process also flushes its file at least this often


def open_stream(path: Path, run_id: str, blueprint: rrb.Blueprint | None = None,
                live: str | None = None) -> rr.RecordingStream:
    """A stream to the file `path` and, with `live` (a gRPC URL such as
    rerun+http://127.0.0.1:9876/proxy), to a viewer or proxy as well: the same data goes to
    both sinks, and the file stays complete whatever happens to the live one."""
    # pyarrow imports pandas (installed with rerun's [catalog] extra) on its first
    # conversion of a numpy array, a third of a second: here, at the process's start, not
    # at its first flush in the middle of the run (a forked child has it from `warm_up`).
    time_columns(np.zeros(1, dtype=np.int64), 1)
    rec = rr.RecordingStream(APP_ID, recording_id=run_id)
    if live is not None:
        rec.set_sinks(rr.FileSink(str(path)), rr.GrpcSink(live), default_blueprint=blueprint)
        if blueprint is not None:
            # Made active too: the agents' data reaches a live viewer before the world's
            # blueprint (six processes, one proxy), the viewer has made up a layout of its
            # own by then, and a default alone would not replace it.
            rec.send_blueprint(blueprint, make_active=True, make_default=True)
    elif blueprint is not None:
        rec.save(str(path), default_blueprint=blueprint)
    else:
        rec.save(str(path))
    return rec


_LIVE_LOST: weakref.WeakSet = weakref.WeakSet()  # streams whose live sink has gone (said once each)


def flush(rec: rr.RecordingStream, timeout_sec: float) -> None:
    """Flush every sink. A live sink whose viewer or proxy has gone makes `rec.flush` raise
    (the file sink is flushed all the same): that is said once in the log, and the process
    goes on."""
    try:
        rec.flush(timeout_sec=timeout_sec)
    except RuntimeError as exc:
        if rec not in _LIVE_LOST:
            _LIVE_LOST.add(rec)
            logging.getLogger("recording").warning("the live stream is gone (%s); the file goes on", exc)


def close_stream(rec: rr.RecordingStream) -> None:
    """Flush and finalise the file (writes the footer `rerun rrd verify` checks)."""
    flush(rec, 30.0)
    rec.disconnect()


def set_time(rec: rr.RecordingStream, step: int, dt_ns: int) -> None:
    rec.set_time("step", sequence=int(step))
    rec.set_time("sim_time", duration=np.timedelta64(int(step) * dt_ns, "ns"))


def time_columns(steps: np.ndarray, dt_ns: int) -> list[rr.TimeColumn]:
    """The `step` and `sim_time` timelines of rows at `steps`, for `send_columns`."""
    return [rr.TimeColumn("step", sequence=steps),
            rr.TimeColumn("sim_time", duration=(steps * dt_ns).astype("timedelta64[ns]"))]


def dt_nanoseconds(dt: float) -> int:
    return int(round(dt * 1e9))


def text(rec: rr.RecordingStream, entity: str, step: int, dt_ns: int, message: str, level: str = "INFO") -> None:
    set_time(rec, step, dt_ns)
    rec.log(entity, rr.TextLog(message, level=level))


class StepColumns:
    """Per-step rows of float64 scalars for a fixed set of entities, sent in batches.

    `entities` maps an entity path to its row width (e.g. m for a position); a step's row
    is their values side by side, in that order. A caller fills the row in place (`row`),
    so no per-step dict is built.
    """

    def __init__(self, rec: rr.RecordingStream, dt_ns: int, entities: dict[str, int], capacity: int = FLUSH_EVERY):
        self.rec, self.dt_ns, self.capacity = rec, dt_ns, capacity
        self.slices: dict[str, slice] = {}
        at = 0
        for e, w in entities.items():
            self.slices[e] = slice(at, at + w)
            at += w
        self.steps = np.empty(capacity, dtype=np.int64)
        self.buf = np.empty((capacity, at))
        self.count = 0

    def row(self, step: int) -> np.ndarray:
        """The row of `step`, (width,), to fill before the next call (a full batch is sent
        first)."""
        if self.count == self.capacity:
            self.flush()
        k = self.count
        self.steps[k] = step
        self.count = k + 1
        return self.buf[k]

    def append(self, step: int, row: dict[str, np.ndarray]) -> None:
        out = self.row(step)
        for e, sl in self.slices.items():
            out[sl] = row[e]

    def flush(self) -> None:
        k = self.count
        if k == 0:
            return
        indexes = time_columns(self.steps[:k].copy(), self.dt_ns)  # the buffer is reused
        for e, sl in self.slices.items():
            self.rec.send_columns(e, indexes=indexes, columns=rr.Scalars.columns(scalars=self.buf[:k, sl].copy()))
        self.count = 0


def send_points(rec: rr.RecordingStream, entity: str, steps: np.ndarray, dt_ns: int, positions: np.ndarray) -> None:
    """Positions (rows, n, m) as Points2D/3D, one row of n points per step."""
    rows, n, m = positions.shape
    Points = rr.Points2D if m == 2 else rr.Points3D
    rec.send_columns(
        entity,
        indexes=time_columns(steps, dt_ns),
        columns=Points.columns(positions=positions.reshape(-1, m)).partition(np.full(rows, n)),
    )


def warm_up() -> None:
    """Build one of each kind of thing a process logs, with no stream: rerun imports some
    400 modules (pandas among them) on the first archetype built, 0.1-0.5 s of a process's
    start-up; a fork server (hosts/forkserver.py) does it once for all its children."""
    rr.TextLog("warm-up", level="INFO")
    rr.SeriesLines(names=["x"])
    rr.Scalars([0.0])
    rr.Scalars.columns(scalars=np.zeros((2, 1)))
    time_columns(np.arange(2), 1)
    for m, Points, Strips in ((2, rr.Points2D, rr.LineStrips2D), (3, rr.Points3D, rr.LineStrips3D)):
        Points.columns(positions=np.zeros((2, m))).partition(np.ones(2, dtype=int))
        Strips([np.zeros((2, m))], colors=[(0, 0, 0)])
    rr.Ellipsoids3D(centers=[(0.0, 0.0, 0.0)], half_sizes=[(1.0, 1.0, 1.0)])
    for dim in (2, 3):
        blueprint(dim)


def blueprint(dim: int) -> rrb.Blueprint:
    """The layout a run opens with: the world on the left, the two metrics on the right."""
    world = (rrb.Spatial2DView if dim == 2 else rrb.Spatial3DView)(name="World", origin="/world", contents="/world/**")
    return rrb.Blueprint(
        rrb.Horizontal(
            world,
            rrb.Vertical(
                rrb.TimeSeriesView(name="Minimum inter-agent distance [m]", origin="/metrics/min_distance"),
                rrb.TimeSeriesView(name="Formation error [m]", origin="/metrics/formation_error"),
                rrb.TextLogView(name="Events", origin="/log"),
                row_shares=[2, 2, 1.5],
            ),
            column_shares=[3, 2],
        ),
        rrb.TimePanel(timeline="sim_time"),
        collapse_panels=True,
    )


# --- files on disk ---------------------------------------------------------------------


def rerun_binary() -> str:
    """The real `rerun` binary inside the rerun-sdk wheel.

    The `rerun` script in the venv's bin is a Python wrapper that leaves the binary running
    when it is sent SIGTERM, so the launcher calls the binary itself.
    """
    if os.environ.get("RERUN_CLI_PATH"):
        return os.environ["RERUN_CLI_PATH"]
    spec = importlib.util.find_spec("rerun_cli")
    if spec is not None and spec.origin:
        candidate = Path(spec.origin).parent / "rerun"
        if candidate.is_file():
            return str(candidate)
    found = shutil.which("rerun", path=str(Path(sys.executable).parent)) or shutil.which("rerun")
    if found:
        return found
    raise FileNotFoundError("the rerun CLI is missing: reinstall rerun-sdk")


def merge(parts: list[Path], out: Path, timeout: float = 300.0) -> subprocess.CompletedProcess:
    """`rerun rrd merge` the per-process files of one recording into `out`."""
    return subprocess.run(
        [rerun_binary(), "rrd", "merge", *map(str, parts), "-o", str(out)],
        capture_output=True, text=True, timeout=timeout,
    )


def verify(path: Path, timeout: float = 120.0) -> subprocess.CompletedProcess:
    return subprocess.run([rerun_binary(), "rrd", "verify", str(path)], capture_output=True, text=True, timeout=timeout)
