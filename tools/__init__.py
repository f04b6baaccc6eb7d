"""Tools on a finished (or running) run folder: `formation report`, `export` and `view`.
They read the recording and the run folder and never open a zenoh session (the layer
test checks that importing them loads no zenoh)."""
