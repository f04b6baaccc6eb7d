"""Who may do what on the bus: per-run credentials and the access control generated from
the scenario (docs/security.md).

Every process of a run (the world, each agent, the launcher's control client, each host
daemon) authenticates to the router with its own user and a fresh random secret (zenoh's
`transport/auth/usrpwd`); the router checks them against a dictionary file. The router's
access control (`access_control`, default deny) then lets each user do only what its part
of the algorithm needs; the rules are built here from the scenario's graphs, with the key
strings of `bus.keys`:

- agent i puts only on its own keys (command, status, round, agreed, evasion, ack), declares
  only its own liveliness token and its own status queryable, subscribes only to its own
  sensing, its sensed neighbours' status and evasion notices, its communication
  neighbours' rounds and results (agreed), the acks of the agents that sense it and the world's fault notices,
  and queries only its sensed neighbours' status;
- the world puts sensing, progress and fault notices, reads every agent's command and
  liveness, and reads the control keys;
- the control user (`formation fault`, `formation stop`) alone puts on the control keys;
- the bridge user (`formation bridge ros2`) only reads: the world's state and the
  launcher's liveliness token; it may put nothing.

A denied message is dropped by the router without a word to the sender. The launcher's own
session inside the router is no transport and is not filtered. A host daemon gives each run
its own router with the same rules, for the agents placed on it (hosts/daemon.py).

Secrets never go on a command line: each process gets a 0600 file in a 0700 folder of the
run (`credentials_dir`), named by `--credentials FILE`.
"""

from __future__ import annotations

import contextlib
import hashlib
import hmac
import json
import os
import secrets
import shutil
import stat
from dataclasses import dataclass
from pathlib import Path

import zenoh

from formation_swarm.bus import keys

WORLD = "world"
CONTROL = "control"  # the launcher's control client: `formation fault`, `formation stop`
BRIDGE = "bridge"  # `formation bridge ros2`: reads what it republishes, puts nothing
SECRETS_DIR = "secrets"  # inside the run folder, 0700
DICTIONARY = "router-users.txt"  # the router's user:password dictionary, 0600
MAX_SESSIONS_SLACK = 64  # sessions beyond the quotas: ones the launcher's guard is about to close
# Sessions each user may hold at once on the launcher's router (security/guard.py), by
# the kind of user (its name up to the first '-'): what its part needs. A restarted agent
# needs one while its old session may still be open. Add a row for a new kind of user.
SESSION_QUOTA = {"world": 1, "agent": 2, "control": 4, "host": 2, "bridge": 2}  # a bridge: one, and one closing
RELAY = "relay"  # a host daemon's router, as its routers of each run see it (hosts/daemon.py)
UNIX_LINK = "unixsock-stream"  # zenoh's unix-socket protocol: the only link a relay comes over


def agent_user(agent: int) -> str:
    return keys.sender_name(agent)


def host_user(name: str) -> str:
    if not name or any(c in name for c in ":/*$?#\n\r \t"):
        raise ValueError(f"host name: not usable as a user name: {name!r}")
    return f"host-{name}"


@dataclass(frozen=True)
class Credential:
    user: str
    password: str

    def __post_init__(self) -> None:
        for field, value in (("user", self.user), ("password", self.password)):
            if not value or any(c in value for c in ":\n\r \t"):
                raise ValueError(f"{field}: empty or holds ':' or whitespace")

    def __repr__(self) -> str:  # never print a secret by accident
        return f"Credential(user={self.user!r}, password=<hidden>)"


def users(scenario, hosts: tuple[str, ...] = ()) -> tuple[str, ...]:
    """Every user of a run: the world, each agent, the control client, the bridge, each host."""
    return (WORLD, *(agent_user(i) for i in scenario.ids), CONTROL, BRIDGE, *(host_user(h) for h in hosts))


def new_credential(user: str) -> Credential:
    """A fresh credential: 256 random bits (`secrets`)."""
    return Credential(user, secrets.token_urlsafe(32))


def make_credentials(scenario, hosts: tuple[str, ...] = ()) -> dict[str, Credential]:
    """Fresh credentials for one run, one per user."""
    return {u: new_credential(u) for u in users(scenario, hosts)}


def credentials_dir(run_dir: Path) -> Path:
    return Path(run_dir) / SECRETS_DIR


def credential_path(run_dir: Path, user: str) -> Path:
    return credentials_dir(run_dir) / f"{user}.cred"


def private_dir(path: Path) -> Path:
    """`path` as a folder only its owner can enter (0700), made if missing."""
    path.mkdir(parents=True, mode=0o700, exist_ok=True)
    os.chmod(path, 0o700)
    return path


FILE_MODE = 0o640  # a run's files that are no secret (logs, numbers, the scenario): the owner and its group read


def open_file(path: Path, mode: int = FILE_MODE, flags: int = os.O_WRONLY | os.O_TRUNC) -> int:
    """A descriptor of `path` for writing, created if missing, with `mode` whatever the
    umask, never through a symlink (O_NOFOLLOW: a symlink planted there is refused with
    ELOOP instead of writing into its target)."""
    fd = os.open(path, flags | os.O_CREAT | os.O_NOFOLLOW | os.O_CLOEXEC, mode)
    try:
        os.fchmod(fd, mode)
    except OSError:
        os.close(fd)
        raise
    return fd


def write_file(path: Path, data: str | bytes, mode: int = FILE_MODE) -> None:
    """Write `data` (text as UTF-8) to `path` as a new file with `mode` whatever the umask:
    created beside it under a fresh name (`O_EXCL | O_NOFOLLOW`), then renamed into place.
    A file or a symlink planted at `path` beforehand is replaced, never written into (its
    owner, mode and target stay as they were; rename does not follow a symlink), and a
    reader sees the old file or the whole new one."""
    path = Path(path)
    raw = data.encode() if isinstance(data, str) else bytes(data)
    tmp = path.with_name(f".{path.name}.{secrets.token_hex(6)}.new")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW | os.O_CLOEXEC, mode)
    try:
        with os.fdopen(fd, "wb") as f:
            os.fchmod(f.fileno(), mode)
            f.write(raw)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


def write_private(path: Path, text: str) -> None:
    """Write `text` to a new file only its owner can read (see `write_file`)."""
    write_file(path, text, 0o600)


def write_credentials(run_dir: Path, creds: dict[str, Credential]) -> Path:
    """A fresh 0700 `secrets/` folder in the run: one 0600 `<user>.cred` file per user and
    the router's dictionary. Returns the dictionary's path."""
    folder = credentials_dir(run_dir)
    remove_credentials(run_dir)
    private_dir(folder)
    for c in creds.values():
        write_private(credential_path(run_dir, c.user), f"{c.user}:{c.password}\n")
    dictionary = folder / DICTIONARY
    write_private(dictionary, "".join(f"{c.user}:{c.password}\n" for c in creds.values()))
    return dictionary


def remove_credentials(run_dir: Path) -> None:
    folder = credentials_dir(run_dir)
    if folder.is_symlink() or folder.is_file():
        folder.unlink()
    elif folder.exists():
        shutil.rmtree(folder)


def read_private(path: Path) -> str:
    """The text of a file only its owner may read (OSError; ValueError if others can)."""
    fd = os.open(path, os.O_RDONLY | os.O_NOFOLLOW)
    with os.fdopen(fd) as f:
        mode = os.fstat(f.fileno()).st_mode
        if mode & (stat.S_IRWXG | stat.S_IRWXO):
            raise ValueError(f"{path}: readable by others (mode {stat.filemode(mode)}); expected 0600")
        return f.read()


def read_credential(path: Path) -> Credential:
    """One `user:password` line from a file only its owner can read (OSError, ValueError)."""
    path = Path(path)
    text = read_private(path).strip()
    user, sep, password = text.partition(":")
    if not sep:
        raise ValueError(f"{path}: expected one user:password line")
    return Credential(user, password)


# --- zenoh configuration pieces ----------------------------------------------------------


def session_quota(user: str) -> int:
    """Sessions `user` may hold at once on a launcher's router (`SESSION_QUOTA`)."""
    return SESSION_QUOTA.get(user.split("-", 1)[0], 1)


def session_zid(cred: Credential, slot: int) -> str:
    """The zid of `cred`'s session number `slot` (below its quota) over the network: an HMAC
    of the slot under its password, so that only a holder of the credential can claim one
    of its user's zids (zenoh zids: 128 bits in hex, no leading zero)."""
    h = hmac.new(cred.password.encode(), f"zid {cred.user} {int(slot)}".encode(), hashlib.sha256).hexdigest()[:32]
    return "1" + h[1:] if h[0] == "0" else h


def session_zids(creds: dict[str, Credential]) -> dict[str, str]:
    """zid -> user: every zid the run's users may claim on the launcher's router."""
    return {session_zid(c, k): c.user for c in creds.values() for k in range(session_quota(c.user))}


def authenticate(conf: zenoh.Config, cred: Credential, slot: int | None = None) -> zenoh.Config:
    """A client's (or a linking router's) user and password; with `slot`, the zid of that
    session slot of the user (`session_zid`), which a launcher's router over TCP or TLS
    requires (security/guard.py)."""
    conf.insert_json5("transport/auth/usrpwd/user", json.dumps(cred.user))
    conf.insert_json5("transport/auth/usrpwd/password", json.dumps(cred.password))
    if slot is not None:
        conf.insert_json5("id", json.dumps(session_zid(cred, slot)))
    return conf


def enforce(conf: zenoh.Config, dictionary: Path, rules: dict, max_sessions: int | None = None) -> zenoh.Config:
    """A router that admits only the users of `dictionary` and filters with `rules`."""
    conf.insert_json5("transport/auth/usrpwd/dictionary_file", json.dumps(str(dictionary)))
    conf.insert_json5("access_control", json.dumps(rules))
    if max_sessions is not None:
        conf.insert_json5("transport/unicast/max_sessions", str(int(max_sessions)))
    return conf


# --- access control from the scenario ----------------------------------------------------


def grants(scenario, run: str) -> dict[str, dict[tuple[str, str], tuple[str, ...]]]:
    """user -> {(flow, message): key expressions}: everything a user may do, and nothing
    else (the router denies the rest). Flows as the router sees them: "ingress" from the
    user, "egress" to it."""
    out: dict[str, dict[tuple[str, str], tuple[str, ...]]] = {}

    def allow(user: str, flow: str, message: str, key_exprs) -> None:
        if not key_exprs:  # e.g. the leader senses nobody: nothing to grant
            return
        got = out.setdefault(user, {}).setdefault((flow, message), ())
        out[user][(flow, message)] = got + tuple(k for k in key_exprs if k not in got)

    def publishes(user: str, key_exprs) -> None:
        # Egress subscriber declarations on what it may put: a client publisher learns
        # from them that the key has a subscriber (zenoh's write-side filtering).
        allow(user, "ingress", "put", key_exprs)
        allow(user, "egress", "declare_subscriber", key_exprs)

    def subscribes(user: str, key_exprs) -> None:
        allow(user, "ingress", "declare_subscriber", key_exprs)
        allow(user, "egress", "put", key_exprs)

    for i in scenario.ids:
        u = agent_user(i)
        sensed, sensing_me, comm = scenario.out_neighbours(i), scenario.in_neighbours(i), scenario.comm_neighbours(i)
        publishes(u, [keys.command(run, i), keys.status(run, i), keys.round_(run, i), keys.agreed(run, i),
                      keys.evasion(run, i), keys.ack(run, i)])
        # The world reads every command with one wildcard subscriber; the router tells each
        # agent about it under that key (else agent i's publisher sees no subscriber).
        allow(u, "egress", "declare_subscriber", [keys.all_commands(run)])
        subscribes(u, [keys.sensing(run, i), keys.faults(run)]
                   + [keys.status(run, j) for j in sensed]
                   + [keys.evasion(run, j) for j in sensed]
                   + [keys.round_(run, j) for j in comm]
                   + [keys.agreed(run, j) for j in comm]
                   + [keys.ack(run, j) for j in sensing_me])
        # Its own status queryable: declared by it, queried through the router, answered by it.
        allow(u, "ingress", "declare_queryable", [keys.status(run, i)])
        allow(u, "egress", "query", [keys.status(run, i)])
        allow(u, "ingress", "reply", [keys.status(run, i)])
        # Its sensed neighbours' status, asked at start.
        asked = [keys.status(run, j) for j in sensed]
        allow(u, "ingress", "query", asked)
        allow(u, "egress", "reply", asked)
        allow(u, "ingress", "liveliness_token", [keys.alive_agent_processes(run, i)])

    # Every child stops when the launcher's liveliness token goes (bus.lifecycle).
    for u in (WORLD, *(agent_user(i) for i in scenario.ids)):
        allow(u, "ingress", "declare_liveliness_subscriber", [keys.alive_launcher(run)])
        allow(u, "egress", "liveliness_token", [keys.alive_launcher(run)])

    publishes(WORLD, [keys.sensing(run, i) for i in scenario.ids]
              + [keys.progress(run), keys.faults(run), keys.state(run)])
    subscribes(WORLD, [keys.all_commands(run), keys.control_fault(run)])
    allow(WORLD, "ingress", "liveliness_token", [keys.alive_world(run)])
    allow(WORLD, "ingress", "declare_liveliness_subscriber", [keys.alive_agents(run)])
    allow(WORLD, "egress", "liveliness_token", [keys.alive_agents(run)])

    publishes(CONTROL, [keys.control(run)])
    subscribes(CONTROL, [keys.faults(run), keys.progress(run)])
    # `formation status` and `stop`: which of the run's processes are alive, and when the
    # launcher's token goes.
    allow(CONTROL, "ingress", "liveliness_query", [keys.alive_all(run)])
    allow(CONTROL, "egress", "liveliness_token", [keys.alive_all(run)])
    allow(CONTROL, "egress", "reply", [keys.alive_all(run)])
    allow(CONTROL, "ingress", "declare_liveliness_subscriber", [keys.alive_launcher(run)])

    # The bridge: subscribe-only. It finds the launcher's token at start and stops when it goes.
    subscribes(BRIDGE, [keys.state(run)])
    allow(BRIDGE, "ingress", "liveliness_query", [keys.alive_launcher(run)])
    allow(BRIDGE, "egress", "reply", [keys.alive_launcher(run)])
    allow(BRIDGE, "ingress", "declare_liveliness_subscriber", [keys.alive_launcher(run)])
    allow(BRIDGE, "egress", "liveliness_token", [keys.alive_launcher(run)])
    return out


def access_rules(scenario, run: str, hosts: tuple[str, ...] = (), relay: str | None = None) -> dict:
    """The router's `access_control` section: default deny, one subject per user, one rule
    per (user, flow, message). Host daemons' routers relay for their own clients (which
    their own copy of these rules filters), so a host user may carry anything of the run.

    `relay`: the zid of the router this one links to through a unix socket, for a host
    daemon's router of one run (hosts/daemon.py), which links to the daemon's own router:
    that link may carry anything of the run. Its subject is that zid *and* that protocol,
    and the run's router listens on TCP only, so no session opened to it can match: an
    agent that claimed the zid would still come over TCP."""
    rules, subjects, policies = [], [], []
    for user, granted in grants(scenario, run).items():
        ids = []
        for (flow, message), key_exprs in granted.items():
            rid = f"{user} {flow} {message}"
            rules.append({"id": rid, "permission": "allow", "flows": [flow], "messages": [message],
                          "key_exprs": list(key_exprs)})
            ids.append(rid)
        subjects.append({"id": user, "usernames": [user]})
        policies.append({"id": user, "rules": ids, "subjects": [user]})

    def carries(rule: str, key_exprs: list[str], carriers: list[dict]) -> None:
        every = ["put", "delete", "declare_subscriber", "query", "reply", "declare_queryable",
                 "liveliness_token", "liveliness_query", "declare_liveliness_subscriber"]
        rules.append({"id": rule, "permission": "allow", "flows": ["ingress", "egress"], "messages": every,
                      "key_exprs": key_exprs})
        subjects.extend(carriers)
        policies.append({"id": rule, "rules": [rule], "subjects": [c["id"] for c in carriers]})

    if hosts:
        carries("hosts", [keys.run_space(run), *(keys.host_space(h) for h in hosts)],
                [{"id": host_user(h), "usernames": [host_user(h)]} for h in hosts])
    if relay is not None:
        carries(RELAY, [keys.run_space(run)], [{"id": RELAY, "zids": [relay], "link_protocols": [UNIX_LINK]}])
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects, "policies": policies}


def max_sessions(scenario, hosts: tuple[str, ...] = ()) -> int:
    """Sessions the router admits at once: every user's quota and some slack."""
    return sum(map(session_quota, users(scenario, hosts))) + MAX_SESSIONS_SLACK
