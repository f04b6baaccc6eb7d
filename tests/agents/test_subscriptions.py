"""An agent subscribes to its own sensing key and its neighbours' keys only (status of the
agents it senses, Algorithm 1 rounds of its communication neighbours): checked in the
running router's admin space, which lists every subscription with the session that made it."""

import json

import zenoh

from bus import keys
from bus.session import client_config, free_tcp_endpoint
from scenario import load
from tests.conftest import SCENARIOS, run_pids, variant


def _admin(session, selector):
    out = {}
    for reply in session.get(selector, timeout=5.0):
        if reply.ok is not None:
            out[str(reply.ok.key_expr)] = json.loads(reply.ok.payload.to_string())
    return out


def test_agents_subscribe_only_to_their_own_and_their_neighbours_keys(tmp_path, launcher):
    scenario = variant(SCENARIOS / "paper-fig4.toml", tmp_path / "long.toml", duration="30.0")
    sc = load(scenario)
    endpoint = free_tcp_endpoint()
    run_dir = tmp_path / "run"
    lz = launcher(["run", str(scenario), "--out", str(run_dir), "--listen", endpoint], run_dir)
    # run.json lists the processes once the router is up and they are started.
    lz.wait_for(lambda: run_pids(run_dir), 60, "the processes in run.json")
    run_id = json.loads((run_dir / "run.json").read_text())["run_id"]
    with zenoh.open(client_config([endpoint])) as session:
        zid_of = {}

        def all_tokens_seen():
            tokens = _admin(session, f"@/*/router/token/{keys.alive_agents(run_id)}")
            zid_of.clear()
            for key, info in tokens.items():
                zid_of[keys.agent_of(key.split("/router/token/")[1])] = set(info["clients"])
            return len(zid_of) == sc.n

        lz.wait_for(all_tokens_seen, 60, "every agent's liveliness token")
        subs = _admin(session, f"@/*/router/subscriber/{keys.ROOT}/{run_id}/**")
    assert subs, "the admin space listed no subscriptions"
    for agent in sc.ids:
        mine = {key.split("/router/subscriber/")[1] for key, info in subs.items() if zid_of[agent] & set(info["clients"])}
        # Its own sensing, the world's fault notices (live faults), its sensed neighbours'
        # status and evasion notices, its communication neighbours' rounds, and the acks of
        # the agents that sense it.
        allowed = ({keys.sensing(run_id, agent), keys.faults(run_id)}
                   | {keys.status(run_id, j) for j in sc.out_neighbours(agent)}
                   | {keys.round_(run_id, j) for j in sc.comm_neighbours(agent)}
                   | {keys.evasion(run_id, j) for j in sc.out_neighbours(agent)}
                   | {keys.ack(run_id, j) for j in sc.in_neighbours(agent)})
        assert keys.sensing(run_id, agent) in mine
        assert mine <= allowed, f"agent {agent} subscribes beyond its neighbours: {sorted(mine - allowed)}"
        assert not any("*" in key for key in mine)
