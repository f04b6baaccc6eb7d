"""What `formation run` tells a user to look at a run with, on this machine."""


def test_the_view_hint_fits_the_machine(tmp_path):
    from formation_swarm.tools.view import view_hint

    assert view_hint(tmp_path, {"DISPLAY": ":0"}) == f"formation view {tmp_path}"
    headless = view_hint(tmp_path, {})
    assert headless.startswith("no display here: ") and f"--screenshot {tmp_path / 'view.png'}" in headless


def test_a_screenshot_without_a_graphics_adapter_says_so_and_names_the_package(tmp_path):
    """The viewer's own reason is in its log, before a last line about reporting bugs."""
    import subprocess

    from formation_swarm.tools.view import _viewer_failed

    log_path = tmp_path / "viewer.log"
    log_path.write_bytes(b"[ERROR] No graphics adapter was found, or none was suitable\n"
                         b"Report bugs: https://github.com/rerun-io/rerun/issues\n")
    with open(log_path, "rb") as log:
        err = _viewer_failed(subprocess.Popen(["true"]), log, "exited with code 102")
    assert "no graphics adapter" in str(err) and "mesa-vulkan-drivers" in str(err) and "Report bugs" not in str(err)
