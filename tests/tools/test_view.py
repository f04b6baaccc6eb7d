"""What `formation run` tells a user to look at a run with, on this machine."""


def test_the_view_hint_fits_the_machine(tmp_path):
    from formation_swarm.tools.view import view_hint

    assert view_hint(tmp_path, {"DISPLAY": ":0"}) == f"formation view {tmp_path}"
    headless = view_hint(tmp_path, {})
    assert headless.startswith("no display here: ") and f"--screenshot {tmp_path / 'view.png'}" in headless
