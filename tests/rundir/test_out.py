"""`formation run --out DIR` never deletes the user's files: only those an earlier run
listed in its run.json. A folder that holds no earlier run is refused with exit 2.
(The swarm test in tests/swarm/test_lifecycle.py does the same with real runs.)"""

from __future__ import annotations

import json
import os
import stat
import subprocess

import pytest

from formation_swarm.cli.main import main
from formation_swarm.rundir.folder import UserError, prepare_out, process_start, run_files
from tests.conftest import SCENARIOS

USER_FILES = {"notes.txt": "mine", "my.rrd": "mine too", "agent_9.json": "{}", "old.log": "kept"}


def _user_files(folder):
    folder.mkdir(exist_ok=True)
    for name, text in USER_FILES.items():
        (folder / name).write_text(text)


def _assert_user_files_intact(folder):
    for name, text in USER_FILES.items():
        assert (folder / name).read_text() == text, name


def _dead_pid() -> int:
    proc = subprocess.Popen(["true"])
    proc.wait()
    return proc.pid


def test_a_folder_with_files_and_no_run_is_refused_and_left_alone(tmp_path, capsys):
    out = tmp_path / "mine"
    _user_files(out)
    assert main(["run", str(SCENARIOS / "paper-fig4.toml"), "--out", str(out)]) == 2
    err = "".join(line for line in capsys.readouterr().err.splitlines(keepends=True) if not line.startswith("warning: "))
    assert err == f"error: --out {out}: the folder holds files and no earlier run (run.json); " \
                  f"choose a new or empty folder\n"
    assert sorted(p.name for p in out.iterdir()) == sorted(USER_FILES)
    _assert_user_files_intact(out)


def test_an_earlier_run_loses_only_the_files_its_run_json_lists(tmp_path):
    out = tmp_path / "run"
    _user_files(out)
    roles = ["world", "agent-1", "agent-2", "agent-2.r1"]
    listed = run_files(roles)
    assert {"world.rrd", "agent_2.r1.rrd", "agent-2.r1.log", "recording.rrd", "summary.json"} <= set(listed)
    for name in listed:
        (out / name).write_text("from the earlier run")
    (out / "run.json").write_text(json.dumps({"run_id": "r", "router": ["tcp/127.0.0.1:1"], "scenario_path": "x",
                                              "launcher_pid": os.getpid(), "launcher_start": "0",
                                              "processes": {}, "files": listed}))
    prepare_out(out)
    assert sorted(p.name for p in out.iterdir()) == sorted(USER_FILES)
    _assert_user_files_intact(out)


def test_an_earlier_runs_report_goes_with_it_and_a_file_of_the_users_there_stays(tmp_path):
    """A re-run into runs/<name> does not keep the old run's `formation report` beside the
    new recording."""
    for keep_mine in (False, True):
        out = tmp_path / f"run-{keep_mine}"
        _user_files(out)
        (out / "recording.rrd").write_text("from the earlier run")
        (out / "report").mkdir()
        for name in ("overview.png", "metrics.txt"):
            (out / "report" / name).write_text("of the earlier run")
        if keep_mine:
            (out / "report" / "my-notes.txt").write_text("mine")
        (out / "run.json").write_text(json.dumps({"run_id": "r", "router": ["tcp/127.0.0.1:1"], "scenario_path": "x",
                                                  "launcher_pid": _dead_pid(), "processes": {},
                                                  "files": ["recording.rrd", "run.json"]}))
        prepare_out(out)
        _assert_user_files_intact(out)
        if keep_mine:
            assert sorted(p.name for p in (out / "report").iterdir()) == ["my-notes.txt"]
        else:
            assert sorted(p.name for p in out.iterdir()) == sorted(USER_FILES)


def test_a_run_json_from_before_the_file_list_loses_its_processes_files_only(tmp_path):
    out = tmp_path / "run"
    _user_files(out)
    for name in ("world.rrd", "world.json", "world.log", "agent_1.rrd", "agent-1.log", "recording.rrd"):
        (out / name).write_text("from the earlier run")
    (out / "run.json").write_text(json.dumps({"run_id": "r", "router": ["tcp/127.0.0.1:1"], "scenario_path": "x",
                                              "launcher_pid": _dead_pid(), "processes": {"world": 1, "agent-1": 2}}))
    prepare_out(out)
    assert sorted(p.name for p in out.iterdir()) == sorted(USER_FILES)


def test_a_run_that_is_still_going_is_not_overwritten(tmp_path):
    out = tmp_path / "run"
    out.mkdir()
    (out / "world.rrd").write_text("being written")
    (out / "run.json").write_text(json.dumps({"run_id": "r", "router": ["tcp/127.0.0.1:1"], "scenario_path": "x",
                                              "launcher_pid": os.getpid(), "launcher_start": process_start(os.getpid()),
                                              "processes": {}, "files": ["world.rrd"]}))
    with pytest.raises(UserError, match=r"a run is still going there .* `formation stop"):
        prepare_out(out)
    assert (out / "world.rrd").exists()


def test_a_file_or_a_broken_run_json_is_refused(tmp_path):
    (tmp_path / "file").write_text("x")
    with pytest.raises(UserError, match="exists and is not a folder"):
        prepare_out(tmp_path / "file")
    broken = tmp_path / "broken"
    _user_files(broken)
    (broken / "run.json").write_text("[1, 2]")
    with pytest.raises(UserError, match="not an earlier run's folder"):
        prepare_out(broken)
    _assert_user_files_intact(broken)


def test_a_new_or_empty_folder_is_used(tmp_path):
    prepare_out(tmp_path / "a" / "b")
    assert (tmp_path / "a" / "b").is_dir()
    (tmp_path / "empty").mkdir()
    prepare_out(tmp_path / "empty")


# --- the run folder is the launcher's own (issue 29) -----------------------------------

NOBODY = 65534


def _refused(capsys, out) -> str:
    """`formation run --out OUT` exits 2 with one line (besides warnings); that line."""
    assert main(["run", str(SCENARIOS / "paper-fig4.toml"), "--out", str(out)]) == 2
    lines = [line for line in capsys.readouterr().err.splitlines() if not line.startswith("warning: ")]
    assert len(lines) == 1, lines
    return lines[0]


def test_a_pre_created_folder_with_symlinks_to_the_users_files_is_refused(tmp_path, capsys):
    """Another user's trap: an "earlier run" whose log and summary are symlinks to files of
    the victim's. Nothing is written through them."""
    victim = {name: tmp_path / f"victim-{name}" for name in ("world.log", "summary.json")}
    for f in victim.values():
        f.write_text("the victim's own")
    trap = tmp_path / "trap"
    trap.mkdir(mode=0o700)
    (trap / "run.json").write_text(json.dumps({"run_id": "r", "router": ["tcp/127.0.0.1:1"], "scenario_path": "x",
                                               "launcher_pid": None, "files": []}))
    for name, target in victim.items():
        (trap / name).symlink_to(target)
    assert "the folder holds symlinks (summary.json, world.log)" in _refused(capsys, trap)
    assert all(f.read_text() == "the victim's own" for f in victim.values())
    # A symlink as the folder itself, too.
    (tmp_path / "link").symlink_to(tmp_path / "elsewhere")
    assert "the folder is a symlink" in _refused(capsys, tmp_path / "link")


def test_a_folder_another_user_owns_or_others_may_write_is_refused(tmp_path, capsys):
    theirs = tmp_path / "theirs"
    theirs.mkdir(mode=0o700)
    if os.getuid() == 0:  # as root, "another user" is nobody's folder
        os.chown(theirs, NOBODY, NOBODY)
        assert f"the folder is owned by uid {NOBODY}, not by you" in _refused(capsys, theirs)
    shared = tmp_path / "shared"
    shared.mkdir()
    os.chmod(shared, 0o777)  # e.g. made at umask 000, or on purpose
    assert "the folder is writable by others (mode drwxrwxrwx)" in _refused(capsys, shared)
    assert not any(shared.iterdir())
    # A new folder under one that others may write and that is not sticky: they could swap it.
    open_dir = tmp_path / "open"
    open_dir.mkdir()
    os.chmod(open_dir, 0o777)
    assert "is writable by others and not sticky" in _refused(capsys, open_dir / "run")
    assert not (open_dir / "run").exists()


def test_a_new_folder_is_0700_whatever_the_umask_and_an_owned_one_becomes_0700(tmp_path):
    old = os.umask(0)
    try:
        prepare_out(tmp_path / "new" / "runs" / "one")  # as `formation sweep` asks: a path not yet made
    finally:
        os.umask(old)
    assert stat.S_IMODE((tmp_path / "new" / "runs" / "one").stat().st_mode) == 0o700
    mine = tmp_path / "mine"
    mine.mkdir(mode=0o755)
    os.chmod(mine, 0o755)
    prepare_out(mine)
    assert stat.S_IMODE(mine.stat().st_mode) == 0o700
