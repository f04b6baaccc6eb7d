"""Algorithm 1 on (σ, θ) as one pair (issue 9, bug 1), asserted from the recordings: a
passage's rotation is applied whatever its sign, and with two passages the agreed pair is
always one passage's, never σ from one and θ from the other."""

import numpy as np
import pytest

from formation_swarm.core import agreement
from formation_swarm.core.reference import run_reference
from formation_swarm.recording.read import read_scalars, read_trajectories
from formation_swarm.scenario import load
from tests.conftest import SCENARIOS, run_scenario, variant

D = 2 * np.sqrt(2)  # the enclosing diameter of fig. 6's square
WIDE = 3.0  # sigma = D / (3 - 2 d) = 1.088


def _fig6(tmp, name, duration, passages):
    """Fig. 6 at dt = 2 ms with its passage replaced by `passages` (TOML tables)."""
    path = variant(SCENARIOS / "paper-fig6.toml", tmp / f"{name}.toml", dt="0.002", duration=duration,
                   name=f'"{name}"')
    text = path.read_text()
    start, end = text.index("[[passage]]"), text.index("[graph]")
    path.write_text(text[:start] + "".join(passages) + text[end:])
    return path


def _passage(x, width, rotation):
    return f"[[passage]]\ncenter = [{x}, 0.0]\naxis = [1.0, 0.0]\nlength = 1.0\nwidth = {float(width)!r}\nrotation = {rotation}\n\n"


def _agreed(run_dir):
    """(steps, agents, 2): the (σ, θ) each agent applied at each recorded step."""
    rrd = run_dir / "recording.rrd"
    sigma, theta = read_scalars(rrd, "metrics/sigma"), read_scalars(rrd, "metrics/theta")
    keys = sorted(sigma, key=lambda e: int(e.rsplit("_", 1)[1]))
    s = np.hstack([sigma[e][1] for e in keys])
    t = np.hstack([theta[e.replace("sigma", "theta")][1] for e in keys])
    return np.stack([s, t], axis=2)


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("rotation")
    # B needs sigma = 4 (fig. 6's width), A only 1.088: B ranks higher.
    narrow = D / 4 + 0.4
    cases = {
        "turn-minus": [_passage(4.0, WIDE, -0.5)],
        "turn-plus": [_passage(4.0, WIDE, 0.5)],
        "two-passages": [_passage(4.0, WIDE, -0.5), _passage(6.5, narrow, 0.3)],
    }
    out = {}
    for name, passages in cases.items():
        path = _fig6(tmp, name, "5.0", passages)
        run_dir = tmp_path_factory.mktemp(name)
        result = run_scenario(path, run_dir)
        assert result.returncode == 0, result.stderr
        out[name] = (run_dir, load(path))
    return out


@pytest.mark.parametrize("name, rotation", [("turn-minus", -0.5), ("turn-plus", 0.5)])
def test_a_passage_turns_the_formation_by_its_rotation_of_either_sign(runs, name, rotation):
    run_dir, sc = runs[name]
    agreed = _agreed(run_dir)
    sigma = D / (WIDE - 2 * sc.control.d)
    held = np.isclose(agreed[:, :, 0], sigma) & (agreed[:, :, 1] == rotation)
    assert held.all(axis=1).any(), f"no step at which every agent holds (sigma, theta) = ({sigma:.3f}, {rotation})"
    # every recorded pair is the passage's or none
    none = (agreed[:, :, 0] == 1.0) & (agreed[:, :, 1] == 0.0)
    assert (held | none).all()
    # and the formation really turned: at the step all held it longest, the shape is R(θ) δ / σ
    tr = read_trajectories(run_dir)
    steps = read_scalars(run_dir / "recording.rrd", "metrics/sigma")[f"/metrics/sigma/agent_{sc.ids[0]}"][0]
    k = steps[np.flatnonzero(held.all(axis=1))[-1]]
    got = tr.s[k] - tr.s[k, sc.index(sc.leader.id)]
    np.testing.assert_allclose(got, agreement.rotate(sc.delta, rotation) / sigma, atol=0.05)


def test_with_two_passages_the_agreed_pair_is_always_one_passages(runs):
    run_dir, sc = runs["two-passages"]
    agreed = _agreed(run_dir)
    a = (D / (WIDE - 2 * sc.control.d), -0.5)
    b = (4.0, 0.3)
    pairs = {(round(s, 9), t) for s, t in agreed.reshape(-1, 2)}
    allowed = {(1.0, 0.0), (round(a[0], 9), a[1]), (round(b[0], 9), b[1])}
    assert pairs <= allowed, f"mixed pairs: {pairs - allowed}"
    assert (round(a[0], 9), a[1]) in pairs and (round(b[0], 9), b[1]) in pairs


@pytest.mark.parametrize("name", ["turn-minus", "two-passages"])
def test_rotating_runs_equal_the_reference(runs, name):
    run_dir, sc = runs[name]
    assert np.abs(read_trajectories(run_dir).s - run_reference(sc).s).max() <= 1e-9
