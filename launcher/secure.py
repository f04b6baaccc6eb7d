"""The launcher's side of a run's access control (docs/security.md): it makes the run's
credentials, gives the router its dictionary and rules, hands each child its own
credentials file, and removes them all when the run ends.
"""

from __future__ import annotations

import json
from pathlib import Path

import zenoh

from bus import access
from bus.session import client_config

ACCESS_FILE = "access.json"  # the run's access rules (no secret), for the curious and for tests


class RunAccess:
    """Credentials and rules of one run; `close()` removes the secrets."""

    def __init__(self, run_dir: Path, scenario, run_id: str, hosts: tuple[str, ...] = ()):
        self.run_dir = Path(run_dir)
        self.creds = access.make_credentials(scenario, hosts)
        self.dictionary = access.write_credentials(self.run_dir, self.creds)
        self.rules = access.access_rules(scenario, run_id, hosts)
        self.max_sessions = access.max_sessions(scenario, hosts)
        (self.run_dir / ACCESS_FILE).write_text(json.dumps(self.rules, indent=1))

    def router(self, conf: zenoh.Config) -> zenoh.Config:
        return access.enforce(conf, self.dictionary, self.rules, self.max_sessions)

    def child_args(self, role: str) -> list[str]:
        """`--credentials FILE` for a child named `role` ("world", "agent-3", "agent-3.r1")."""
        return ["--credentials", str(access.credential_path(self.run_dir, role.split(".")[0]))]

    def close(self) -> None:
        access.remove_credentials(self.run_dir)


def control_config(run_dir: Path, endpoints: list[str]) -> zenoh.Config:
    """A client session with the launcher's control credentials, read from the run folder
    (`formation fault`, `formation stop`). FileNotFoundError if the run has none (ended)."""
    path = access.credential_path(run_dir, access.CONTROL)
    if not path.exists():
        raise FileNotFoundError(f"{path}: no control credentials (has the run ended?)")
    return access.authenticate(client_config(endpoints), access.read_credential(path))
