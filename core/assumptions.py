"""The paper's assumptions on the sensing graph and on evasions, as pure functions: for
the scenario's validation (`scenario.model`) and for the world, which checks them while
the run goes (links cut by faults, agents unfollowed while they evade)."""

from __future__ import annotations

from collections import deque
from collections.abc import Iterable


def without_leader_path(ids: Iterable[int], leader: int, edges: Iterable[tuple[int, int]]) -> tuple[int, ...]:
    """Assumption 1: the agents with no directed path to the leader over the sensing
    edges (i, j), "i senses j"; empty when the assumption holds. Sorted."""
    ids = list(ids)
    senses_me: dict[int, list[int]] = {i: [] for i in ids}
    for i, j in edges:
        if j in senses_me and i in senses_me:
            senses_me[j].append(i)
    reached, todo = {leader}, deque([leader])
    while todo:
        for i in senses_me[todo.popleft()]:
            if i not in reached:
                reached.add(i)
                todo.append(i)
    return tuple(sorted(set(ids) - reached))


def followed_edges(edges: Iterable[tuple[int, int]], cut: Iterable[tuple[int, int]] = (),
                   evading: Iterable[int] = ()) -> list[tuple[int, int]]:
    """The sensing edges (i, j) that count in eq. (4) now: not cut (a sensing fault: A_ij = 0)
    and j not evading (Algorithm 2: the agents that sense j set A_ij = 0 while it evades)."""
    cut_pairs, evaded = set(map(tuple, cut)), set(evading)
    return [(i, j) for i, j in edges if (i, j) not in cut_pairs and j not in evaded]


def assumption3_broken(neighbours: dict[int, tuple[int, ...]], evading: Iterable[int]) -> tuple[int, ...]:
    """Assumption 3: the agents i with Ω_i = 1 and Ω_l = 1 for every l in N_i (N_i not
    empty); empty when the assumption holds. Such an agent follows no one: Δ_ii = 0 in
    eq. (12), so its evasive offset u^o_i has no effect. Sorted."""
    evading = set(evading)
    return tuple(sorted(i for i in evading if neighbours.get(i) and set(neighbours[i]) <= evading))
