"""core.assumptions: Assumptions 1 and 3 on the graph that counts at a step."""

from formation_swarm.core.assumptions import assumption3_broken, followed_edges, without_leader_path

IDS = (1, 2, 3, 4, 5)
FIG4 = [(2, 1), (3, 1), (4, 1), (5, 1), (2, 3), (4, 5)]  # i senses j
N = {1: (), 2: (1, 3), 3: (1,), 4: (1, 5), 5: (1,)}


def test_assumption1_holds_on_fig4_and_breaks_when_the_only_link_is_cut():
    assert without_leader_path(IDS, 1, FIG4) == ()
    assert without_leader_path(IDS, 1, followed_edges(FIG4, cut={(3, 1)})) == (3,)
    # agent 2 still reaches the leader itself; 4 through 5 or directly
    assert without_leader_path(IDS, 1, followed_edges(FIG4, cut={(2, 1), (4, 1)})) == ()


def test_assumption1_breaks_when_the_agents_that_carry_the_path_evade():
    # 6 senses only 5, 5 senses only 1: while 5 evades, 6 follows no one
    edges = [(2, 1), (5, 1), (6, 5)]
    assert without_leader_path((1, 2, 5, 6), 1, edges) == ()
    assert without_leader_path((1, 2, 5, 6), 1, followed_edges(edges, evading={5})) == (6,)


def test_assumption3_names_an_evading_agent_whose_neighbours_all_evade():
    assert assumption3_broken(N, {3}) == ()
    assert assumption3_broken(N, {3, 1}) == (3,)  # 3 senses only 1
    assert assumption3_broken(N, {2, 3}) == ()  # 2 still follows 1
    assert assumption3_broken(N, {1, 2, 3, 5}) == (2, 3, 5)
    assert assumption3_broken(N, {1}) == ()  # the leader senses no one: not counted
