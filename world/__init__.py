"""The world process: ground truth, kinematics (eq. 1), what each agent senses, metrics.

`kinematics` and `metrics` are pure; `reference` runs every agent in one loop over the
same pure functions; `node` is the process.
"""
