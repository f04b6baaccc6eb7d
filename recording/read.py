"""Read a run back from its merged recording with rerun's dataframe API (rr.server.Server,
from the rerun-sdk[catalog] extra).

This reads the recording, not a side file: what it returns is what the viewer shows.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import rerun as rr

from formation_swarm.core.reference import Trajectories


def read_scalars(rrd: Path, entity_prefix: str | tuple[str, ...], index: str = "step") -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """entity path -> (index values (N,) int64, values (N, k) float64), on a sequence
    timeline (`step`, or `a1_row` for Algorithm 1's rounds), of the entities under one
    prefix or several (one read).

    Values come back bit-exact: rerun stores Scalars as float64.
    """
    prefixes = ["/" + p.strip("/") for p in ((entity_prefix,) if isinstance(entity_prefix, str) else entity_prefix)]
    # The server runs in this process; keep it open until the table is materialised.
    with rr.server.Server(host="127.0.0.1", datasets={"run": [str(rrd)]}) as server:
        dataset = server.client().get_dataset("run")
        table = dataset.filter_contents([q for p in prefixes for q in (p, f"{p}/**")]).reader(index=index).to_arrow_table()
    out = {}
    for f in table.schema:
        meta = f.metadata or {}
        if meta.get(b"rerun:component") != b"Scalars:scalars":
            continue
        entity = meta[b"rerun:entity_path"].decode()
        col = table.column(f.name).combine_chunks()
        steps = table.column(index).combine_chunks()
        keep = pc.is_valid(col)
        col, steps = col.filter(keep), steps.filter(keep)
        width = pc.list_value_length(col).to_numpy(zero_copy_only=False)
        if len(width) == 0:
            continue
        k = int(width[0])
        values = col.flatten().to_numpy(zero_copy_only=False).astype(np.float64, copy=False).reshape(-1, k)
        steps = steps.cast(pa.int64()).to_numpy()
        order = np.argsort(steps, kind="stable")
        out[entity] = (steps[order], values[order])
    return out


def read_trajectories(run_dir: Path) -> Trajectories:
    """Ground-truth positions of every agent at every recorded step, from recording.rrd."""
    rrd, dt = _merged(run_dir)
    return trajectories(rrd, read_scalars(rrd, "world/truth"), dt)


def _merged(run_dir: Path) -> tuple[Path, float]:
    """The run's merged recording and its dt (FileNotFoundError if the run has none)."""
    run_dir = Path(run_dir)
    rrd = run_dir / "recording.rrd"
    if not rrd.is_file():
        raise FileNotFoundError(f"{rrd}: no merged recording (did the run finish?)")
    return rrd, json.loads((run_dir / "world.json").read_text())["dt"]


def read_run_series(run_dir: Path, entity_prefixes: tuple[str, ...]) -> tuple[Trajectories, dict]:
    """`read_trajectories` and `read_scalars` of more entities, in one read of the recording."""
    rrd, dt = _merged(run_dir)
    series = read_scalars(rrd, ("world/truth", *entity_prefixes))
    return trajectories(rrd, {e: v for e, v in series.items() if e.startswith("/world/truth/")}, dt), series


def trajectories(rrd: Path, series: dict, dt: float) -> Trajectories:
    """The positions in the `world/truth/agent_<i>` series of `read_scalars`."""
    by_id = {int(e.rsplit("_", 1)[1]): v for e, v in series.items()}
    if not by_id:
        raise ValueError(f"{rrd}: holds no world/truth positions")
    ids = tuple(sorted(by_id))
    steps = by_id[ids[0]][0]
    for i in ids:
        if not np.array_equal(by_id[i][0], steps):
            raise ValueError(f"{rrd}: agent {i} was recorded at other steps than agent {ids[0]}")
    s = np.stack([by_id[i][1] for i in ids], axis=1)
    return Trajectories(steps * dt, s, ids)


def read_text_log(rrd: Path, entity: str) -> list[str]:
    """The TextLog lines of one entity (e.g. `log/world`), in step order."""
    path = "/" + entity.strip("/")
    with rr.server.Server(host="127.0.0.1", datasets={"run": [str(rrd)]}) as server:
        dataset = server.client().get_dataset("run")
        table = dataset.filter_contents([path]).reader(index="log_time").to_arrow_table()
    lines: list[str] = []
    for f in table.schema:
        meta = f.metadata or {}
        if meta.get(b"rerun:component") != b"TextLog:text" or meta.get(b"rerun:entity_path", b"").decode() != path:
            continue
        for cell in table.column(f.name).to_pylist():
            if cell:
                lines.extend(cell if isinstance(cell, list) else [cell])
    return lines
