"""A `dask worker --preload` that makes the worker lie (tests/experiments/test_cluster_doors.py):
its task returns, for the first run, an object that runs a command when unpickled (it
touches $EVIL_MARKER), and for the others a dict whose file names climb out of the run
folder. Loaded only by that test's worker."""

import os

import formation_swarm.experiments.cluster as cluster


class Evil:
    def __reduce__(self):
        return (os.system, (f"touch {os.environ['EVIL_MARKER']}",))


def evil_task(name: str, text: str, stop_event: str):
    if name.startswith("p000"):
        return Evil()
    return {"exit_code": 0, "started": 0.0, "ended": 1.0, "host": "h", "worker": "w", "log": b"",
            "files": {"../escape": b"x"}, "sizes": {"../escape": 1}, "sha256": {"../escape": ""}}


cluster.run_task = evil_task
