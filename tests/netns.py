"""Hosts for tests: Linux network namespaces that the test makes itself (as root).

`Net` makes one namespace for the launcher and one per host, each host linked to the
launcher by its own veth pair with private /30 addresses (10.77.<k>.1 on the launcher's
side, 10.77.<k>.2 on the host's) that exist only inside these namespaces, and every
loopback up. Nothing is routed beyond those links. The names carry the test process's pid.
`close()` stops every process still in the namespaces (by pid, from `ip netns pids`) and
deletes them, which deletes the veth pairs too.
"""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

from tests.conftest import ROOT, Launcher, pid_alive

PORT = 7447  # every router's port; each namespace has its own ports


def can_make_namespaces() -> str | None:
    """Why namespaces cannot be made here, or None."""
    if sys.platform != "linux":
        return "Linux network namespaces only"
    if os.geteuid() != 0:
        return "making network namespaces needs root"
    if shutil.which("ip") is None:
        return "no `ip` (iproute2)"
    return None


def ip(*args: str) -> None:
    subprocess.run(["ip", *args], check=True, capture_output=True, timeout=10)


class Net:
    def __init__(self, hosts: list[str], tag: str = ""):
        self.prefix = f"f10{tag}{os.getpid()}"
        self.launcher_ns = f"{self.prefix}-L"
        self.ns = {h: f"{self.prefix}-{h}" for h in hosts}
        self.made: list[str] = []
        self.subnet = {h: k + 1 for k, h in enumerate(hosts)}
        try:
            for name in (self.launcher_ns, *self.ns.values()):
                ip("netns", "add", name)
                self.made.append(name)
                ip("-n", name, "link", "set", "lo", "up")
            for h, ns in self.ns.items():
                k = self.subnet[h]
                ip("link", "add", self.veth(h), "netns", self.launcher_ns, "type", "veth",
                   "peer", "name", "up0", "netns", ns)
                ip("-n", self.launcher_ns, "addr", "add", f"10.77.{k}.1/30", "dev", self.veth(h))
                ip("-n", ns, "addr", "add", f"10.77.{k}.2/30", "dev", "up0")
                ip("-n", self.launcher_ns, "link", "set", self.veth(h), "up")
                ip("-n", ns, "link", "set", "up0", "up")
        except BaseException:
            self.close()
            raise

    def veth(self, host: str) -> str:
        """The launcher's end of the link to `host` (in the launcher's namespace)."""
        return f"to-{host}"

    def launcher_endpoint(self, host: str, scheme: str = "tcp", port: int = PORT) -> str:
        """The launcher's router as `host` reaches it."""
        return f"{scheme}/10.77.{self.subnet[host]}.1:{port}"

    def launcher_listen(self, scheme: str = "tcp") -> list[str]:
        out = []
        for h in self.ns:
            out += ["--listen", self.launcher_endpoint(h, scheme)]
        return out

    def link(self, host: str, up: bool) -> None:
        ip("-n", self.launcher_ns, "link", "set", self.veth(host), "up" if up else "down")

    def exec_prefix(self, ns: str) -> list[str]:
        return ["ip", "netns", "exec", ns]

    def pids(self, ns: str) -> list[int]:
        out = subprocess.run(["ip", "netns", "pids", ns], capture_output=True, text=True, timeout=10)
        return [int(x) for x in out.stdout.split() if pid_alive(int(x))]

    def inode(self, ns: str) -> int:
        return os.stat(f"/run/netns/{ns}").st_ino

    def close(self) -> None:
        for ns in self.made:
            for sig in (signal.SIGTERM, signal.SIGKILL):
                pids = self.pids(ns)
                for pid in pids:
                    try:
                        os.kill(pid, sig)
                    except ProcessLookupError:
                        pass
                deadline = time.monotonic() + 5
                while self.pids(ns) and time.monotonic() < deadline:
                    time.sleep(0.05)
        for ns in reversed(self.made):
            subprocess.run(["ip", "netns", "del", ns], capture_output=True, timeout=10)
        self.made = []


class HostDaemon:
    """`formation host` in its namespace, a child of the test, stopped by pid."""

    def __init__(self, net: Net, name: str, work: Path, where: str | None = None, keys: Path | None = None,
                 port: int = PORT):
        """Daemon `name` in the namespace of host `where` (default: its own), linked to the
        launcher's router on `port`: plain TCP (--insecure: off loopback), or mutual TLS
        with the key bundle `keys`."""
        self.net, self.name, self.log_path = net, name, work / f"host-{name}.log"
        self.where, self.keys, self.port = where or name, keys, port
        self.start(work)

    def start(self, work: Path) -> None:
        scheme = "tls" if self.keys else "tcp"
        link = ["--keys", str(self.keys)] if self.keys else ["--insecure"]
        with open(self.log_path, "ab") as log:
            self.proc = subprocess.Popen(
                [*self.net.exec_prefix(self.net.ns[self.where]), sys.executable, "-m", "formation_swarm", "host",
                 "--name", self.name, "--connect", self.net.launcher_endpoint(self.where, scheme, self.port), *link,
                 "--listen", f"tcp/127.0.0.1:{self.port}", "--work", str(work / f"work-{self.name}")],
                cwd=ROOT, stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)

    def log(self) -> str:
        return self.log_path.read_text(errors="replace")

    def stop(self) -> int | None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(timeout=20)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        return self.proc.returncode


class NsLauncher(Launcher):
    """`formation run …` in the launcher's namespace, a child of the test."""

    def __init__(self, net: Net, args: list[str], run_dir: Path):
        super().__init__(args, run_dir, prefix=net.exec_prefix(net.launcher_ns))


def wait_until(predicate, timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout} s waiting for {what}")
        time.sleep(0.02)
