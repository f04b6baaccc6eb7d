"""Agent processes: the leader and the followers, one OS process each.

`laws` holds the paper's control laws (eq. 4-8) as pure functions, `trajectory` the
leader's f(t) (eq. 3), `controller` binds them to one agent, and `node` is the process.
"""
