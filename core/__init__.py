"""The pure core: the paper's maths and one agent step, on numpy arrays.

Nothing here imports middleware, a clock or logging, nor any other package of this
project: `laws` (eq. 4-8), `trajectory` (eq. 3), `avoidance` (eq. 11-12, Sec. 3.4),
`agreement` and `consensus` (Sec. 3.2, Algorithm 1), `controller` (one agent's command),
`step` (one agent's step as a transition), `geometry`, `kinematics` (eq. 1 and sensing),
`faults` (the fault schedule), `metrics` and `reference` (the in-process run).
"""
