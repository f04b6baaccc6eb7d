"""`formation view RUN_DIR`: the Rerun viewer on a run. A running run with a live stream
(`--view`/`--serve`) is joined through its proxy, which replays the run from its start; a
finished run opens its merged recording.

`formation view RUN_DIR --screenshot FILE [--time T]` renders the run to a PNG with no
display: a headless viewer (the rerun binary's `--headless`) is driven through rerun's
ViewerClient, which says when the recording has loaded; only then is the time cursor set,
and the picture is taken once it has stopped changing (the views draw "Loading…" for some
frames after the cursor moves). (`--headless --screenshot-to` takes its picture after the
first frames, before a recording of some MB has loaded.)
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from formation_swarm import recording
from formation_swarm.bus.processes import free_port, stop_processes
from formation_swarm.rundir.folder import UserError, read_run

WINDOW = "1600x900"  # Mesa's lavapipe failed at 1920x1080 with texture validation errors
LOAD_TIMEOUT = 120.0  # s for the headless viewer to start and load the recording
NO_DISPLAY = ("no display to open the viewer on (DISPLAY and WAYLAND_DISPLAY are unset): "
              "run with `formation run … --serve` and open the web viewer URL it prints in a browser, "
              "or render a picture with `formation view DIR --screenshot FILE [--time T]`")


def viewer_targets(run_dir: Path) -> list[str]:
    """What to open: the live stream's URL, the merged recording, or (a run that ended
    without a merge, e.g. its launcher was killed) every process's own file: they share
    the run's recording id, so the viewer shows them as one recording."""
    info = read_run(run_dir)
    running = info.launcher_alive() is not False and info.finished_status() is None
    if running:
        if info.stream:
            return [info.stream]
        raise UserError(f"{run_dir}: the run is running without a live stream (start it with --view or --serve); "
                        f"its recording is merged when it ends")
    rrd = info.run_dir / "recording.rrd"
    if rrd.is_file():
        return [str(rrd)]
    parts = sorted(str(p) for p in info.run_dir.glob("*.rrd"))
    if not parts:
        raise UserError(f"{run_dir}: no recording at all (the run wrote no .rrd file)")
    return parts


def has_display(env=os.environ) -> bool:
    return sys.platform != "linux" or any(env.get(k) for k in ("DISPLAY", "WAYLAND_DISPLAY", "WAYLAND_SOCKET"))


def view_hint(run_dir: Path, env=os.environ) -> str:
    """How to look at a finished run from here: the viewer where there is a display, else
    the commands that need none."""
    if has_display(env):
        return f"formation view {run_dir}"
    return (f"no display here: formation view {run_dir} --screenshot {Path(run_dir) / 'view.png'}, "
            f"or formation view {run_dir} on a machine with one")


def view(run_dir: Path, viewer_args: list[str] = ()) -> int:
    """Become the viewer (exec): a signal to this process reaches the viewer itself, and no
    viewer is left behind when this process is stopped."""
    args = list(viewer_args)
    if args[:1] == ["--"]:
        args = args[1:]
    targets = viewer_targets(run_dir)
    if "--headless" not in args and not has_display():
        raise UserError(NO_DISPLAY)
    binary = recording.rerun_binary()
    sys.stdout.flush()
    sys.stderr.flush()
    os.execv(binary, [binary, *targets, *args])
    return 1  # not reached


def screenshot(run_dir: Path, out: Path, at: float | None = None, timeout: float = LOAD_TIMEOUT,
               window: str = WINDOW) -> Path:
    """Render the run at simulated time `at` (s; default: its last recorded time) to the PNG
    `out`, in a headless viewer, once the recording has loaded. Returns `out`."""
    targets = viewer_targets(run_dir)
    if at is None and targets[0].startswith("rerun+"):
        raise UserError(f"{run_dir}: the run is running: say at which simulated time with --time T")
    out = Path(out).resolve()
    out.parent.mkdir(parents=True, exist_ok=True)
    port = free_port()
    env = dict(os.environ)
    with tempfile.TemporaryDirectory(prefix="formation-view-") as xdg:
        env.setdefault("XDG_RUNTIME_DIR", xdg)  # the viewer wants one; a headless session may have none
        args = [recording.rerun_binary(), "--headless", "--window-size", window, "--port", str(port),
                "--hide-welcome-screen"]
        if sys.platform == "linux":
            args += ["--renderer", "vulkan"]  # Mesa's lavapipe where there is no GPU
        log = tempfile.TemporaryFile()
        viewer = subprocess.Popen(args, env=env, stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                  start_new_session=True)
        try:
            client = _connect(f"rerun+http://127.0.0.1:{port}/proxy", viewer, log, time.monotonic() + timeout)
            client.open(targets)
            end = _loaded(client, at, viewer, log, time.monotonic() + timeout)
            t = end if at is None else at
            client.set_time("sim_time", duration=float(t), play_state="paused")
            live = targets[0].startswith("rerun+")
            # A live run's plots and time panel grow with every batch that arrives: there
            # the World view (paused at t) is what has to settle.
            world = next((v.view_id for v in client.get_state().views if v.name == "World"), None) if live else None
            png = _settled(client, viewer, log, time.monotonic() + timeout, world)
            out.write_bytes(client.take_screenshot() if live else png)
        finally:
            stop_processes([viewer], 10.0)
            log.close()
    return out


NO_ADAPTER = ("no graphics adapter for the headless viewer (it renders with Vulkan): install a Vulkan "
              "driver, e.g. Debian's mesa-vulkan-drivers for a software one")


def _viewer_failed(viewer: subprocess.Popen, log, what: str) -> UserError:
    log.seek(0)
    lines = log.read().decode(errors="replace").strip().splitlines()
    if any("No graphics adapter" in line or "no suitable adapter" in line.lower() for line in lines):
        return UserError(NO_ADAPTER)  # the viewer's last line is only where to report bugs
    tail = lines[-1:] or ["no output"]
    return UserError(f"the headless viewer {what}: {tail[0][-300:]}")


def _connect(url: str, viewer: subprocess.Popen, log, deadline: float):
    from rerun.experimental import ViewerClient

    while True:
        if viewer.poll() is not None:
            raise _viewer_failed(viewer, log, f"exited with code {viewer.returncode}")
        try:
            client = ViewerClient.connect(url)
            client.get_state()
            return client
        except Exception:  # not listening yet
            if time.monotonic() > deadline:
                raise _viewer_failed(viewer, log, "did not answer") from None
            time.sleep(0.2)


def _settled(client, viewer: subprocess.Popen, log, deadline: float, view_id: str | None = None,
             pause: float = 0.5) -> bytes:
    """The viewer's picture (or one view's) once it has stopped changing. Loaded is not yet
    drawn: the first frames after the time cursor moves show "Loading…" in the views
    (their queries run over several frames, with an animated indicator), so the picture is
    taken again until two in a row are the same."""
    last = None
    while True:
        if viewer.poll() is not None:
            raise _viewer_failed(viewer, log, f"exited with code {viewer.returncode}")
        png = client.take_screenshot(view_id)
        if png == last:
            return png
        if time.monotonic() > deadline:
            raise UserError(f"the headless viewer's picture did not settle within {LOAD_TIMEOUT:g} s")
        last = png
        time.sleep(pause)


def _loaded(client, at: float | None, viewer: subprocess.Popen, log, deadline: float) -> float:
    """Wait until the viewer has loaded the recording (up to `at` for a live stream);
    returns the last time on its `sim_time` timeline, in s."""
    while True:
        if viewer.poll() is not None:
            raise _viewer_failed(viewer, log, f"exited with code {viewer.returncode}")
        state = client.get_state()
        ends = [tl.end for r in state.recordings if r.store_id.startswith("Recording")
                for tl in r.timelines if tl.name == "sim_time" and tl.end is not None]
        end = max(ends) / 1e9 if ends else None
        # A file is loaded when nothing is loading; a live stream loads for as long as it
        # runs, so there the data up to `at` is enough.
        if end is not None and (at <= end if at is not None else not state.loading):
            return end
        if time.monotonic() > deadline:
            raise UserError(f"the headless viewer did not load the recording within {LOAD_TIMEOUT:g} s"
                            + (f" (up to t = {at:g} s)" if at is not None else ""))
        time.sleep(0.2)
