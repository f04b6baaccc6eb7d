"""`formation run --out DIR` never deletes the user's files: only those an earlier run
listed in its run.json. A folder that holds no earlier run is refused with exit 2.
(The swarm test in tests/swarm/test_lifecycle.py does the same with real runs.)"""

from __future__ import annotations

import json
import os
import subprocess

import pytest

from launcher.cli import main
from launcher.rundir import UserError, prepare_out, process_start, run_files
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
