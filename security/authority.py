"""`formation keys init` and `formation keys issue NAME --out FILE`: the swarm's own
certificate authority and the hosts' key bundles (docs/security.md).

Made with the `openssl` command (OpenSSL 3), so the project needs no crypto package:
P-256 keys, a self-signed authority valid ten years, host certificates valid two (the
subject's common name and a DNS name are the host's name; `--address` adds IP addresses).

    <keys folder>/ca.pem         the authority's certificate (public)
    <keys folder>/ca.key         the authority's private key (0600): whoever holds it can
                                 make hosts of the swarm
    <keys folder>/<name>.json    this machine's bundle (0600), for `--keys`

`formation keys pem BUNDLE --out DIR` writes a bundle as the PEM files that a program of
its own wants (a Dask scheduler's and worker's `--tls-ca-file`, `--tls-cert`,
`--tls-key`): DIR/ca.pem, DIR/cert.pem and DIR/key.pem (0600), in a 0700 DIR.

The folder is `$XDG_CONFIG_HOME/formation-swarm/keys` (default `~/.config/...`), 0700.
"""

from __future__ import annotations

import hashlib
import hmac
import ipaddress
import os
import re
import shutil
import socket
import subprocess
import sys
import tempfile
from pathlib import Path

from formation_swarm.bus.access import private_dir, write_private
from formation_swarm.bus.tls import Bundle

CA_DAYS = 3650
HOST_DAYS = 730
NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9.-]{0,62}$")


class KeysError(RuntimeError):
    """A keys command that cannot be done (the CLI prints it, exit code 2)."""


def default_dir() -> Path:
    base = os.environ.get("XDG_CONFIG_HOME") or str(Path.home() / ".config")
    return Path(base) / "formation-swarm" / "keys"


def _openssl(*args: str, cwd: Path) -> None:
    exe = shutil.which("openssl")
    if exe is None:
        raise KeysError("the openssl command is not installed (needed to make certificates)")
    out = subprocess.run([exe, *args], cwd=cwd, capture_output=True, text=True, timeout=60)
    if out.returncode != 0:
        raise KeysError(f"openssl {args[0]} failed: {out.stderr.strip()[-500:]}")



def _check_name(name: str) -> str:
    if not NAME.match(name):
        raise KeysError(f"host name {name!r}: use letters, digits, '.' and '-' (at most 63)")
    return name


def init(folder: Path | None = None, name: str | None = None) -> Path:
    """A new authority in `folder` and this machine's bundle; returns the bundle's path.
    Refuses to replace an existing authority (rotation: a new folder, docs/security.md)."""
    folder = Path(folder) if folder is not None else default_dir()
    name = _check_name(name or socket.gethostname().split(".")[0])
    if (folder / "ca.key").exists():
        raise KeysError(f"{folder}: already holds an authority (ca.key); remove the folder or use --dir")
    private_dir(folder)
    with tempfile.TemporaryDirectory() as tmp:
        t = Path(tmp)
        os.chmod(t, 0o700)
        _openssl("req", "-x509", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes",
                 "-keyout", "ca.key", "-out", "ca.pem", "-days", str(CA_DAYS),
                 "-subj", f"/CN=formation-swarm authority {os.urandom(4).hex()}",
                 "-addext", "basicConstraints=critical,CA:TRUE",
                 "-addext", "keyUsage=critical,keyCertSign,cRLSign", cwd=t)
        write_private(folder / "ca.key", (t / "ca.key").read_text())
        (folder / "ca.pem").write_text((t / "ca.pem").read_text())
    return issue(name, folder / f"{name}.json", folder)


def host_password(folder: Path, name: str) -> str:
    """Host `name`'s router link password: an HMAC of its name under the authority's private
    key. The launcher, on the machine that holds `ca.key`, derives it for the hosts it
    places, so a host daemon that outlives runs can still authenticate to each run's router
    (`bus.access.host_user`), and no list of host secrets is kept anywhere."""
    key = (Path(folder) / "ca.key").read_bytes()
    return hmac.new(key, f"formation-host:{name}".encode(), hashlib.sha256).hexdigest()


def issue(name: str, out: Path, folder: Path | None = None, addresses: tuple[str, ...] = ()) -> Path:
    """A bundle for host `name`, signed by the authority in `folder`, written to `out` (0600)."""
    folder = Path(folder) if folder is not None else default_dir()
    name = _check_name(name)
    if not (folder / "ca.key").exists():
        raise KeysError(f"{folder}: no authority; run `formation keys init` first")
    for a in addresses:
        try:
            ipaddress.ip_address(a)
        except ValueError:
            raise KeysError(f"--address {a!r}: not an IP address") from None
    san = ",".join([f"DNS:{name}", *(f"IP:{a}" for a in addresses)])
    with tempfile.TemporaryDirectory() as tmp:
        t = Path(tmp)
        os.chmod(t, 0o700)
        (t / "ext.cnf").write_text(f"subjectAltName={san}\nbasicConstraints=critical,CA:FALSE\n"
                                   "keyUsage=critical,digitalSignature\nextendedKeyUsage=serverAuth,clientAuth\n")
        _openssl("req", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes",
                 "-keyout", "host.key", "-out", "host.csr", "-subj", f"/CN={name}", cwd=t)
        _openssl("x509", "-req", "-in", "host.csr", "-CA", str((folder / "ca.pem").resolve()),
                 "-CAkey", str((folder / "ca.key").resolve()), "-set_serial", str(int.from_bytes(os.urandom(8), "big")),
                 "-days", str(HOST_DAYS), "-extfile", "ext.cnf", "-out", "host.pem", cwd=t)
        bundle = Bundle(name, (folder / "ca.pem").read_text(), (t / "host.pem").read_text(), (t / "host.key").read_text(),
                        host_password(folder, name))
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    write_private(out, bundle.as_json())
    return out


def pem(bundle_path: Path, out: Path) -> Path:
    """The bundle at `bundle_path` as ca.pem, cert.pem and key.pem in `out` (each 0600, new
    files renamed into place; `out` 0700 and this user's alone)."""
    from formation_swarm.bus.tls import read_bundle
    from formation_swarm.rundir.folder import UserError, own_folder

    try:
        bundle = read_bundle(bundle_path)
    except (OSError, ValueError) as exc:
        raise KeysError(str(exc)) from None
    try:
        own_folder(Path(out))
    except UserError as exc:
        raise KeysError(str(exc)) from None
    for name, text in (("ca.pem", bundle.ca), ("cert.pem", bundle.cert), ("key.pem", bundle.key)):
        write_private(Path(out) / name, text)
    return Path(out)


# --- formation keys ----------------------------------------------------------------------


def add_arguments(p) -> None:
    sub = p.add_subparsers(dest="keys_command", required=True)
    i = sub.add_parser("init", help="create the swarm's certificate authority and this machine's bundle")
    i.add_argument("--dir", type=Path, help=f"keys folder (default {default_dir()})")
    i.add_argument("--name", help="this machine's host name in its certificate (default: the hostname)")
    s = sub.add_parser("issue", help="write a key bundle for another host of the swarm")
    s.add_argument("name", help="the host's name")
    s.add_argument("--out", type=Path, required=True, help="the bundle file to write (0600); copy it to the host")
    s.add_argument("--dir", type=Path, help=f"keys folder (default {default_dir()})")
    s.add_argument("--address", action="append", default=[], metavar="IP",
                   help="an IP address of the host, put in its certificate (repeatable)")
    m = sub.add_parser("pem", help="write a bundle as ca.pem, cert.pem and key.pem (a Dask scheduler's or "
                                   "worker's --tls-ca-file, --tls-cert, --tls-key)")
    m.add_argument("bundle", type=Path, help="the bundle (formation keys issue)")
    m.add_argument("--out", type=Path, required=True, help="the folder to write them to (0700)")


def main(a) -> int:
    try:
        if a.keys_command == "init":
            path = init(a.dir, a.name)
            print(f"{path}: this machine's bundle; the authority is in {path.parent}")
        elif a.keys_command == "pem":
            path = pem(a.bundle, a.out)
            print(f"{path}: ca.pem, cert.pem, key.pem (it holds the private key)")
        else:
            path = issue(a.name, a.out, a.dir, tuple(a.address))
            print(f"{path}: bundle for host {a.name}; copy it there (it holds a private key)")
    except KeysError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return 0
