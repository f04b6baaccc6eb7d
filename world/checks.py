"""What the world checks while it steps, and what makes a run unsafe: the actuators' speed
limit (`[control] max_speed`), the paper's Assumptions 1 and 3 on the links that count at
each step, and, at the end, collisions and a formation that flew apart.

`Checks` is mixed into `world.node.World` (it uses its scenario, schedule, recorder and
`note`); the graph searches are pure functions in `core.assumptions`.
"""

from __future__ import annotations

import logging

import numpy as np

from formation_swarm.core.assumptions import assumption3_broken, followed_edges, without_leader_path

log = logging.getLogger("world")


class Checks:
    def init_checks(self, scenario) -> None:
        self.clipped = np.zeros(scenario.n, dtype=np.int64)  # steps each agent's speed was clipped
        self.first_clip: dict | None = None
        self.unfollowed: frozenset[int] = frozenset()  # agents that evaded at the last step: unfollowed now
        self._out = {i: scenario.out_neighbours(i) for i in scenario.ids}
        self._a1_key, self._a1 = None, ((), [])
        self.broken: dict[str, tuple[int, ...]] = {"assumption1": (), "assumption3": ()}
        self.assumptions = {name: {"breaks": 0, "steps": 0, "agents": []} for name in self.broken}

    def note_clips(self, k: int, over: np.ndarray) -> None:
        """Count the clipped velocities; log the first clip of each agent."""
        for r in np.flatnonzero(over):
            if self.clipped[r] == 0:
                i = self.sc.ids[r]
                self.note(k, f"agent {i}: speed clipped to max_speed = {self.sc.control.max_speed:g} m/s at step "
                             f"{k - 1} (further clips are only counted)", "WARN")
                if self.first_clip is None:
                    self.first_clip = {"agent": i, "t": (k - 1) * self.sc.run.dt}
        self.clipped += over

    def check_assumptions(self, k: int, evading: np.ndarray) -> None:
        """Assumptions 1 and 3 at step k, given each agent's Ω_i of step k (`evading`, rows
        by id). Assumption 1 on the sensing edges that count at k: not cut by a fault and
        not into an agent unfollowed because it evaded at k-1 (Algorithm 2). Assumption 3 on
        the Ω_i of step k. A change is a world event naming the agents; `assumptions` in
        world.json counts the breaks and the steps they lasted."""
        sc = self.sc
        now = frozenset(i for i, e in zip(sc.ids, evading) if e)
        key = (self.schedule.sensing_cut(k), self.unfollowed)
        if key != self._a1_key:  # the graph changes rarely: search it only then
            edges = followed_edges(sc.graph.sensing, *key)
            self._a1_key, self._a1 = key, (without_leader_path(sc.ids, sc.leader.id, edges), edges)
        lost, edges = self._a1
        found = {
            "assumption1": lost,
            "assumption3": assumption3_broken(self._out, now) if now else (),
        }
        self.unfollowed = now
        for name, agents in found.items():
            count = self.assumptions[name]
            if agents:
                count["steps"] += 1
                count["agents"] = sorted(set(count["agents"]) | set(agents))
            if agents == self.broken[name]:
                continue
            if agents:
                count["breaks"] += 1
                text = (f"Assumption 1 broken at step {k}: agent(s) {list(agents)} have no sensing path to the "
                        f"leader {sc.leader.id} (links cut or unfollowed while evading: "
                        f"{sorted(set(sc.graph.sensing) - set(edges))})" if name == "assumption1" else
                        f"Assumption 3 broken at step {k}: agent(s) {list(agents)} evade while every agent "
                        f"they sense evades too; they follow no one")
                log.warning("%s", text)
                self.recorder.event(k, text, level="WARN")
            else:
                text = f"{name.replace('assumption', 'Assumption ')} holds again at step {k}"
                log.info("%s", text)
                self.recorder.event(k, text)
            self.broken[name] = agents


def unsafe_reasons(numbers: dict) -> list[str]:
    """Why the run was unsafe, from the recorder's numbers: collisions, an agent inside an
    obstacle, a formation that flew apart. Empty when it was safe (or never started)."""
    out = []
    c = numbers.get("collisions")
    if c and c["pairs"]:
        first = c["first"][0]
        out.append(f"collision: {c['pairs']} pair(s) closer than {c['distance']:g} m, the first agents "
                   f"{first['pair'][0]} and {first['pair'][1]} at t = {first['t']:.3f} s")
    inside = numbers.get("inside_obstacle")
    if inside and inside["steps"]:
        first, deepest = inside["first"], numbers["min_obstacle_distance"]
        out.append(f"obstacle: agent {first['agent']} inside obstacle {first['obstacle']} at t = {first['t']:.3f} s "
                   f"(an agent inside one at {inside['steps']} step(s); deepest {-deepest['value']:.3g} m, "
                   f"agent {deepest['agent']} at t = {deepest['t']:.3f} s)")
    if numbers.get("diverged"):
        out.append(f"diverged: final formation error {numbers['final_formation_error']:.4g} m "
                   f"> {numbers['divergence_limit']:.4g} m")
    return out
