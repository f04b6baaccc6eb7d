"""TLS with mutual certificates from the swarm's authority, on loopback (the hosts tests in
network namespaces need `formation host`, issue 10); and the rule that keeps plain TCP on
loopback."""

import stat
import time

import pytest
import zenoh

from formation_swarm.bus.session import client_config, free_tcp_endpoint, router_config
from formation_swarm.bus.tls import InsecureEndpoint, check_endpoints, read_bundle, use_tls
from formation_swarm.cli.main import main
from formation_swarm.security import authority as keys


@pytest.fixture(scope="module")
def swarm_keys(tmp_path_factory):
    """Two authorities: the swarm's (host alpha, and beta issued by it) and a stranger's."""
    tmp = tmp_path_factory.mktemp("keys")
    alpha = keys.init(tmp / "swarm", "alpha")
    beta = keys.issue("beta", tmp / "beta.json", tmp / "swarm", addresses=("127.0.0.1",))
    gamma = keys.init(tmp / "stranger", "gamma")
    return tmp, alpha, beta, gamma


def _mode(path):
    return stat.S_IMODE(path.stat().st_mode)


def test_keys_init_makes_a_private_authority_and_bundles_only_their_owner_reads(swarm_keys):
    tmp, alpha, beta, _ = swarm_keys
    folder = tmp / "swarm"
    assert _mode(folder) == 0o700 and _mode(folder / "ca.key") == 0o600
    assert _mode(alpha) == 0o600 and _mode(beta) == 0o600
    a, b = read_bundle(alpha), read_bundle(beta)
    assert a.ca == b.ca == (folder / "ca.pem").read_text()
    assert a.cert != b.cert and a.key != b.key and "PRIVATE KEY" in b.key
    with pytest.raises(keys.KeysError, match="already holds an authority"):
        keys.init(folder, "alpha")
    beta.chmod(0o644)
    try:
        with pytest.raises(ValueError, match="readable by others"):
            read_bundle(beta)
    finally:
        beta.chmod(0o600)


def test_a_host_with_a_certificate_from_the_authority_connects_and_others_are_refused(swarm_keys):
    _, alpha, beta, gamma = swarm_keys
    endpoint = "tls/" + free_tcp_endpoint().split("/", 1)[1]
    with zenoh.open(use_tls(router_config([endpoint]), read_bundle(alpha))) as router:
        got = []
        sub = router.declare_subscriber("tls/check", lambda s: got.append(s.payload.to_bytes()))
        with zenoh.open(use_tls(client_config([endpoint]), read_bundle(beta))) as member:
            member.put("tls/check", b"hello")
            for _ in range(100):
                if got:
                    break
                time.sleep(0.05)
        assert got == [b"hello"]
        with pytest.raises(zenoh.ZError, match="Unable to connect"):  # another authority's host
            zenoh.open(use_tls(client_config([endpoint]), read_bundle(gamma)))
        no_cert = client_config([endpoint])  # trusts the authority, holds no certificate
        no_cert.insert_json5("transport/link/tls/root_ca_certificate", f'"{swarm_keys[0] / "swarm" / "ca.pem"}"')
        with pytest.raises(zenoh.ZError, match="Unable to connect"):
            zenoh.open(no_cert)
        plain = client_config(["tcp/" + endpoint.split("/", 1)[1]])
        with pytest.raises(zenoh.ZError, match="Unable to connect"):
            zenoh.open(plain)
        sub.undeclare()


@pytest.mark.parametrize("endpoint", ["tcp/127.0.0.1:7447", "tcp/127.0.0.2:7447", "tcp/localhost:7447",
                                      "tcp/[::1]:7447", "tls/192.0.2.7:7447", "tls/[2001:db8::1]:7447"])
def test_loopback_and_tls_endpoints_pass(endpoint):
    assert check_endpoints([endpoint], insecure=False) is None


@pytest.mark.parametrize("endpoint", ["tcp/0.0.0.0:7447", "tcp/192.0.2.7:7447", "tcp/[2001:db8::1]:7447",
                                      "udp/192.0.2.7:7447", "tcp/robot-3.local:7447"])
def test_a_plain_endpoint_off_loopback_is_refused_unless_insecure(endpoint):
    with pytest.raises(InsecureEndpoint, match="must be tls/"):
        check_endpoints(["tcp/127.0.0.1:1", endpoint], insecure=False)
    assert "unencrypted off loopback" in check_endpoints([endpoint], insecure=True)


def test_formation_run_refuses_tcp_off_loopback_with_exit_2(tmp_path, capsys):
    from tests.conftest import SCENARIOS

    args = ["run", str(SCENARIOS / "paper-fig4.toml"), "--out", str(tmp_path / "run")]
    assert main([*args, "--listen", "tcp/0.0.0.0:7447"]) == 2
    assert "tcp/0.0.0.0:7447: an endpoint off loopback must be tls/" in capsys.readouterr().err
    assert main([*args, "--listen", "tls/127.0.0.1:7447"]) == 2
    assert "needs this host's key bundle" in capsys.readouterr().err
    assert not (tmp_path / "run").exists()
