"""A TLS Dask cluster's keys and flags for the tests: the swarm's authority (formation
keys), a bundle for the sweep, PEM files for a scheduler or a worker."""

from __future__ import annotations

import shutil
import sys
from pathlib import Path


def dask_exe() -> str:
    exe = Path(sys.executable).with_name("dask")
    return str(exe) if exe.exists() else shutil.which("dask")


def make_keys(folder: Path, *names: str) -> dict[str, Path]:
    """An authority in `folder` with the sweep's bundle (`sweep`, for --keys) and, for each
    of `names`, a folder of PEM files (formation keys pem) for a scheduler or a worker."""
    from formation_swarm.security import authority

    out = {"sweep": authority.init(folder, "sweep")}
    for n in names:
        out[n] = authority.pem(authority.issue(n, folder / f"{n}.json", folder), folder / f"{n}-tls")
    return out


def tls_args(pems: Path) -> list[str]:
    """A dask scheduler's or worker's flags for mutual TLS with the PEM files in `pems`."""
    return ["--protocol", "tls", "--tls-ca-file", str(pems / "ca.pem"), "--tls-cert", str(pems / "cert.pem"),
            "--tls-key", str(pems / "key.pem")]


ENCRYPTED = {"DASK_DISTRIBUTED__COMM__REQUIRE_ENCRYPTION": "True"}
