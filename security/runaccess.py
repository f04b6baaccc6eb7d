"""The launcher's side of a run's access control (docs/security.md): it makes the run's
credentials, gives the router its dictionary and rules, hands each child its own
credentials file, and removes them all when the run ends. With a host key bundle
(`--keys`), the router's `tls/` links use it, and a copy in the run's secrets folder lets
the children and `formation fault` connect over TLS too.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import TextIO

import zenoh

from formation_swarm.bus import access
from formation_swarm.bus.session import client_config
from formation_swarm.bus.tls import read_bundle, use_tls
from formation_swarm.rundir.folder import ACCESS_FILE
from formation_swarm.security.authority import host_password

TLS_FILE = "tls.json"  # in the secrets folder: this host's bundle, for the run's own clients
OPEN_FILE = "open"  # in the secrets folder of a run whose router admits anyone (agents on host daemons)


def tls_path(run_dir: Path) -> Path:
    return access.credentials_dir(run_dir) / TLS_FILE


class RunAccess:
    """Credentials and rules of one run; `close()` removes the secrets."""

    def __init__(self, run_dir: Path, scenario, run_id: str, hosts: dict[str, str] | None = None,
                 keys: Path | None = None, enforce: bool = True):
        """`hosts`: each placed host's link password (launcher.keys.host_password)."""
        hosts = dict(hosts or {})
        self.run_dir = Path(run_dir)
        self.enforce = enforce  # False: the router admits anyone (a run with agents on host daemons)
        self.bundle = read_bundle(keys) if keys is not None else None
        self.creds = access.make_credentials(scenario, tuple(hosts)) if enforce else {}
        for name, password in hosts.items():
            self.creds[access.host_user(name)] = access.Credential(access.host_user(name), password)
        self.dictionary = access.write_credentials(self.run_dir, self.creds)
        if not enforce:
            access.write_private(access.credentials_dir(self.run_dir) / OPEN_FILE, "no credentials: see docs/security.md\n")
        if self.bundle is not None:
            access.write_private(tls_path(self.run_dir), self.bundle.as_json())
        self.rules = access.access_rules(scenario, run_id, tuple(hosts))
        self.max_sessions = access.max_sessions(scenario, tuple(hosts))
        access.write_file(self.run_dir / ACCESS_FILE, json.dumps(self.rules, indent=1))

    @classmethod
    def for_run(cls, run_dir: Path, scenario, run_id: str, hosts: tuple[str, ...], keys: Path | None,
                stream: TextIO) -> RunAccess:
        """A run's access. A host daemon outlives runs: it proves itself with the link
        password in its key bundle, which the launcher derives from the swarm's authority
        beside its own bundle (`keys`). Without that authority a run with hosts is open,
        and `stream` is told so."""
        if not hosts:
            return cls(run_dir, scenario, run_id, keys=keys)
        authority = Path(keys).parent if keys is not None else None
        if authority is not None and (authority / "ca.key").exists():
            return cls(run_dir, scenario, run_id, {h: host_password(authority, h) for h in hosts}, keys)
        stream.write("warning: a run with --place and no swarm authority beside --keys enforces no credentials "
                     "or access control: run it on a network you trust (docs/security.md)\n")
        return cls(run_dir, scenario, run_id, keys=keys, enforce=False)

    def router(self, conf: zenoh.Config) -> zenoh.Config:
        if self.bundle is not None:
            use_tls(conf, self.bundle)
        if not self.enforce:
            return conf
        return access.enforce(conf, self.dictionary, self.rules, self.max_sessions)

    def child_args(self, role: str) -> list[str]:
        """`--credentials FILE` (and `--keys FILE`) for a child named `role` ("world",
        "agent-3", "agent-3.r1")."""
        args = ["--credentials", str(access.credential_path(self.run_dir, role.split(".")[0]))] if self.enforce else []
        return args + (["--keys", str(tls_path(self.run_dir))] if self.bundle is not None else [])

    def close(self) -> None:
        access.remove_credentials(self.run_dir)


def bridge_args(run_dir: Path) -> list[str]:
    """`--credentials FILE` (the run's `bridge` user) and `--keys FILE` for a bridge process
    (`formation bridge ros2`); FileNotFoundError if the run has no credentials (ended)."""
    secrets = access.credentials_dir(run_dir)
    path = access.credential_path(run_dir, access.BRIDGE)
    if (secrets / OPEN_FILE).exists():  # a run that enforces nothing
        args = []
    elif not path.exists():
        raise FileNotFoundError(f"{path}: no bridge credentials (has the run ended?)")
    else:
        args = ["--credentials", str(path)]
    return args + (["--keys", str(tls_path(run_dir))] if tls_path(run_dir).exists() else [])


def control_config(run_dir: Path, endpoints: list[str], slot: int = 0) -> zenoh.Config:
    """A client session with the launcher's control credentials, read from the run folder
    (`formation fault`, `formation stop`), in session slot `slot` of the control user (below
    `access.session_quota(access.CONTROL)`: a launcher's router closes a session of any
    other zid, security/guard.py). FileNotFoundError if the run has none (ended)."""
    path = access.credential_path(run_dir, access.CONTROL)
    if (access.credentials_dir(run_dir) / OPEN_FILE).exists():  # a run that enforces nothing
        conf = client_config(endpoints)
    elif not path.exists():
        raise FileNotFoundError(f"{path}: no control credentials (has the run ended?)")
    else:
        conf = access.authenticate(client_config(endpoints), access.read_credential(path), slot)
    if tls_path(run_dir).exists():
        use_tls(conf, read_bundle(tls_path(run_dir)))
    return conf
