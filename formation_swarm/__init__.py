"""formation-swarm: a leader-follower formation with obstacle avoidance (Deghat, Shames,
Anderson), run as a distributed system over Eclipse Zenoh and recorded to Rerun.

The Python API for notebooks and scripts (docs/experiments.md):

    import formation_swarm as fs
    sc = fs.load("scenarios/paper-fig4.toml")           # a frozen, validated Scenario
    r = fs.run(sc)                                       # one `formation run`, read back
    r.summary["status"], r.t.shape, r.s.shape            # (steps,), (steps, n, dim)
    again = fs.open_run(r.run_dir)                       # a finished run folder, read back
    sw = fs.sweep("sweeps/fig6-loss.toml", out="runs/loss")
    fz = fs.falsify("sweeps/falsify/fig3.toml", out="runs/falsify")   # falsify.json as a dict

The rooms below are installed as `formation_swarm.<folder>` from the tree's top-level
folders (docs/architecture.md); names are loaded on first use, so `import formation_swarm`
costs nothing.
"""

import importlib

_WHERE = {
    **dict.fromkeys(("Scenario", "ScenarioError", "load", "loads", "dumps"), "formation_swarm.scenario"),
    **dict.fromkeys(("RunResult", "SweepResult", "falsify", "open_run", "read_sweep", "run", "sweep"),
                    "formation_swarm.experiments"),
}
__all__ = sorted(_WHERE)


def __getattr__(name: str):
    if name == "__version__":
        from importlib.metadata import version

        return version("formation-swarm")
    if name not in _WHERE:
        raise AttributeError(f"module 'formation_swarm' has no attribute {name!r}")
    return getattr(importlib.import_module(_WHERE[name]), name)


def __dir__() -> list[str]:
    return sorted({*globals(), *_WHERE})
