"""A run's credentials: fresh per run, one file per user that only its owner can read."""

import os
import stat

import pytest

from formation_swarm.bus import access
from formation_swarm.scenario import load
from tests.conftest import SCENARIOS


def test_each_run_makes_fresh_secrets_for_every_process():
    sc = load(SCENARIOS / "paper-fig4.toml")
    a, b = access.make_credentials(sc), access.make_credentials(sc)
    assert set(a) == {"world", "control", "bridge", *(f"agent-{i}" for i in sc.ids)}
    assert all(a[u].password != b[u].password for u in a)
    assert len({c.password for c in a.values()}) == len(a)
    assert a["world"].password not in repr(a["world"])


def test_credentials_are_written_0600_in_a_0700_folder_and_read_back(tmp_path):
    sc = load(SCENARIOS / "paper-fig4.toml")
    creds = access.make_credentials(sc)
    dictionary = access.write_credentials(tmp_path, creds)
    folder = access.credentials_dir(tmp_path)
    assert stat.S_IMODE(folder.stat().st_mode) == 0o700
    for user, cred in creds.items():
        path = access.credential_path(tmp_path, user)
        assert stat.S_IMODE(path.stat().st_mode) == 0o600
        assert access.read_credential(path) == cred
    assert stat.S_IMODE(dictionary.stat().st_mode) == 0o600
    assert len(dictionary.read_text().splitlines()) == len(creds)
    access.remove_credentials(tmp_path)
    assert not folder.exists()


def test_a_credentials_file_others_can_read_is_refused(tmp_path):
    path = tmp_path / "agent-1.cred"
    path.write_text("agent-1:secret\n")
    os.chmod(path, 0o644)
    with pytest.raises(ValueError, match="readable by others"):
        access.read_credential(path)
    os.chmod(path, 0o600)
    assert access.read_credential(path).user == "agent-1"
