"""A run folder: what `formation run` writes there (`run.json` first), how the other
commands read it back, whether its run is still going, and what `--out` may delete.

`run.json` names the run (id, router endpoints, scenario), the launcher (pid, host and the
kernel's start time of that pid, so that a reused pid is not taken for the launcher) and
every file the run writes. Only those files are ever deleted by a later run.
"""

from __future__ import annotations

import json
import os
import socket
import stat
from dataclasses import dataclass
from pathlib import Path

from formation_swarm.rundir.summary import SUMMARY_FILE, status_of

RUN_FILE = "run.json"
RUN_JSON_TMP = ".run.json.tmp"  # run.json is written here first, then renamed
STOP_SENDER = "formation-stop"  # the only sender of a StopRequest the launcher takes
PROGRESS_FILE = ".progress"  # the world's latest progress as JSON (rundir/progress.py), for `formation status`
SCENARIO_FILE = "scenario.toml"  # the resolved scenario in the run folder, which every process loads
PROGRAM = "formation-swarm"
ACCESS_FILE = "access.json"  # the run's access rules (no secret), for the curious and for tests
REPORT_DIR = "report"  # `formation report` writes its files here (tools/report.py)
REPORT_FILES = ("overview.png", "metrics.txt")
RUN_UMASK = 0o027  # a run's files (its children's and rerun's too): only the user writes, only its group reads


class UserError(Exception):
    """A mistake of the user's (a folder, a path, a run that is not running): the CLI prints
    it in one line and exits 2."""


class NotRunning(UserError):
    """A command for a running swarm, given a run that is not running."""

    def __init__(self, run_dir: Path, why: str):
        super().__init__(f"{run_dir}: the run is not running: {why}")
        self.why = why


def process_start(pid: int) -> str | None:
    """The kernel's start time of `pid` (field 22 of /proc/PID/stat), or None if there is no
    such process (or no /proc)."""
    try:
        stat = Path(f"/proc/{int(pid)}/stat").read_text()
    except OSError:
        return None
    fields = stat.rsplit(")", 1)[-1].split()
    if fields[0] == "Z":  # a zombie: it has exited
        return None
    return fields[19]


def role_files(role: str) -> list[str]:
    """The files a process of this role writes: its log, recording and numbers."""
    stem = "world" if role == "world" else role.replace("agent-", "agent_", 1)
    return [f"{role}.log", f"{stem}.rrd", f"{stem}.json"]


def run_files(roles: list[str]) -> list[str]:
    """Every file a run with these processes writes into its folder."""
    names = {RUN_FILE, RUN_JSON_TMP, PROGRESS_FILE, f"{PROGRESS_FILE}.tmp", SCENARIO_FILE, ACCESS_FILE, "recording.rrd",
             SUMMARY_FILE, "live.log", "bridge.log"}
    for role in roles:
        names.update(role_files(role))
    return sorted(names)


@dataclass(frozen=True)
class RunInfo:
    run_dir: Path
    run_id: str
    router: list[str]
    scenario_path: Path
    launcher_pid: int | None
    launcher_host: str | None
    launcher_start: str | None
    processes: dict[str, int]
    files: list[str] | None  # None: a run.json from before the runs listed their files
    stream: str | None = None  # the live view's gRPC URL (--view, --serve)
    hosts: dict[str, str] | None = None  # process role -> "local" or the `formation host` it runs on

    @property
    def on_this_host(self) -> bool:
        return self.launcher_host in (None, socket.gethostname())

    def launcher_alive(self) -> bool | None:
        """Whether the launcher of this run still runs; None when that cannot be told from
        here (it runs on another host)."""
        if not self.on_this_host:
            return None
        if self.launcher_pid is None:
            return False
        start = process_start(self.launcher_pid)
        if start is None:
            return False
        return self.launcher_start is None or start == self.launcher_start

    def finished_status(self) -> str | None:
        """The status in summary.json (a `Status` word), if written."""
        return status_of(self.run_dir)


def read_run(run_dir: Path) -> RunInfo:
    """The run in `run_dir`, or UserError saying in one line why it is not a run folder."""
    run_dir = Path(run_dir)
    path = run_dir / RUN_FILE
    if not run_dir.is_dir():
        raise UserError(f"{run_dir}: no such run folder")
    try:
        info = json.loads(path.read_text())
    except FileNotFoundError:
        raise UserError(f"{run_dir}: not a run folder (no {RUN_FILE}; `formation run --out` makes one)") from None
    except (OSError, ValueError) as exc:
        raise UserError(f"{path}: not readable: {exc}") from None
    try:
        if not isinstance(info, dict):
            raise TypeError("not a JSON object")
        router = info["router"]
        if not (isinstance(router, list) and router and all(isinstance(e, str) for e in router)):
            raise TypeError("router: expected a list of endpoints")
        processes = info.get("processes", {})
        files = info.get("files")
        return RunInfo(
            run_dir=run_dir,
            run_id=str(info["run_id"]),
            router=router,
            scenario_path=Path(info["scenario_path"]),
            launcher_pid=int(info["launcher_pid"]) if info.get("launcher_pid") is not None else None,
            launcher_host=info.get("launcher_host"),
            launcher_start=info.get("launcher_start"),
            processes={str(k): int(v) for k, v in processes.items()},
            files=[str(f) for f in files] if isinstance(files, list) else None,
            stream=str(info["stream"]) if info.get("stream") else None,
            hosts={str(k): str(v) for k, v in info.get("hosts", {}).items()},
        )
    except KeyError as exc:
        raise UserError(f"{path}: not a run's {RUN_FILE}: no field {exc}") from None
    except (TypeError, ValueError, AttributeError) as exc:
        raise UserError(f"{path}: not a run's {RUN_FILE}: {exc}") from None


def require_running(info: RunInfo) -> None:
    """UserError unless the run's launcher is still going (as far as this host can tell)."""
    if info.launcher_alive() is False:
        status = info.finished_status()
        raise NotRunning(info.run_dir, f"it has finished ({status})" if status else "its launcher is gone")


def _check_owned(path: Path, what: str, st: os.stat_result, flag: str = "--out") -> None:
    """UserError unless `path` (lstat `st`) is a folder of this user that nobody else can write."""
    if stat.S_ISLNK(st.st_mode):
        raise UserError(f"{flag} {path}: {what} is a symlink; choose a folder of your own")
    if not stat.S_ISDIR(st.st_mode):
        raise UserError(f"{flag} {path}: {'' if what == 'the folder' else what + ' '}exists and is not a folder")
    if st.st_uid != os.getuid():
        raise UserError(f"{flag} {path}: {what} is owned by uid {st.st_uid}, not by you (uid {os.getuid()}); "
                        f"choose a folder of your own")
    if st.st_mode & (stat.S_IWGRP | stat.S_IWOTH):
        raise UserError(f"{flag} {path}: {what} is writable by others (mode {stat.filemode(st.st_mode)}); "
                        f"choose a folder only you can write")


def _check_parent(run_dir: Path, flag: str = "--out") -> None:
    """Whoever can write the folder above the run's can swap the run's folder: it must be
    this user's or root's, and if others may write it, sticky (as /tmp), so that they cannot
    rename what is not theirs."""
    parent = run_dir.absolute().parent
    st = os.stat(parent)
    if st.st_uid not in (os.getuid(), 0):
        raise UserError(f"{flag} {run_dir}: its folder {parent} is owned by uid {st.st_uid}; choose one of your own")
    if st.st_mode & (stat.S_IWGRP | stat.S_IWOTH) and not st.st_mode & stat.S_ISVTX:
        raise UserError(f"{flag} {run_dir}: its folder {parent} is writable by others and not sticky "
                        f"(mode {stat.filemode(st.st_mode)}); choose one only you can write")


def own_folder(path: Path, flag: str = "--out", what: str = "the folder", top: Path | None = None) -> bool:
    """`path` as a folder of this user's alone, 0700 whatever the umask, checked as a run
    folder is (`prepare_out`): a missing one is made (with the folders above it that are
    missing, 0700 too); an existing one must be this user's, not a symlink and writable by
    nobody else, else UserError naming `flag`. Its parent is checked as a run folder's,
    unless it is `top` (a folder already checked: `path` is one of its own). Whether it was
    made here."""
    path = Path(path)
    try:
        st = os.lstat(path)
    except FileNotFoundError:
        st = None
    made = False
    if st is None:
        for p in reversed([p for p in path.absolute().parents if not p.exists()]):
            p.mkdir(mode=0o700, exist_ok=True)
        if top is None:
            _check_parent(path, flag)
        try:
            os.mkdir(path, 0o700)
            made = True
        except FileExistsError:  # made meanwhile, by someone: checked as any existing folder
            pass
        st = os.lstat(path)
    _check_owned(path if top is None else top, what, st, flag)
    if top is None and not made:
        _check_parent(path, flag)
    os.chmod(path, 0o700)
    return made


def prepare_out(run_dir: Path) -> None:
    """Make `run_dir` ready for a new run, deleting only what an earlier run wrote there.

    The run folder is the launcher's own: a missing one is made, 0700 whatever the umask;
    an existing one must be this user's, writable by nobody else and hold no symlink (it
    is then set to 0700), else UserError. An empty one is used as it is; a folder of an
    earlier run loses the files that run's run.json lists, and nothing else. Any other
    folder is refused: --out never deletes the user's own files.
    """
    run_dir = Path(run_dir)
    if own_folder(run_dir):
        return
    entries = list(run_dir.iterdir())
    links = [e.name for e in entries if e.is_symlink()]
    if links:
        raise UserError(f"--out {run_dir}: the folder holds symlinks ({', '.join(sorted(links)[:3])}); "
                        f"choose a new or empty folder")
    if not entries:
        return
    if not (run_dir / RUN_FILE).exists():
        raise UserError(f"--out {run_dir}: the folder holds files and no earlier run ({RUN_FILE}); "
                        f"choose a new or empty folder")
    try:
        info = read_run(run_dir)
    except UserError as exc:
        raise UserError(f"--out {run_dir}: not an earlier run's folder ({exc}); choose a new or empty folder") from None
    if info.launcher_alive():
        raise UserError(f"--out {run_dir}: a run is still going there (launcher pid {info.launcher_pid}); "
                        f"`formation stop {run_dir}` first")
    # A run.json from before the runs listed their files: the files of its processes.
    names = info.files if info.files is not None else run_files(list(info.processes))
    for name in names:
        f = run_dir / name
        if name == f.name and name not in (".", "..") and f.is_file():
            f.unlink()
    # The earlier run's report is of the earlier run: its files go, and its folder if that
    # leaves it empty (a file of the user's there is kept, as anywhere else).
    report = run_dir / REPORT_DIR
    if report.is_dir() and not report.is_symlink():
        for name in REPORT_FILES:
            f = report / name
            if f.is_file() and not f.is_symlink():
                f.unlink()
        if not any(report.iterdir()):
            report.rmdir()


def launcher_identity() -> dict:
    """This process as the launcher of a run, for run.json."""
    return {"program": PROGRAM, "launcher_pid": os.getpid(), "launcher_host": socket.gethostname(),
            "launcher_start": process_start(os.getpid())}
