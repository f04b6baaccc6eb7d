"""What Algorithm 1 did in a run, for summary.json's `agreement` section. Pure: steps in,
numbers out.

- `Disagreement`: the steps at which the agents that are up held different (σ, θ) pairs,
  as intervals, fed each step with the pair each agent applied (the world, from the
  commands).
- `agreement_bound`: how many steps an agent may stay on an older pair after the links
  heal (docs/obstacles-and-agreement.md, "No agent left behind").
- `summarize`: one entry per instance, from what each agent wrote of it (agent_<i>.json)
  and the world's intervals.
"""

from __future__ import annotations

import numpy as np

from formation_swarm.core.agreement import rank


def realtime_bound(retry_steps: int, dt: float, diameter: int, max_age: float, rounds: int,
                   round_timeout: float) -> float:
    """Real time: seconds within which, once the links heal, every agent holds the latest
    instance's pair: the next announcement is due within a retry period (P dt: it is sent
    at the first step at or after it is due), and each of the `diameter` hops of the
    surviving graph takes at most the sensing age an agent acts on (`max_age`) plus an
    instance it may be busy in, which holds announcements for up to `rounds` x
    `round_timeout` (a neighbour dead)."""
    return retry_steps * dt + diameter * (max_age + rounds * round_timeout)


def after_faults(interval: dict, faults: list[dict], dt: float) -> int:
    """The steps of a split interval after the end of the faults that overlap it: a split
    the faults made is measured from when they ended (`faults`: world.json
    `fault_intervals`, start and end in simulated seconds, end None while running)."""
    start, end = interval["from"], interval["from"] + interval["steps"]
    healed = start
    for f in faults:
        f_start = int(round(f["start"] / dt))
        f_end = end if f.get("end") is None else int(round(f["end"] / dt))
        if f_start < end and f_end > start:
            healed = max(healed, f_end)
    return max(0, end - healed)


def agreement_bound(retry_steps: int, rounds: int) -> int:
    """Steps within which, once the links heal, every agent holds the latest instance's
    pair: the next announcement comes within one retry period, each hop takes a step (an
    announcement is applied at the receiver's next step) and at most `rounds` hops lie
    between any two agents; a second retry period covers late messages in real time."""
    return 2 * int(retry_steps) + int(rounds)


class Disagreement:
    """Intervals [from, to) of steps at which the agents that are up held more than one
    (σ, θ) pair. `behind` of an interval: the agents whose pair changed within (from, to],
    i.e. those that were not on the pair all of them held at its end."""

    def __init__(self, ids: tuple[int, ...]):
        self.ids = tuple(ids)
        self.intervals: list[dict] = []
        self._open: dict | None = None
        self._prev: np.ndarray | None = None
        self._prev_up: np.ndarray | None = None

    def observe(self, step: int, agreed: np.ndarray, up: np.ndarray) -> None:
        """Step `step`: agreed (n, 2) the pair each agent applied, up (n,) bool who counts."""
        prev, prev_up = self._prev, self._prev_up
        if (prev is not None and prev_up is not None and self._open is None and np.array_equal(prev, agreed)
                and np.array_equal(prev_up, up)):
            return  # nothing changed: the common case, every step
        changed = np.zeros(len(self.ids), dtype=bool) if prev is None else (prev != agreed).any(axis=1)
        self._prev, self._prev_up = agreed.copy(), up.copy()
        rows = agreed[up]
        split = len(rows) > 1 and bool((rows != rows[0]).any())
        if self._open is not None:
            self._open["behind"] |= {i for i, c, u in zip(self.ids, changed, up) if c and u}
            if not split:
                self._close(step)
        elif split:
            self._open = {"from": int(step), "behind": set()}

    def _close(self, step: int | None) -> None:
        iv, self._open = self._open, None
        assert iv is not None  # called with an interval open
        self.intervals.append({"from": iv["from"], "to": step, "steps": None if step is None else step - iv["from"],
                               "behind": sorted(iv["behind"])})

    def finish(self, steps_done: int, agreed: np.ndarray | None = None, up: np.ndarray | None = None) -> list[dict]:
        """The intervals; one still open ends at `steps_done` (`to` None, `held`: each up
        agent's pair at the end)."""
        if self._open is not None:
            iv, self._open = self._open, None
            held = {}
            if agreed is not None and up is not None:
                held = {str(i): [float(a[0]), float(a[1])] for i, a, u in zip(self.ids, agreed, up) if u}
            self.intervals.append({"from": iv["from"], "to": None, "steps": int(steps_done) - iv["from"],
                                   "behind": sorted(iv["behind"]), "held": held})
        return self.intervals


def summarize(ids: tuple[int, ...], records: dict[int, list[dict]], intervals: list[dict], bound: int,
              dt: float, faults: list[dict] | tuple = (), bound_seconds: float | None = None,
              tolerate: int = 0) -> dict:
    """summary.json's `agreement`: `records` maps each agent to the instance records of its
    processes (agent_<i>.json `algorithm1_instances`, a restart's after the first's).
    `longest` is the split longest after the faults that overlap it ended (`after_faults`),
    against `bound_seconds` (real time; default the lockstep bound of `bound` steps).
    `tolerate`: the scenario's F; with F >= 1 a split is the trimmed max at work (a value
    waits for F + 1 holders), not an agent left behind, and the bound does not judge it."""
    by_instance: dict[int, dict[int, list[dict]]] = {}
    for i, recs in records.items():
        for r in recs:
            by_instance.setdefault(int(r["instance"]), {}).setdefault(i, []).append(r)
    starts = sorted(by_instance)
    out: list[dict] = []
    for k in starts:
        per = by_instance[k]
        final = {}  # agent -> its last pair for this instance (adopted after ended)
        for i, recs in per.items():
            for r in recs:
                if "ended" in r:
                    final[i] = tuple(r["value"])
                if "adopted" in r:
                    final[i] = tuple(r["adopted"]["value"])
        agreed = max(final.values(), key=rank) if final else None
        in_time = sorted(i for i, recs in per.items()
                         if any("ended" in r and tuple(r["value"]) == agreed for r in recs))
        caught_up = {str(i): min(r["adopted"]["step"] for r in recs
                                 if "adopted" in r and tuple(r["adopted"]["value"]) == agreed)
                     for i, recs in per.items()
                     if any("adopted" in r and tuple(r["adopted"]["value"]) == agreed for r in recs)}
        # One that missed it but took part in a newer instance is not left behind: the
        # newer instance's entry accounts for it.
        superseded = {str(i): min(k2 for k2 in starts if k2 > k and i in by_instance[k2])
                      for i in ids if i not in in_time and str(i) not in caught_up
                      and any(k2 > k and i in by_instance[k2] for k2 in starts)}
        never = sorted(i for i in ids if i not in in_time and str(i) not in caught_up and str(i) not in superseded)
        out.append({
            "start_step": k, "t": k * dt,
            "started_by": sorted(i for i, recs in per.items() if any(r.get("started") for r in recs)),
            "agreed": None if agreed is None else list(agreed),
            "in_time": in_time, "caught_up": caught_up, "superseded": superseded, "never": never,
            "abandoned": agreed is None,  # left by every agent for an older one (real time)
        })
    # An interval belongs to the newest instance begun before it that some agent ended or
    # adopted (one every agent left for an older one, in real time, decided nothing).
    kept = [e["start_step"] for e in out if not e["abandoned"]]
    for e in out:
        later = [k for k in kept if k > e["start_step"]]
        mine = [] if e["abandoned"] else [iv for iv in intervals
                                          if iv["from"] >= e["start_step"] and (not later or iv["from"] < later[0])]
        e["disagreement"] = [[iv["from"], iv["to"]] for iv in mine]
        e["disagreement_steps"] = sum(iv["steps"] for iv in mine)
    before = [iv for iv in intervals if not starts or iv["from"] < starts[0]]
    healed = {id(iv): after_faults(iv, list(faults), dt) for iv in intervals}
    longest = max(intervals, key=lambda iv: healed[id(iv)], default=None)
    return {
        "bound_steps": bound, "bound_seconds": bound * dt if bound_seconds is None else bound_seconds,
        "tolerate": tolerate,
        "instances": out,
        "disagreement_steps": sum(iv["steps"] for iv in intervals),
        "disagreement_before_any_instance": [[iv["from"], iv["to"]] for iv in before],
        "longest": None if longest is None else {
            "from": longest["from"], "to": longest["to"], "steps": longest["steps"], "t": longest["from"] * dt,
            "after_faults_steps": healed[id(longest)], "after_faults_seconds": healed[id(longest)] * dt,
            "agents": longest["behind"] if longest["to"] is not None else sorted(
                int(i) for i, pair in longest.get("held", {}).items()
                if agreed_at_end(longest) is not None and tuple(pair) != agreed_at_end(longest))},
    }


def agreed_at_end(interval: dict) -> tuple[float, float] | None:
    """Of an interval still open at the end: the highest-ranking pair held then (the one
    the announcements carry on), or None."""
    held = [tuple(p) for p in interval.get("held", {}).values()]
    return max(held, key=rank) if held else None


def origins(pair: tuple[float, float], records: dict[int, list[dict]]) -> list[int]:
    """The agents a pair came from, traced back through what each agent wrote of its
    instances: an instance it ended on the pair records `from`, the neighbour whose round
    value it kept, and `from_round`, the round it first did (None and 0: its own value); an
    adoption records the neighbour that announced it. A source counts as an origin when it
    had not got the pair itself by then (its own value, or taken earlier: an earlier
    instance, or an earlier round of the same one). A pair that messages signed as agent j
    brought in, while agent j's own process got it only later or never, names j."""
    want = (float(pair[0]), float(pair[1]))
    got: dict[int, list[tuple[tuple[int, int], int | None]]] = {}  # agent -> [(when, from)]
    for i, recs in records.items():
        for r in recs:
            if "ended" in r and tuple(r["value"]) == want:
                got.setdefault(i, []).append(((int(r["instance"]), int(r.get("from_round", 0))), r.get("from")))
            if "adopted" in r and tuple(r["adopted"]["value"]) == want:
                got.setdefault(i, []).append(((int(r["adopted"]["step"]), 0), r["adopted"].get("from")))

    def had(j: int, when: tuple[int, int]) -> bool:
        return any(w < when or (src is None and w[0] <= when[0]) for w, src in got.get(j, []))

    def taken_before(j: int, when: tuple[int, int]) -> bool:
        return any(w < when and src is not None for w, src in got.get(j, []))

    out = {i for i, takes in got.items() for when, src in takes if src is None and not taken_before(i, when)}
    out |= {src for takes in got.values() for when, src in takes if src is not None and not had(src, when)}
    return sorted(out)
