"""A host's key bundle holds its router's link password, which only the holder of the
swarm's authority can derive (launcher.keys.host_password)."""

from formation_swarm.bus.tls import read_bundle
from formation_swarm.security import authority as keys


def test_an_issued_bundle_holds_the_password_the_authority_derives_and_no_other(tmp_path):
    swarm, other = tmp_path / "swarm", tmp_path / "other"
    keys.init(swarm, "a")
    keys.init(other, "a")
    b = read_bundle(keys.issue("b", tmp_path / "b.json", swarm))
    assert b.password == keys.host_password(swarm, "b") and len(b.password) == 64
    assert b.password != keys.host_password(swarm, "c")  # another host's
    assert b.password != keys.host_password(other, "b")  # another authority's
    assert "password" not in repr(b) and b.password not in repr(b)
