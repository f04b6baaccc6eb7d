"""The sweep's folder is checked as a run folder is (issue 37, attack 4): another user
(nobody) who prepared `--out`, or one of its scenarios/, runs/ or logs/, is refused before
anything there is read or written, and a symlink planted there is never written through.
The sweep's own files are 0640 and its folders 0700 whatever the umask."""

from __future__ import annotations

import json
import os
import stat
import subprocess
import sys

import pytest

from formation_swarm.experiments.spec import SpecError, load_spec
from formation_swarm.experiments.sweeping import open_sweep
from tests.conftest import ROOT, SCENARIOS, variant

NOBODY = 65534
SPEC = '[sweep]\nscenario = "fig4.toml"\nrepeats = 1\n\n[[axis]]\nfield = "control.d"\nvalues = [0.45, 0.5]\n'
as_root = pytest.mark.skipif(os.getuid() != 0, reason="needs root, to act as another user (nobody)")


@pytest.fixture
def spec(tmp_path):
    variant(SCENARIOS / "paper-fig4.toml", tmp_path / "fig4.toml", duration="0.2")
    path = tmp_path / "spec.toml"
    path.write_text(SPEC)
    return path


def _sweep(spec, out) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "formation_swarm", "sweep", str(spec), "--out", str(out)], cwd=ROOT,
                          capture_output=True, text=True, timeout=120)


def _trap(spec, folder, victim):
    """What nobody prepares: a sweep.json with the spec's hashes (anyone can compute them)
    and scenarios/p000-r00.toml a symlink to a file only root may write."""
    s = load_spec(spec)
    (folder / "scenarios").mkdir(parents=True)
    (folder / "sweep.json").write_text(json.dumps({"spec_sha256": s.sha256, "scenario_sha256": s.scenario_sha256,
                                                   "runs": {}}))
    (folder / "scenarios" / "p000-r00.toml").symlink_to(victim)


@as_root
def test_a_sweep_folder_another_user_prepared_is_refused_and_its_symlink_not_followed(spec, tmp_path):
    victim = tmp_path / "root-only.txt"
    victim.write_text("root's own\n")
    os.chmod(victim, 0o600)
    theirs = tmp_path / "theirs"
    _trap(spec, theirs, victim)
    for p in (theirs, theirs / "scenarios", theirs / "sweep.json"):
        os.lchown(p, NOBODY, NOBODY)
    os.chmod(theirs, 0o777)
    os.chmod(theirs / "scenarios", 0o777)
    done = _sweep(spec, theirs)
    assert done.returncode == 2, done.stderr
    assert done.stderr.strip().splitlines() == [
        f"error: --out {theirs}: the folder is owned by uid {NOBODY}, not by you (uid 0); choose a folder of your own"]
    assert victim.read_text() == "root's own\n"
    assert not (theirs / "runs").exists()
    # The folder is root's, but nobody owns its scenarios/ (and may write it): refused too.
    os.lchown(theirs, 0, 0)
    os.chmod(theirs, 0o700)
    done = _sweep(spec, theirs)
    assert done.returncode == 2, done.stderr
    assert f"its scenarios/ is owned by uid {NOBODY}" in done.stderr
    assert victim.read_text() == "root's own\n"


def test_a_symlink_in_the_sweeps_own_folder_is_replaced_not_written_through(spec, tmp_path):
    victim = tmp_path / "victim.txt"
    victim.write_text("the victim's own\n")
    mine = tmp_path / "mine"
    _trap(spec, mine, victim)
    os.chmod(mine, 0o700)
    sw = open_sweep(spec, mine)
    link = sw.scenario_file(sw.runs[0])
    assert not link.is_symlink() and link.read_text() == sw.runs[0].text
    assert victim.read_text() == "the victim's own\n"


def test_a_symlink_as_a_sweep_subfolder_is_refused(spec, tmp_path):
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir(mode=0o700)
    mine = tmp_path / "mine"
    _trap(spec, mine, tmp_path / "victim.txt")  # an earlier sweep's folder, as far as sweep.json says
    os.chmod(mine, 0o700)
    (mine / "logs").symlink_to(elsewhere)
    with pytest.raises(SpecError, match=r"its logs/ is a symlink"):
        open_sweep(spec, mine)
    assert not any(elsewhere.iterdir())


def test_the_sweeps_files_are_0640_and_its_folders_0700_whatever_the_umask(spec, tmp_path):
    old = os.umask(0)
    try:
        sw = open_sweep(spec, tmp_path / "new" / "out")
        sw.write_tables(figure=False)
    finally:
        os.umask(old)
    modes = {str(p.relative_to(sw.out)): stat.S_IMODE(p.lstat().st_mode) for p in sw.out.rglob("*")}
    modes["."] = stat.S_IMODE(sw.out.stat().st_mode)
    assert {k for k, m in modes.items() if m == 0o700} == {".", "scenarios", "runs", "logs"}, modes
    assert {k for k, m in modes.items() if m == 0o640} == {"sweep.json", "results.csv", "points.csv",
                                                           "scenarios/p000-r00.toml", "scenarios/p001-r00.toml"}, modes
    assert len(modes) == 9, modes
    assert stat.S_IMODE((tmp_path / "new").stat().st_mode) == 0o700
