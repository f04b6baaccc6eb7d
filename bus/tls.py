"""TLS between hosts, with mutual certificates from the swarm's own authority
(docs/security.md), and the rule for endpoints that leave the machine.

A host's *bundle* is one JSON file, readable by its owner only (0600), holding PEM text:
the swarm authority's certificate (`ca`), the host's certificate (`cert`) and its private
key (`key`); `formation keys init` and `formation keys issue` write them. The zenoh
configuration takes the PEM text itself (the `*_base64` keys), so no key file is copied.

Off loopback every endpoint is `tls/`: a `tcp/` (or any other unencrypted) endpoint on
another address is refused unless the user says `--insecure`.
"""

from __future__ import annotations

import base64
import ipaddress
import json
from dataclasses import dataclass
from pathlib import Path

import zenoh

from formation_swarm.bus.access import read_private

LOOPBACK_NAMES = ("localhost",)


@dataclass(frozen=True)
class Bundle:
    name: str
    ca: str  # PEM
    cert: str  # PEM
    key: str  # PEM
    password: str = ""  # a host's: its router's link password (launcher.keys.host_password), "" for none

    def __repr__(self) -> str:
        return f"Bundle(name={self.name!r}, key=<hidden>)"

    def as_json(self) -> str:
        out = {"name": self.name, "ca": self.ca, "cert": self.cert, "key": self.key}
        return json.dumps(out | ({"password": self.password} if self.password else {}), indent=1)


def read_bundle(path: Path) -> Bundle:
    """A host's bundle (OSError, ValueError): its owner alone may read it."""
    path = Path(path)
    text = read_private(path)
    try:
        raw = json.loads(text)
    except ValueError as exc:
        raise ValueError(f"{path}: not a key bundle ({exc})") from None
    if not isinstance(raw, dict) or not {"name", "ca", "cert", "key"} <= set(raw) <= {"name", "ca", "cert", "key",
                                                                                       "password"}:
        raise ValueError(f"{path}: a key bundle has the fields name, ca, cert, key (and a host's password)")
    if not isinstance(raw.get("password", ""), str):
        raise ValueError(f"{path}: password: expected text")
    for field in ("ca", "cert", "key"):
        if not isinstance(raw[field], str) or "-----BEGIN " not in raw[field]:
            raise ValueError(f"{path}: {field}: expected PEM text")
    return Bundle(str(raw["name"]), raw["ca"], raw["cert"], raw["key"], raw.get("password", ""))


def _b64(pem: str) -> str:
    return json.dumps(base64.b64encode(pem.encode()).decode())


def use_tls(conf: zenoh.Config, bundle: Bundle) -> zenoh.Config:
    """Mutual TLS on both sides of this process's `tls/` links: it presents its host
    certificate when it listens and when it connects, and accepts only peers whose
    certificate the swarm's authority signed.

    Names are not checked against the address connected to (`verify_name_on_connect`
    false): hosts are reached by address, and every certificate of the swarm's authority
    is a host of the swarm (docs/security.md says what that leaves open)."""
    prefix = "transport/link/tls/"
    conf.insert_json5(prefix + "root_ca_certificate_base64", _b64(bundle.ca))
    for side in ("listen", "connect"):
        conf.insert_json5(f"{prefix}{side}_private_key_base64", _b64(bundle.key))
        conf.insert_json5(f"{prefix}{side}_certificate_base64", _b64(bundle.cert))
    conf.insert_json5(prefix + "enable_mtls", "true")
    conf.insert_json5(prefix + "verify_name_on_connect", "false")
    return conf


# --- which endpoints may be plain --------------------------------------------------------


def _host(endpoint: str) -> str:
    """The address of `proto/address:port` (IPv6 in brackets), without metadata."""
    rest = endpoint.split("/", 1)[1].split("#")[0].split("?")[0]
    if rest.startswith("["):
        return rest[1:rest.index("]")]
    return rest.rsplit(":", 1)[0]


def is_loopback(endpoint: str) -> bool:
    try:
        host = _host(endpoint)
    except (IndexError, ValueError):
        return False
    if host in LOOPBACK_NAMES:
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def plain_off_loopback(endpoints) -> list[str]:
    """The endpoints that would carry the run unencrypted off this machine."""
    out = []
    for e in endpoints:
        proto = e.split("/", 1)[0]
        if proto != "tls" and not is_loopback(e):
            out.append(e)
    return out


class InsecureEndpoint(ValueError):
    """A `tcp/` endpoint off loopback without `--insecure` (the CLI exits 2)."""


def link_keys(endpoints, keys: Path | None, insecure: bool) -> tuple[Bundle | None, str | None]:
    """This process's key bundle for its links (None without `keys`) and the warning to
    print once (None): off loopback only tls/, unless `insecure`; a tls/ endpoint needs a
    bundle. Raises InsecureEndpoint, ValueError or OSError, each said in one line."""
    warning = check_endpoints(endpoints, insecure)
    bundle = read_bundle(keys) if keys is not None else None
    if bundle is None and any(str(e).startswith("tls/") for e in endpoints):
        raise ValueError("a tls/ endpoint needs this host's key bundle: --keys FILE (formation keys)")
    return bundle, warning


def check_endpoints(endpoints, insecure: bool) -> str | None:
    """Raise InsecureEndpoint for an unencrypted endpoint off loopback; with `insecure`,
    return the warning to print once instead (None if there is nothing to warn about)."""
    plain = plain_off_loopback(endpoints)
    if not plain:
        return None
    if not insecure:
        raise InsecureEndpoint(f"{', '.join(plain)}: an endpoint off loopback must be tls/ "
                               f"(formation keys init; --keys FILE), or pass --insecure")
    return (f"warning: {', '.join(plain)}: unencrypted off loopback (--insecure); anyone on the path can read "
            f"and alter the run's messages\n")
