"""The run's access control, tested by its effect: a router with the generated rules in
this process, and sessions holding each user's credentials. Zenoh drops a denied message
without telling the sender, so each test checks what arrives, and what does not.

paper-fig4's graphs are not symmetric (agent 2 senses 1 and 3, nobody senses 2; agent 3
talks to 2 and 4 but senses only 1), so a rule that mixed up "senses" and "is sensed by",
or sensing and communication, would show here.
"""

from __future__ import annotations

import contextlib
import json
import time

import pytest
import zenoh

from formation_swarm.bus import access, keys, wire
from formation_swarm.bus.session import MAX_MESSAGE, client_config, free_tcp_endpoint, router_config
from formation_swarm.scenario import load
from tests.conftest import SCENARIOS

RUN = "acltest"
SETTLE = 0.5  # s after the positives arrived, for a denied message that would come late
WAIT = 10.0  # s at most for what should arrive


@pytest.fixture(scope="module")
def sc():
    return load(SCENARIOS / "paper-fig4.toml")


@pytest.fixture(scope="module")
def bus(sc, tmp_path_factory):
    """(router session, endpoint, credentials): the router runs with the run's rules."""
    run_dir = tmp_path_factory.mktemp("run")
    creds = access.make_credentials(sc)
    dictionary = access.write_credentials(run_dir, creds)
    endpoint = free_tcp_endpoint()
    conf = access.enforce(router_config([endpoint]), dictionary, access.access_rules(sc, RUN), access.max_sessions(sc))
    with zenoh.open(conf) as router:
        yield router, endpoint, creds


@pytest.fixture
def open_as(bus):
    """Open a client session as a user; every session is closed at the end."""
    _, endpoint, creds = bus
    stack = contextlib.ExitStack()

    def open_(user: str) -> zenoh.Session:
        return stack.enter_context(zenoh.open(access.authenticate(client_config([endpoint]), creds[user])))

    with stack:
        yield open_


def agent_keys(sc):
    """key -> the only user that may put on it."""
    out = {}
    for i in sc.ids:
        for k in (keys.command, keys.status, keys.round_, keys.agreed, keys.evasion, keys.ack):
            out[k(RUN, i)] = access.agent_user(i)
        out[keys.sensing(RUN, i)] = access.WORLD
    out[keys.progress(RUN)] = out[keys.faults(RUN)] = out[keys.state(RUN)] = access.WORLD
    out[keys.control_fault(RUN)] = access.CONTROL
    return out


def receivable(sc, user: str) -> set[str]:
    """The keys a user needs to hear, from the algorithm's description (not the generator)."""
    if user == access.WORLD:
        return {keys.command(RUN, i) for i in sc.ids} | {keys.control_fault(RUN)}
    if user == access.CONTROL:
        return {keys.faults(RUN), keys.progress(RUN)}
    if user == access.BRIDGE:  # what it republishes, nothing else
        return {keys.state(RUN)}
    i = int(user.split("-")[1])
    return ({keys.sensing(RUN, i), keys.faults(RUN)}
            | {keys.status(RUN, j) for j in sc.out_neighbours(i)}
            | {keys.evasion(RUN, j) for j in sc.out_neighbours(i)}
            | {keys.round_(RUN, j) for j in sc.comm_neighbours(i)}
            | {keys.agreed(RUN, j) for j in sc.comm_neighbours(i)}
            | {keys.ack(RUN, j) for j in sc.in_neighbours(i)})


def collect_until(got: set, expected: set, send) -> None:
    """Call `send()` until everything expected arrived (at most WAIT s), then settle."""
    deadline = time.monotonic() + WAIT
    while not expected <= got and time.monotonic() < deadline:
        send()
        time.sleep(0.1)
    send()
    time.sleep(SETTLE)


def test_a_session_without_valid_credentials_cannot_open(bus):
    _, endpoint, creds = bus
    with pytest.raises(zenoh.ZError, match="Unable to connect"):
        zenoh.open(client_config([endpoint]))
    wrong = access.Credential("agent-2", creds["agent-3"].password)
    with pytest.raises(zenoh.ZError, match="Unable to connect"):
        zenoh.open(access.authenticate(client_config([endpoint]), wrong))
    stranger = access.Credential("agent-99", creds["agent-2"].password)
    with pytest.raises(zenoh.ZError, match="Unable to connect"):
        zenoh.open(access.authenticate(client_config([endpoint]), stranger))


def test_each_user_puts_only_on_its_own_keys(sc, bus, open_as):
    """Every user puts on every key of the run; the router's own (unfiltered) session hears
    only the owner's."""
    router, _, _ = bus
    owner = agent_keys(sc)
    got: set[tuple[str, str]] = set()
    subs = [router.declare_subscriber(k, lambda s: got.add((str(s.key_expr), s.payload.to_string())))
            for k in owner]
    sessions = {u: open_as(u) for u in access.users(sc)}
    pubs = {(u, k): s.declare_publisher(k) for u, s in sessions.items() for k in owner}

    def send():
        for (u, _), p in pubs.items():
            p.put(u)

    expected = {(k, u) for k, u in owner.items()}
    collect_until(got, expected, send)
    assert got == expected, f"forged: {sorted(got - expected)}; lost: {sorted(expected - got)}"
    for s in subs:
        s.undeclare()


def test_each_user_hears_only_what_its_part_needs(sc, bus, open_as):
    """The router's session puts on every key; each user subscribes to every key (and, in
    a second session, to the whole run with one wildcard) and hears only its neighbours'."""
    router, _, _ = bus
    owner = agent_keys(sc)
    got: dict[str, set[str]] = {u: set() for u in access.users(sc)}
    wild: dict[str, set[str]] = {u: set() for u in access.users(sc)}
    for u in access.users(sc):
        exact = open_as(u)
        for k in owner:
            exact.declare_subscriber(k, lambda s, u=u: got[u].add(str(s.key_expr)))
        open_as(u).declare_subscriber(keys.run_space(RUN), lambda s, u=u: wild[u].add(str(s.key_expr)))
    expected = {u: receivable(sc, u) for u in got}
    pubs = [router.declare_publisher(k) for k in owner]

    def send():
        for p in pubs:
            p.put(b"x")

    deadline = time.monotonic() + WAIT
    while any(not expected[u] <= got[u] for u in got) and time.monotonic() < deadline:
        send()
        time.sleep(0.1)
    time.sleep(SETTLE)
    for u in got:
        assert got[u] == expected[u], f"{u}: heard {sorted(got[u] - expected[u])}, missed {sorted(expected[u] - got[u])}"
        assert not wild[u], f"{u}: a wildcard subscription heard {sorted(wild[u])}"


def test_each_agent_queries_only_its_sensed_neighbours_and_only_the_owner_answers(sc, bus, open_as):
    owners = {i: open_as(access.agent_user(i)) for i in sc.ids}
    forgers = {i: open_as(access.agent_user(i)) for i in sc.ids}
    for i in sc.ids:
        owners[i].declare_queryable(keys.status(RUN, i), lambda q, i=i: q.reply(q.key_expr, f"agent-{i}"))
        for j in sc.ids:
            if j != i:  # agent i pretends to answer for agent j
                forgers[i].declare_queryable(keys.status(RUN, j), lambda q, i=i: q.reply(q.key_expr, f"forged-{i}"))
    world, control = open_as(access.WORLD), open_as(access.CONTROL)

    def answers(session, j):
        return {r.ok.payload.to_string() for r in session.get(keys.status(RUN, j), timeout=2.0) if r.ok is not None}

    deadline = time.monotonic() + WAIT
    for i in sc.ids:
        for j in sc.ids:
            if j == i:
                continue
            want = {f"agent-{j}"} if j in sc.out_neighbours(i) else set()
            got = answers(owners[i], j)
            while want and not got and time.monotonic() < deadline:  # declarations still travelling
                got = answers(owners[i], j)
            assert got == want, f"agent {i} asking for agent {j}'s status got {got}"
    for j in sc.ids:
        assert answers(world, j) == set() and answers(control, j) == set()


def test_the_world_sees_each_agents_token_and_no_agent_sees_the_others(sc, bus, open_as):
    world = open_as(access.WORLD)
    seen: set[str] = set()
    world.liveliness().declare_subscriber(keys.alive_agents(RUN), lambda s: seen.add(str(s.key_expr)), history=True)
    snoop: set[str] = set()
    open_as("agent-2").liveliness().declare_subscriber(keys.alive_agents(RUN), lambda s: snoop.add(str(s.key_expr)),
                                                       history=True)
    for i in sc.ids:
        open_as(access.agent_user(i)).liveliness().declare_token(keys.alive_agent(RUN, i))
    want = {keys.alive_agent(RUN, i) for i in sc.ids}
    deadline = time.monotonic() + WAIT
    while seen != want and time.monotonic() < deadline:
        time.sleep(0.05)
    assert seen == want
    time.sleep(SETTLE)
    assert not snoop, f"agent 2 saw the tokens {sorted(snoop)}"


def test_only_the_owner_of_a_token_declares_it(sc, bus, open_as):
    """Every user declares every liveliness token but its own: none reaches the router's
    own (unfiltered) session or the world; then the owners do, and all do."""
    router, _, _ = bus
    owner = {keys.alive_agent(RUN, i): access.agent_user(i) for i in sc.ids}
    owner[keys.alive_world(RUN)] = access.WORLD
    for u in access.users(sc):
        forger = open_as(u)
        for key, o in owner.items():
            if o != u:
                forger.liveliness().declare_token(key)
    at_router: set[str] = set()
    router.liveliness().declare_subscriber(keys.run_space(RUN), lambda s: at_router.add(str(s.key_expr)), history=True)
    world = open_as(access.WORLD)
    seen: set[str] = set()
    world.liveliness().declare_subscriber(keys.alive_agents(RUN), lambda s: seen.add(str(s.key_expr)), history=True)
    time.sleep(SETTLE)
    assert not at_router and not seen, f"forged tokens arrived: {sorted(at_router | seen)}"
    for key, o in owner.items():
        open_as(o).liveliness().declare_token(key)
    deadline = time.monotonic() + WAIT
    while (at_router != set(owner) or len(seen) < sc.n) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert at_router == set(owner)
    assert seen == {keys.alive_agent(RUN, i) for i in sc.ids}


def test_every_process_sees_the_launchers_token_and_only_control_asks_who_is_alive(sc, bus, open_as):
    """The launcher's token (declared by the router's own session) reaches the world and
    every agent, which stop when it goes; `formation status` (the control user) may ask
    which of the run's processes are alive, an agent may not."""
    router, _, _ = bus
    token = router.liveliness().declare_token(keys.alive_launcher(RUN))
    try:
        seen: dict[str, set] = {}
        for u in (access.WORLD, *(access.agent_user(i) for i in sc.ids)):
            got = seen[u] = set()
            open_as(u).liveliness().declare_subscriber(keys.alive_launcher(RUN),
                                                       lambda s, got=got: got.add(str(s.key_expr)), history=True)
        agent_token = open_as("agent-3").liveliness().declare_token(keys.alive_agent(RUN, 3))  # kept: alive
        deadline = time.monotonic() + WAIT
        while not all(seen.values()) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert all(s == {keys.alive_launcher(RUN)} for s in seen.values()), seen

        sessions = {u: open_as(u) for u in (access.CONTROL, "agent-2")}

        def alive(user: str) -> set[str]:
            return {str(r.ok.key_expr) for r in sessions[user].liveliness().get(keys.alive_all(RUN), timeout=2.0)
                    if r.ok is not None}
        deadline = time.monotonic() + WAIT
        while alive(access.CONTROL) != {keys.alive_launcher(RUN), keys.alive_agent(RUN, 3)}:
            assert time.monotonic() < deadline, alive(access.CONTROL)
            time.sleep(0.1)
        assert alive("agent-2") == set()
        agent_token.undeclare()
    finally:
        token.undeclare()


# What the tests above check, by (flow, message) of the generator's rules: a rule of a new
# kind must come with a test of its effect.
TESTED = {
    ("ingress", "put"): "test_each_user_puts_only_on_its_own_keys",
    ("egress", "declare_subscriber"): "test_each_user_puts_only_on_its_own_keys (a publisher sends only to a "
                                      "subscriber it was told of)",
    ("ingress", "declare_subscriber"): "test_each_user_hears_only_what_its_part_needs",
    ("egress", "put"): "test_each_user_hears_only_what_its_part_needs",
    ("ingress", "declare_queryable"): "test_each_agent_queries_only_its_sensed_neighbours_and_only_the_owner_answers",
    ("egress", "query"): "test_each_agent_queries_only_its_sensed_neighbours_and_only_the_owner_answers",
    ("ingress", "reply"): "test_each_agent_queries_only_its_sensed_neighbours_and_only_the_owner_answers",
    ("ingress", "query"): "test_each_agent_queries_only_its_sensed_neighbours_and_only_the_owner_answers",
    ("egress", "reply"): "test_each_agent_queries_only_its_sensed_neighbours_and_only_the_owner_answers",
    ("ingress", "liveliness_token"): "test_only_the_owner_of_a_token_declares_it",
    ("ingress", "declare_liveliness_subscriber"): "test_the_world_sees_each_agents_token_and_no_agent_sees_the_others",
    ("egress", "liveliness_token"): "test_the_world_sees_each_agents_token_and_no_agent_sees_the_others",
    ("ingress", "liveliness_query"): "test_every_process_sees_the_launchers_token_and_only_control_asks_who_is_alive",
}


def test_every_kind_of_rule_the_generator_emits_is_tested_here(sc):
    rules = access.access_rules(sc, RUN)
    assert rules["default_permission"] == "deny" and rules["enabled"] is True
    assert all(r["permission"] == "allow" for r in rules["rules"])
    emitted = {(flow, m) for r in rules["rules"] for flow in r["flows"] for m in r["messages"]}
    assert emitted <= set(TESTED), f"untested kinds of rule: {sorted(emitted - set(TESTED))}"
    # Every user of the run has a subject and a policy, and nothing names the whole run.
    assert {s["id"] for s in rules["subjects"]} == set(access.users(sc))
    assert not any(k == keys.run_space(RUN) for r in rules["rules"] for k in r["key_exprs"])


def test_a_message_beyond_the_links_bound_is_dropped_and_one_within_arrives(sc, bus, open_as):
    """zenoh's default bound is 1 GiB; ours is MAX_MESSAGE, above the wire's own bound so
    that an oversized message still arrives to be counted (bus/wire.py)."""
    router, _, _ = bus
    got: list[int] = []
    sub = router.declare_subscriber(keys.control_fault(RUN), lambda s: got.append(len(s.payload.to_bytes())))
    control = open_as(access.CONTROL)
    pub = control.declare_publisher(keys.control_fault(RUN))
    fits, too_big = wire.MAX_PAYLOAD + 1, 2 * MAX_MESSAGE
    deadline = time.monotonic() + WAIT
    while fits not in got and time.monotonic() < deadline:
        pub.put(b"\0" * too_big)
        pub.put(b"\0" * fits)
        time.sleep(0.1)
    time.sleep(SETTLE)
    assert fits in got and too_big not in got
    sub.undeclare()


def test_a_host_daemons_user_carries_its_run_and_nothing_else(sc, tmp_path):
    """The hosts' rule (for `formation host`, issue 10): a host's router relays anything of
    its run, since its own copy of the rules filters its own clients; not another run's."""
    creds = access.make_credentials(sc, hosts=("beta",))
    dictionary = access.write_credentials(tmp_path, creds)
    endpoint = free_tcp_endpoint()
    conf = access.enforce(router_config([endpoint]), dictionary, access.access_rules(sc, RUN, hosts=("beta",)))
    other = keys.command("otherrun", 3)
    with zenoh.open(conf) as router, \
            zenoh.open(access.authenticate(client_config([endpoint]), creds["host-beta"])) as host:
        got: set[str] = set()
        for k in (keys.command(RUN, 3), keys.sensing(RUN, 1), other):
            router.declare_subscriber(k, lambda s: got.add(str(s.key_expr)))
        pubs = [host.declare_publisher(k) for k in (keys.command(RUN, 3), keys.sensing(RUN, 1), other)]
        collect_until(got, {keys.command(RUN, 3), keys.sensing(RUN, 1)}, lambda: [p.put(b"x") for p in pubs])
    assert got == {keys.command(RUN, 3), keys.sensing(RUN, 1)}
    rules = access.access_rules(sc, RUN, hosts=("beta",))
    assert {(f, m) for r in rules["rules"] for f in r["flows"] for m in r["messages"]} <= set(TESTED) | HOSTS_ONLY


# Kinds only the hosts' rule and the relay's emit. Each is one grant of every kind on the
# run's keys; the tests check the hosts' scope (this run's keys, not another's) with puts,
# and the relay's effect with puts both ways.
HOSTS_ONLY = {("ingress", m) for m in ("delete", "liveliness_query")} | {("egress", m) for m in (
    "delete", "declare_queryable", "liveliness_query", "declare_liveliness_subscriber")}


def test_a_runs_router_on_a_host_lets_its_link_to_the_hosts_router_carry_the_run(sc, tmp_path):
    """A host daemon's router of one run (hosts/daemon.py) links to the daemon's own
    router through a unix socket; the relay rule lets that link carry the run both ways,
    while the agents on the run's router keep their own rules."""
    creds = {u: c for u, c in access.make_credentials(sc).items() if u.startswith("agent-")}
    dictionary = access.write_credentials(tmp_path, creds)
    relay_ep = f"unixsock-stream/{tmp_path}/relay.sock"
    with zenoh.open(router_config([relay_ep])) as host:
        relay = str(host.info.zid())
        endpoint = free_tcp_endpoint()
        rules = access.access_rules(sc, RUN, relay=relay)
        conf = access.enforce(router_config([endpoint], [relay_ep]), dictionary, rules, access.max_sessions(sc))
        with zenoh.open(conf) as run_router, \
                zenoh.open(access.authenticate(client_config([endpoint]), creds["agent-3"])) as agent3:
            assert relay in {str(z) for z in run_router.info.routers_zid()}
            got: set[tuple[str, str]] = set()  # (who heard, key)
            for k in (keys.command(RUN, 3), keys.command(RUN, 4)):
                host.declare_subscriber(k, lambda s: got.add(("host", str(s.key_expr))))
            for k in (keys.sensing(RUN, 3), keys.sensing(RUN, 2)):
                agent3.declare_subscriber(k, lambda s: got.add(("agent-3", str(s.key_expr))))
            pubs = [agent3.declare_publisher(k) for k in (keys.command(RUN, 3), keys.command(RUN, 4))]
            pubs += [host.declare_publisher(k) for k in (keys.sensing(RUN, 3), keys.sensing(RUN, 2))]
            expected = {("host", keys.command(RUN, 3)), ("agent-3", keys.sensing(RUN, 3))}
            collect_until(got, expected, lambda: [p.put(b"x") for p in pubs])
    assert got == expected, f"forged: {sorted(got - expected)}; lost: {sorted(expected - got)}"
    relay_rule = next(r for r in rules["rules"] if r["id"] == access.RELAY)
    assert relay_rule["key_exprs"] == [keys.run_space(RUN)]
    assert {(f, m) for r in rules["rules"] for f in r["flows"] for m in r["messages"]} <= set(TESTED) | HOSTS_ONLY


def test_a_session_over_tcp_that_claims_the_relays_zid_gets_only_its_users_rights(sc, tmp_path):
    """The relay's subject is its zid and the unix socket together; a run's router listens on
    TCP only, so a session that names itself with that zid still comes over TCP. (While
    the relay is linked, zenoh refuses a second session under its zid anyway.)"""
    creds = {u: c for u, c in access.make_credentials(sc).items() if u.startswith("agent-")}
    dictionary = access.write_credentials(tmp_path, creds)
    zid = "5eed" * 8
    endpoint = free_tcp_endpoint()
    conf = access.enforce(router_config([endpoint]), dictionary, access.access_rules(sc, RUN, relay=zid))
    claim = access.authenticate(client_config([endpoint]), creds["agent-2"])
    claim.insert_json5("id", json.dumps(zid))
    with zenoh.open(conf) as run_router, zenoh.open(claim) as claimer, \
            zenoh.open(access.authenticate(client_config([endpoint]), creds["agent-4"])) as agent4:
        assert str(claimer.info.zid()) == zid
        got: set[tuple[str, str]] = set()  # (who put, key)
        run_router.declare_subscriber(keys.command(RUN, 4), lambda s: got.add((s.payload.to_string(), str(s.key_expr))))
        pubs = [(name, s.declare_publisher(keys.command(RUN, 4))) for name, s in (("claimer", claimer),
                                                                                   ("agent-4", agent4))]
        expected = {("agent-4", keys.command(RUN, 4))}
        collect_until(got, expected, lambda: [p.put(name) for name, p in pubs])
    assert got == expected, f"forged: {sorted(got - expected)}; lost: {sorted(expected - got)}"
