"""Which agents the world waits for, and why the others are stopped in place.

An agent is *up* (the world waits for its command each step, up to the step deadline) or
*down* for a reason: "dead" (its liveliness token is gone), "killed" (a scheduled or
live `kill` fault started), "late" (it missed a step deadline; a SIGSTOPped process
keeps its token for the lease, about 10 s), "back" (a fresh token came during a step: up
from the next one), or, in real time, "stale" (the command
watchdog: its newest command answers sensing older than `--command-max-age`), or "failed" (its
control law failed: for the rest of the run). A down agent commands zero velocity: it stops
where it is. A late agent is up again as soon as a command of the current step arrives
from it, a stale one as soon as a command young enough does; a dead or killed one when it declares a fresh token (a restart).

Everything that changes is returned as an event line for the world's recording, and
counted in `counts` (summary.json `faults`). Thread-safe: tokens arrive on zenoh threads.
"""

from __future__ import annotations

import threading

WATCHDOG_LOG = 50  # watchdog stops and resumes logged one by one; the rest only counted


class AgentHealth:
    def __init__(self, ids: tuple[int, ...]):
        self.ids = ids
        self.down: dict[int, str | None] = {i: None for i in ids}
        self.lock = threading.Lock()
        self.counts = {"deaths": 0, "rejoins": 0, "deadline_misses": 0, "missed_commands": 0,
                       "resumed": 0, "kills": 0, "watchdog_stops": 0, "watchdog_resumes": 0, "watchdog_steps": 0}
        self.pending: list[tuple[str, str]] = []  # (level, text) for the recording
        self.watchdog_logged = 0  # watchdog events logged; beyond WATCHDOG_LOG they are only counted
        self.law_failures: dict[int, str] = {}  # agent -> why its law failed (summary.json faults.law_failures)

    def _note(self, level: str, text: str) -> None:
        self.pending.append((level, text))

    def take_events(self) -> list[tuple[str, str]]:
        with self.lock:
            out, self.pending = self.pending, []
            return out

    def up(self) -> list[int]:
        with self.lock:
            return [i for i in self.ids if self.down[i] is None]

    def present(self) -> list[int]:
        """The agents that are neither dead nor killed (up, late or stale)."""
        with self.lock:
            return [i for i in self.ids if self.down[i] not in ("dead", "killed", "failed")]

    def late(self) -> list[int]:
        with self.lock:
            return [i for i in self.ids if self.down[i] == "late"]

    # --- transitions ------------------------------------------------------------------

    def law_failed(self, agent: int, step: int, reason: str) -> bool:
        """Its law failed at `step` (`reason`, one line): it stops where it is for the rest
        of the run. False if that was known already."""
        with self.lock:
            if agent in self.law_failures:
                return False
            self.law_failures[agent] = reason
            if self.down[agent] not in ("dead", "killed"):
                self.down[agent] = "failed"
            self._note("WARN", f"agent {agent}: its law failed at step {step}: {reason}; it stops where it is")
            return True

    def token_gone(self, agent: int, step: int) -> None:
        with self.lock:
            if self.down[agent] == "failed":  # it ends after its law failed: no death
                return
            self.counts["deaths"] += 1
            was = self.down[agent]
            self.down[agent] = "dead" if was != "killed" else "killed"
            self._note("WARN", f"agent {agent} died at step {step} (its liveliness token is gone); it stops where it is")

    def token_back(self, agent: int) -> None:
        """A dead or killed agent declared a fresh token (a restart): it is up from the next
        step that begins (`admit`), the first whose sensing it gets and whose command counts.
        The token arrives on a zenoh thread at any moment of a step."""
        with self.lock:
            if self.down[agent] in ("dead", "killed"):
                self.down[agent] = "back"

    def admit(self, step: int) -> None:
        """Before step `step` begins: the agents back since the last step are up from it."""
        with self.lock:
            for i in self.ids:
                if self.down[i] == "back":
                    self.down[i] = None
                    self.counts["rejoins"] += 1
                    self._note("INFO", f"agent {i} rejoined at step {step} (a fresh liveliness token)")

    def killed(self, agent: int, step: int) -> None:
        with self.lock:
            self.counts["kills"] += 1
            self.down[agent] = "killed"
            self._note("WARN", f"agent {agent} killed at step {step} by a fault; it stops where it is")

    def missed_deadline(self, agents: list[int], step: int, deadline: float) -> None:
        with self.lock:
            for i in agents:
                if self.down[i] is None:
                    self.down[i] = "late"
                    self.counts["deadline_misses"] += 1
                    self._note("WARN", f"agent {i}: no command for step {step} within the step deadline "
                                       f"({deadline:g} s); it stops where it is until it answers again")

    def step_done(self, step: int, got: dict[int, bool]) -> None:
        """After a step: count the commands that did not arrive; late agents that answered are up."""
        with self.lock:
            for i in self.ids:
                if self.down[i] != "late":
                    continue
                if not got[i]:
                    self.counts["missed_commands"] += 1
                else:
                    self.down[i] = None
                    self.counts["resumed"] += 1
                    self._note("INFO", f"agent {i} answered again at step {step}")

    def watchdog(self, stale: dict[int, float], fresh: list[int], step: int, max_age: float) -> None:
        """Real time, after the commands applying over `step` are known: `stale` maps the
        agents whose newest command is too old to that command's age (s); they stop in
        place. A stale agent in `fresh` (its newest command is young enough) is up again."""
        with self.lock:
            for i, age in stale.items():
                self.counts["watchdog_steps"] += 1
                if self.down[i] is None:
                    self.down[i] = "stale"
                    self.counts["watchdog_stops"] += 1
                    self._watchdog_note("WARN", f"agent {i}: its newest command answers sensing {age:.3g} s old at "
                                                f"step {step} (more than {max_age:g} s): it stops where it is "
                                                f"until a fresh command comes")
            for i in fresh:
                if self.down[i] == "stale":
                    self.down[i] = None
                    self.counts["watchdog_resumes"] += 1
                    self._watchdog_note("INFO", f"agent {i}: a fresh command at step {step}; it moves again")

    def _watchdog_note(self, level: str, text: str) -> None:
        self.watchdog_logged += 1
        if self.watchdog_logged <= WATCHDOG_LOG:
            self._note(level, text)
        elif self.watchdog_logged == WATCHDOG_LOG + 1:
            self._note("WARN", f"more than {WATCHDOG_LOG} watchdog stops and resumes: further ones are only counted")


class Presence:
    """Which tokens stand for each agent: one per process (`alive/agent/<i>/<zid>`), so a
    second token under agent i's key (anyone else holding i's credentials) neither hides
    the death of i's process nor blocks its restart.

    One token at a time stands for agent i: the first declared while none does (its
    process's, before the run starts; a restart's, after a death). Any other is a second
    token: counted, never standing for i, so agent i dies when its own token goes, whatever
    other tokens remain. Thread-safe."""

    def __init__(self, ids: tuple[int, ...]):
        self.standing: dict[int, set[str]] = {i: set() for i in ids}
        self.started = False
        self.second_tokens = 0
        self.lock = threading.Lock()

    def start(self) -> None:
        with self.lock:
            self.started = True

    def present(self) -> set[int]:
        with self.lock:
            return {i for i, s in self.standing.items() if s}

    def put(self, agent: int, process: str) -> bool:
        """A token came; True when it brings a dead agent back (a restart)."""
        with self.lock:
            mine = self.standing[agent]
            if not mine:
                mine.add(process)
                return self.started
            if process not in mine:
                self.second_tokens += 1
            return False

    def delete(self, agent: int, process: str) -> bool:
        """A token went; True when it was the last that stood for the agent (its death)."""
        with self.lock:
            mine = self.standing[agent]
            if process not in mine:
                return False
            mine.discard(process)
            return not mine
