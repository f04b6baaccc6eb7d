"""The `formation` command's user errors: one line on stderr and exit 2, never a
traceback; `check` reports every file; `--version`, `-v`/`-q`; the progress line.

None of these starts a swarm. A run folder is written by hand where a test needs one.
"""

from __future__ import annotations

import argparse
import io
import json
import os
import socket
import subprocess
import sys

import pytest

from formation_swarm.bus import access, wire
from formation_swarm.bus.session import check_endpoint, free_tcp_endpoint
from formation_swarm.cli.main import log_level, main
from formation_swarm.launcher.run import ProgressDisplay
from formation_swarm.rundir.folder import process_start
from formation_swarm.rundir.progress import progress_line
from formation_swarm.scenario import load
from tests.conftest import ROOT, SCENARIOS


def _one_error_line(capsys, *parts: str) -> str:
    err = capsys.readouterr().err
    lines = [line for line in err.strip().splitlines() if not line.startswith("warning: ")]  # e.g. stiff repulsion
    assert len(lines) == 1 and lines[0].startswith("error: "), err
    assert "Traceback" not in err
    for part in parts:
        assert part in lines[0], lines[0]
    return lines[0]


def _run_folder(path, *, alive: bool, router: list[str] | None = None, scenario=None, summary: str | None = None):
    """A run folder as `formation run` leaves it: run.json (launcher this test process when
    `alive`, else a pid whose start time does not match) and, if given, summary.json."""
    path.mkdir()
    info = {"program": "formation-swarm", "run_id": "0123abcd", "router": router or [free_tcp_endpoint()],
            "scenario_path": str(scenario or SCENARIOS / "paper-fig4.toml"), "launcher_pid": os.getpid(),
            "launcher_host": socket.gethostname(),
            "launcher_start": process_start(os.getpid()) if alive else "0", "processes": {}, "files": []}
    (path / "run.json").write_text(json.dumps(info))
    if alive:  # a running run's folder holds its control credentials (bus.access)
        access.write_credentials(path, access.make_credentials(load(SCENARIOS / "paper-fig4.toml")))
    if summary:
        (path / "summary.json").write_text(json.dumps({"status": summary}))
    return path


def test_version_names_the_installed_package(capsys):
    with pytest.raises(SystemExit) as exit_:
        main(["--version"])
    assert exit_.value.code == 0
    assert capsys.readouterr().out.startswith("formation 0.")


@pytest.mark.parametrize("endpoint, why", [
    ("foo/bar", "unknown protocol 'foo'"),
    ("tcp127.0.0.1:7447", "expected PROTOCOL/ADDRESS"),
    ("tcp/127.0.0.1", "expected tcp/HOST:PORT"),
    ("tcp/127.0.0.1:99999", "a port 0-65535"),
])
def test_a_bad_endpoint_is_one_line_and_exit_2(tmp_path, capsys, endpoint, why):
    out = tmp_path / "run"
    for flag in ("--listen", "--connect"):
        assert main(["run", str(SCENARIOS / "paper-fig4.toml"), "--out", str(out), flag, endpoint]) == 2
        _one_error_line(capsys, flag, repr(endpoint), why)
    assert not out.exists()  # refused before anything was written


def test_good_endpoints_pass():
    for e in ("tcp/127.0.0.1:7447", "udp/[::1]:7447", "tcp/localhost:0", "unixsock-stream//tmp/z.sock"):
        assert check_endpoint(e) == e


def test_a_port_that_is_taken_is_one_line_and_exit_2(tmp_path):
    with socket.socket() as held:
        held.bind(("127.0.0.1", 0))
        held.listen()
        endpoint = f"tcp/127.0.0.1:{held.getsockname()[1]}"
        out = subprocess.run([sys.executable, "-m", "formation_swarm", "run", str(SCENARIOS / "paper-fig4.toml"),
                              "--out", str(tmp_path / "run"), "--listen", endpoint],
                             cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert out.returncode == 2, out.stderr
    errors = [line for line in out.stderr.splitlines() if not line.startswith("warning:")]  # e.g. stiff repulsion
    assert len(errors) == 1 and errors[0].startswith(f"error: cannot host the router on {endpoint}: "), out.stderr


def test_check_reports_every_file_and_exits_2_if_any_is_bad(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text((SCENARIOS / "paper-fig4.toml").read_text().replace("[scenario]", "[scenario]\nnonsense = 1", 1))
    files = [SCENARIOS / "paper-fig3.toml", tmp_path / "gone.toml", bad, SCENARIOS / "paper-fig4.toml"]
    assert main(["check", *map(str, files)]) == 2
    out = capsys.readouterr()
    assert [line for line in out.out.splitlines() if not line.startswith("  ")] == [f"{SCENARIOS / 'paper-fig3.toml'}: ok (paper-fig3: 5 agents, 10000 steps, law eq6, "
                                    f"L_G = 4)",
                                    f"{SCENARIOS / 'paper-fig4.toml'}: ok (paper-fig4: 5 agents, 10000 steps, law eq7, "
                                    f"L_G = 4)"]
    err = [line for line in out.err.splitlines() if not line.startswith("warning: ")]
    assert err[0].startswith(f"error: {tmp_path / 'gone.toml'}: cannot read")
    assert err[1].startswith(f"error: {bad}:") and "nonsense" in err[1]
    assert err[2] == "2 of 4 scenario files are bad"
    assert main(["check", str(SCENARIOS / "paper-fig4.toml")]) == 0


@pytest.mark.parametrize("command", [["fault", "{d}", "kill", "--agent", "2"], ["stop", "{d}"], ["status", "{d}"],
                                     ["report", "{d}"], ["export", "{d}", "--csv", "{d}/x.csv"]])
def test_a_folder_without_a_readable_run_json_is_one_line_and_exit_2(tmp_path, capsys, command):
    def argv(d):
        return [part.format(d=d) for part in command]

    assert main(argv(tmp_path / "missing")) == 2
    _one_error_line(capsys, "no such run folder")
    assert main(argv(tmp_path)) == 2
    _one_error_line(capsys, "not a run folder (no run.json")
    (tmp_path / "run.json").write_text('{"run_id": "x"')
    assert main(argv(tmp_path)) == 2
    _one_error_line(capsys, "run.json: not readable")
    (tmp_path / "run.json").write_text('{"run_id": "x"}')
    assert main(argv(tmp_path)) == 2
    _one_error_line(capsys, "not a run's run.json: no field 'router'")


@pytest.mark.parametrize("command", [["fault", "{d}", "kill", "--agent", "2"], ["stop", "{d}"]])
def test_fault_or_stop_to_a_run_that_is_not_running_says_so(tmp_path, capsys, command):
    def argv(d):
        return [part.format(d=d) for part in command]

    finished = _run_folder(tmp_path / "finished", alive=False, summary="completed")
    assert main(argv(finished)) == 2
    _one_error_line(capsys, f"{finished}: the run is not running: it has finished (completed)")
    gone = _run_folder(tmp_path / "gone", alive=False)
    assert main(argv(gone)) == 2
    _one_error_line(capsys, "the run is not running: its launcher is gone")
    # A launcher that still runs (this test, as far as run.json can tell) but no router:
    no_router = _run_folder(tmp_path / "no-router", alive=True)
    assert main(argv(no_router)) == 2
    _one_error_line(capsys, "the run is not running: no router answers at tcp/127.0.0.1:")


def test_status_of_a_run_that_is_not_running_exits_3(tmp_path, capsys):
    finished = _run_folder(tmp_path / "finished", alive=False, summary="interrupted")
    assert main(["status", str(finished)]) == 3
    assert capsys.readouterr().out == f"{finished}: not running: it has finished (interrupted)\n"


def test_status_imports_neither_the_codec_numpy_nor_the_scenario_model(tmp_path):
    """What keeps `formation status` short (docs/benchmarks.md): its whole path, in a fresh
    interpreter as the command runs it, loads none of the heavy modules."""
    finished = _run_folder(tmp_path / "finished", alive=False, summary="completed")
    heavy = ("numpy", "formation_swarm.bus.wire", "formation_swarm.scenario.model", "rerun", "importlib.metadata")
    code = (f"import sys; from formation_swarm.cli.main import main; code = main(['status', {str(finished)!r}]); "
            f"print(code, [m for m in {heavy!r} if m in sys.modules])")
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.splitlines()[-1] == "3 []", out.stdout


def test_status_shows_the_progress_the_launcher_kept_while_it_is_recent(tmp_path):
    from formation_swarm.rundir.progress import Kept, keep, kept

    path = tmp_path / ".progress"
    assert kept(path) is None  # none yet
    keep(path, _progress(999, 10000, 900.0))
    assert kept(path) == Kept(1.0, 999, 10000, 900.0)
    assert progress_line("", kept(path)) == progress_line("", _progress(999, 10000, 900.0))
    os.utime(path, (0, 0))  # a launcher that stopped writing long ago
    assert kept(path) is None
    path.write_text("{")  # torn or foreign: as none
    assert kept(path) is None


@pytest.mark.parametrize("argv", [["-v", "run", "x.toml", "--mode", "realtime", "--rate", "200", "-q"],
                                  ["status", "d"], ["stop", "d", "--timeout", "3"], ["laws", "check", "eq7"],
                                  ["fault", "d", "kill", "--agent", "2"], ["view", "d", "--screenshot", "p.png"],
                                  ["keys", "init"], ["export", "d", "--csv", "c.csv"]])
def test_the_parser_of_one_subcommand_reads_its_arguments_as_the_whole_parser(argv):
    from formation_swarm.cli.main import _command_of, parser

    assert vars(parser(_command_of(argv)).parse_args(argv)) == vars(parser().parse_args(argv))


def test_a_scenario_path_that_no_longer_exists_is_one_line_and_exit_2(tmp_path, capsys):
    run = _run_folder(tmp_path / "run", alive=True, scenario=tmp_path / "deleted.toml")
    assert main(["fault", str(run), "kill", "--agent", "2"]) == 2
    _one_error_line(capsys, f"{tmp_path / 'deleted.toml'}: cannot read")
    assert main(["report", str(run)]) == 2  # its own scenario.toml is not there either
    _one_error_line(capsys, "scenario.toml: cannot read")
    assert main(["run", str(tmp_path / "deleted.toml"), "--out", str(tmp_path / "out")]) == 2
    _one_error_line(capsys, "deleted.toml: cannot read")


def test_log_level_from_v_and_q():
    assert log_level(0, 0) == "INFO"
    assert log_level(1, 0) == "DEBUG" and log_level(3, 0) == "DEBUG"
    assert log_level(0, 1) == "WARNING" and log_level(0, 2) == "ERROR" and log_level(0, 5) == "ERROR"


def test_v_and_q_count_before_and_after_the_subcommand():
    from formation_swarm.cli.main import parser

    a = parser().parse_args(["-v", "run", "x.toml", "-v"])
    assert (a.verbose + a.sub_verbose, a.quiet + a.sub_quiet) == (2, 0)
    a = parser().parse_args(["status", "-q", "d"])
    assert (a.verbose + a.sub_verbose, a.quiet + a.sub_quiet) == (0, 1)


def _progress(step, steps, rate):
    return wire.Progress("world", step + 1, (step + 1) * 0.001, step, steps, rate)


def test_progress_line_has_step_time_rate_and_eta():
    assert progress_line("fig4", _progress(999, 10000, 900.0)) == \
        "[fig4] t = 1.00 s  step 1000/10000  900 steps/s  ETA 0:10"
    assert progress_line("fig4", _progress(999, 4_000_000, 1000.0)).endswith("ETA 1:06:39")
    assert "ETA" not in progress_line("fig4", _progress(9999, 10000, 900.0))  # done
    assert "ETA" not in progress_line("fig4", _progress(0, 10000, 0.0))  # no rate yet
    assert "ETA" not in progress_line("fig4", _progress(10, 10000, 900.0), final=True)


class _Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_progress_rewrites_one_line_on_a_terminal_and_prints_plain_lines_otherwise():
    tty, plain = ProgressDisplay(_Terminal(), "fig4"), ProgressDisplay(io.StringIO(), "fig4")
    for p in (tty, plain):
        for step in (99, 199):
            p.latest = _progress(step, 10000, 500.0)
            p.last_line = 0.0  # as if the last line were long ago
            p.show()
        p.show(final=True)
    out = tty.stream.getvalue()
    assert out.count("\r") == 3 and out.count("\n") == 1 and out.endswith("\n") and "\x1b[K" in out
    assert "ETA 0:20" in out
    lines = plain.stream.getvalue().splitlines()
    assert lines[0] == "[fig4] t = 0.10 s  step 100/10000  500 steps/s  ETA 0:20"
    assert "\r" not in plain.stream.getvalue() and "\x1b" not in plain.stream.getvalue()


def test_the_readme_lists_every_subcommand_and_every_exit_code():
    from formation_swarm.cli.main import parser

    readme = (ROOT / "README.md").read_text()
    table = readme[readme.index("## The `formation` command"):readme.index("## Stopping and faults")]
    sub = next(a for a in parser()._actions if isinstance(a, argparse._SubParsersAction))
    for name in sub.choices:
        assert f"| `formation {name} " in table, name
    for flag in ("--version", "-v", "-q", "--view", "--serve"):
        assert flag in table, flag
    rows = tuple((int(line.split("|")[1]), line.split("|", 2)[2].rstrip().removesuffix("|").strip())
                 for line in table.splitlines() if line.startswith("| ") and line.split("|")[1].strip().isdigit())
    from formation_swarm.cli.main import EXIT_CODES
    from formation_swarm.rundir.summary import DEGRADED_EXIT, EXIT_CODE

    assert rows == EXIT_CODES  # the one table: `formation --help` prints the README's
    assert set(EXIT_CODE.values()) <= {c for c, _ in rows}
    assert "`degraded`" in dict(rows)[DEGRADED_EXIT] and "`unsafe`" in dict(rows)[3]


def test_help_lists_every_exit_code_of_the_table(capsys):
    from formation_swarm.cli.main import EXIT_CODES

    with pytest.raises(SystemExit):
        main(["--help"])
    out = " ".join(capsys.readouterr().out.split())
    for code, meaning in EXIT_CODES:
        assert f"{code} {' '.join(meaning.replace('`', '').split())}" in out, code


def test_view_opens_the_stream_of_a_running_run_and_the_files_of_a_finished_one(tmp_path, capsys):
    from formation_swarm.tools.view import viewer_targets

    running = _run_folder(tmp_path / "running", alive=True)
    assert main(["view", str(running)]) == 2
    _one_error_line(capsys, "the run is running without a live stream (start it with --view or --serve)")
    info = json.loads((running / "run.json").read_text())
    (running / "run.json").write_text(json.dumps(dict(info, stream="rerun+http://127.0.0.1:9876/proxy")))
    assert viewer_targets(running) == ["rerun+http://127.0.0.1:9876/proxy"]

    killed = _run_folder(tmp_path / "killed", alive=False)  # no merge: its launcher died
    assert main(["view", str(killed)]) == 2
    _one_error_line(capsys, "no recording at all")
    for name in ("world.rrd", "agent_1.rrd"):
        (killed / name).write_text("")
    assert viewer_targets(killed) == [str(killed / "agent_1.rrd"), str(killed / "world.rrd")]
    (killed / "recording.rrd").write_text("")
    assert viewer_targets(killed) == [str(killed / "recording.rrd")]


def test_a_bad_option_value_is_one_line_and_exit_2(tmp_path, capsys):
    scenario = str(SCENARIOS / "paper-fig4.toml")
    assert main(["run", scenario, "--out", str(tmp_path / "a"), "--rate", "50"]) == 2
    _one_error_line(capsys, "rate: only the realtime mode has a rate")
    assert main(["run", scenario, "--out", str(tmp_path / "b"), "--step-deadline", "0"]) == 2
    _one_error_line(capsys, "step-deadline: must be positive")
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()
