"""A headless Chromium for tests, driven over its DevTools protocol (CDP), to open Rerun's
web viewer as a user's browser would and see what it received.

Chromium renders WebGL with SwiftShader (no GPU) and starts with a fresh profile of the
test's. The protocol runs over `--remote-debugging-pipe` (NUL-separated JSON on the
browser's fds 3 and 4), so it needs no websocket client and no port: the browser may sit
in a network namespace of the test's and still be driven from outside it. `Browser`
collects the page's console messages, exceptions, failed loads and the bytes each response
brought, so a test waits for data, not for a fixed time.
"""

from __future__ import annotations

import base64
import fcntl
import json
import os
import select
import shutil
import subprocess
import sys
import time
from pathlib import Path

FLAGS = ["--headless", "--no-sandbox", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
         "--no-first-run", "--disable-background-networking", "--disable-component-update", "--disable-sync",
         "--remote-debugging-pipe", "--window-size=1600,900"]
# Puts the two pipe ends the shim was given at fds 3 (commands in) and 4 (answers out), then
# becomes the browser: no preexec_fn in a test process that may have threads.
SHIM = "import os, sys; os.dup2(int(sys.argv[1]), 3); os.dup2(int(sys.argv[2]), 4); os.execv(sys.argv[3], sys.argv[3:])"


def chromium() -> str | None:
    return shutil.which("chromium") or shutil.which("chromium-browser")


class Browser:
    """One page of a headless Chromium; `prefix` runs it under e.g. `ip netns exec NS`."""

    def __init__(self, profile: Path, prefix: list[str] = (), timeout: float = 60.0):
        profile.mkdir(parents=True, exist_ok=True)
        self.console: list[str] = []  # console messages, exceptions and failed loads, as text
        self.received: dict[str, int] = {}  # URL -> bytes received
        self._urls: dict[str, str] = {}  # request id -> URL
        self._id = 0
        self._buf = b""
        self.session: str | None = None
        commands_in, self._commands = os.pipe()
        self._answers, answers_out = os.pipe()
        # Above 4, so that the shim's dup2 onto 3 and 4 cannot close one of them first.
        child = [fcntl.fcntl(fd, fcntl.F_DUPFD_CLOEXEC, 10) for fd in (commands_in, answers_out)]
        self.log = open(profile / "chromium.log", "wb")
        try:
            self.proc = subprocess.Popen(
                [*prefix, sys.executable, "-I", "-c", SHIM, *map(str, child), chromium(), *FLAGS,
                 f"--user-data-dir={profile}", "about:blank"],
                pass_fds=child, stdout=self.log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)
        finally:
            for fd in (commands_in, answers_out, *child):
                os.close(fd)
        try:
            page = next(t for t in self.call("Target.getTargets", timeout)["targetInfos"] if t["type"] == "page")
            self.session = self.call("Target.attachToTarget", timeout, targetId=page["targetId"],
                                     flatten=True)["sessionId"]
            for domain in ("Runtime", "Log", "Network", "Page"):
                self.call(f"{domain}.enable", timeout)
        except BaseException:
            self.close()
            raise

    def call(self, method: str, timeout: float = 60.0, **params) -> dict:
        """Send a command (to the page once attached) and wait for its answer, taking the
        events that come before it."""
        self._id += 1
        me = self._id
        msg = {"id": me, "method": method, "params": params}
        if self.session is not None:
            msg["sessionId"] = self.session
        data = json.dumps(msg).encode() + b"\0"
        while data:
            data = data[os.write(self._commands, data):]
        deadline = time.monotonic() + timeout
        while True:
            answer = self._next(deadline - time.monotonic())
            if answer is None:
                raise TimeoutError(f"chromium did not answer {method} within {timeout:g} s "
                                   f"(see {self.log.name})")
            if answer.get("id") == me:
                if "error" in answer:
                    raise RuntimeError(f"{method}: {answer['error']}")
                return answer.get("result", {})
            self._event(answer)

    def pump(self, seconds: float) -> None:
        """Take the events of the next `seconds`."""
        end = time.monotonic() + seconds
        while (msg := self._next(end - time.monotonic())) is not None:
            self._event(msg)

    def _next(self, timeout: float) -> dict | None:
        """The next message from the browser, or None when none came within `timeout`."""
        end = time.monotonic() + max(timeout, 0.0)
        while b"\0" not in self._buf:
            left = end - time.monotonic()
            if left <= 0 or not select.select([self._answers], [], [], left)[0]:
                return None
            chunk = os.read(self._answers, 1 << 20)
            if not chunk:
                raise RuntimeError(f"chromium exited ({self.proc.poll()}; see {self.log.name})")
            self._buf += chunk
        line, self._buf = self._buf.split(b"\0", 1)
        return json.loads(line)

    def _event(self, msg: dict) -> None:
        m, p = msg.get("method"), msg.get("params", {})
        if m == "Runtime.consoleAPICalled":
            self.console.append(" ".join(str(a.get("value", a.get("description", ""))) for a in p.get("args", [])))
        elif m == "Runtime.exceptionThrown":
            self.console.append(p["exceptionDetails"].get("text", "") + " "
                                + str(p["exceptionDetails"].get("exception", {}).get("description", "")))
        elif m == "Log.entryAdded":
            self.console.append(p["entry"].get("text", ""))
        elif m == "Network.requestWillBeSent":
            self._urls[p["requestId"]] = p["request"]["url"]
        elif m == "Network.dataReceived":
            url = self._urls.get(p["requestId"], "?")
            self.received[url] = self.received.get(url, 0) + p.get("dataLength", 0)
        elif m == "Network.loadingFailed":
            self.console.append(f"load failed: {self._urls.get(p['requestId'], '?')}: {p.get('errorText')} "
                                f"{p.get('corsErrorStatus', '')}")

    def screenshot(self, path: Path, timeout: float = 60.0) -> Path:
        path.write_bytes(base64.b64decode(self.call("Page.captureScreenshot", timeout, format="png")["data"]))
        return path

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        for fd in (self._commands, self._answers):
            try:
                os.close(fd)
            except OSError:
                pass
        self.log.close()
