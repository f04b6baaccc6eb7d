"""The world's side of faults: live requests validated and given an absolute start, the
schedule's starts and ends at each step, each announced on the bus and written to the
recording, counted for world.json and kept as intervals for `formation report`.

`FaultLog` is mixed into `world.node.World`; the schedule itself is `core.faults`.
"""

from __future__ import annotations

import json
import logging
from dataclasses import replace

from formation_swarm.bus import wire
from formation_swarm.scenario import ScenarioError, check_fault

log = logging.getLogger("world")


class FaultLog:
    def apply_faults(self, k: int) -> None:
        """Take live fault requests, then start and end the faults due at step k."""
        sc = self.sc
        while not self.requests.empty():
            f = self.requests.get()
            try:
                check_fault(f, "live fault", set(sc.ids))
            except ScenarioError as exc:
                self.fault_counts["refused"] += 1
                log.warning("refused a live fault: %s", exc)
                self.recorder.event(k, f"refused a live fault: {exc}", level="WARN")
                continue
            f = replace(f, at=k * sc.run.dt + f.at)
            n = self.schedule.add(f)
            self.fault_counts["live"] += 1
            self.recorder.event(k, f"live fault #{n} added: {json.dumps(f.as_table())}")
            self.publish_fault(n, "added", k, f)
        for n, f, phase in self.schedule.transitions(k):
            counts = self.fault_counts["started" if phase == "start" else "ended"]
            counts[f.kind] = counts.get(f.kind, 0) + 1
            if phase == "start":  # for formation report's shading: [start, end) in simulated s
                self.fault_intervals.append({"fault": n, "kind": f.kind, "start": k * sc.run.dt, "end": None})
            else:
                for iv in self.fault_intervals:
                    if iv["fault"] == n and iv["end"] is None:
                        iv["end"] = k * sc.run.dt
            text = f"fault #{n} {f.kind} {'starts' if phase == 'start' else 'ends'}: {json.dumps(f.as_table())}"
            log.info("%s", text)
            self.recorder.event(k, text, level="WARN" if phase == "start" else "INFO")
            self.publish_fault(n, phase, k, f)
            if f.kind == "kill" and phase == "start":
                self.health.killed(f.agent, k)

    def publish_fault(self, n: int, phase: str, k: int, f) -> None:
        self.seq += 1
        self.fault_pub.put(wire.encode(wire.FaultNotice("world", self.seq, k * self.sc.run.dt, n, phase, k, f)))
