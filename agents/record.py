"""What an agent records: what it sensed and the terms of its law each step, its Algorithm 1
rounds and its events, to its own rerun file under `agents/<i>/…` and `log/agent_<i>`."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import rerun as rr

from formation_swarm import recording


class AgentRecorder:
    def __init__(self, path: Path, run_id: str, agent_id: int, dim: int, neighbours: tuple[int, ...], dt: float,
                 live: str | None = None, stagger: bool = False):
        self.rec = recording.open_stream(path, run_id, live=live)
        self.id, self.dim, self.neighbours = agent_id, dim, neighbours
        self.dt_ns = recording.dt_nanoseconds(dt)
        self.prefix = p = f"agents/{agent_id}"
        # A step's row: the five terms (m each), Ω_i, the proximity count, then what was
        # sensed of each neighbour (m each, NaN when not sensed this step).
        series = {f"{p}/law/{term}": dim for term in ("F_s", "f_a", "f_o", "u_o", "v")}
        series[f"{p}/law/omega"] = 1
        series[f"{p}/sensed/proximity_count"] = 1
        series |= {f"{p}/sensed/{j}": dim for j in neighbours}
        self.columns = recording.StepColumns(self.rec, self.dt_ns, series)
        self.sensed_at = 5 * dim + 2
        # Flushes fall on a grid of FLUSH_PERIOD from the first step. Agents started
        # together then flush in the same step: in lockstep that is best (one short stall a
        # second); in real time (`stagger`) all would miss that step's deadline, so each
        # has its own phase of the grid, kept from flush to flush.
        self.phase = (agent_id * 0.6180339887) % 1.0 if stagger else 1.0
        self.t_flush: float | None = None  # when the next flush is due
        self.a1_row = 0

    def step(self, msg, terms) -> None:
        """One step's percept `msg` (a `bus.wire.Sensing`) and the `core.controller.Terms`."""
        m, at = self.dim, self.sensed_at
        row = self.columns.row(msg.step)
        np.concatenate(terms[:5], out=row[:5 * m])  # F_s, f_a, f_o, u_o, v
        row[5 * m] = float(terms.omega)
        row[5 * m + 1] = len(msg.proximity)
        if msg.neighbours == self.neighbours:
            row[at:] = msg.rel_neighbours.ravel()
        else:
            sensed = dict(zip(msg.neighbours, msg.rel_neighbours))
            for k, j in enumerate(self.neighbours):
                row[at + k * m:at + (k + 1) * m] = sensed.get(j, np.nan)
        now = time.monotonic()
        if self.t_flush is None:
            self.t_flush = now + recording.FLUSH_PERIOD * self.phase
        elif now >= self.t_flush:
            # A SIGKILLed agent keeps everything up to here (docs/faults.md).
            while self.t_flush <= now:
                self.t_flush += recording.FLUSH_PERIOD
            self.columns.flush()
            recording.flush(self.rec, 5.0)

    def text(self, step: int, message: str, level: str = "INFO") -> None:
        recording.text(self.rec, f"log/agent_{self.id}", step, self.dt_ns, message, level)

    def rounds(self, instance: int, log: list) -> None:
        """An Algorithm 1 instance's rounds (`core.consensus.Instance.log`), one row each on
        the `a1_row` timeline, at step = instance; sent as columns (two calls, not two per
        round)."""
        n = len(log)
        indexes = [*recording.time_columns(np.full(n, instance), self.dt_ns),
                   rr.TimeColumn("a1_row", sequence=np.arange(self.a1_row, self.a1_row + n))]
        self.a1_row += n
        scalars = np.array([[instance, round_, *sent, *kept, len(missing)] for round_, sent, _, kept, missing in log],
                           dtype=float)
        self.rec.send_columns(f"{self.prefix}/algorithm1", indexes=indexes, columns=rr.Scalars.columns(scalars=scalars))
        self.rec.send_columns(f"{self.prefix}/algorithm1/rounds", indexes=indexes, columns=rr.TextLog.columns(text=[
            f"instance {instance} round {round_}: sent {sent}, received {dict(sorted(received.items()))}, kept {kept}"
            + (f", no value from {list(missing)}" if missing else "")
            for round_, sent, received, kept, missing in log]))

    def close(self) -> None:
        self.columns.flush()
        recording.close_stream(self.rec)
