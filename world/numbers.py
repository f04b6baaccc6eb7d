"""world.json: what the world writes at the end of a run, whatever the end was (read by
the launcher for summary.json)."""

from __future__ import annotations


def world_json(world, status: str, reason: str | None, unsafe: list[str], numbers: dict) -> dict:
    """The run's numbers: how it ended, its pace, bad messages, faults, the speed limit and
    the assumptions (`world.node.World`), the real-time figures, and the recorder's metrics
    (`numbers`)."""
    sc, done = world.sc, world.steps_done
    elapsed = (world.t_last - world.t_first) if world.t_first and world.t_last else 0.0
    stats = {
        "status": status,
        "reason": reason,
        "unsafe": unsafe,
        "n": sc.n,
        "dt": sc.run.dt,
        "steps": sc.run.steps,
        "steps_done": done,
        "sim_time": done * sc.run.dt,
        "wall_first_step": world.t_first,
        "wall_last_step": world.t_last,
        "steps_per_second": done / elapsed if elapsed > 0 else None,
        "bad_messages": world.bad,
        "stale_commands": world.lockstep.stale,
        "sensing_resent": world.resent,  # lockstep: sensing sent again to an agent that had not answered
        "stop_resent": world.stop_resent,  # the stop sent again to an agent still up after it
        "step_deadline": world.step_deadline,
        "faults": world.fault_counts | world.health.counts | {"second_tokens": world.presence.second_tokens}
                  | {"law_failures": {str(i): r for i, r in sorted(world.health.law_failures.items())}},
        "fault_intervals": world.fault_intervals,
        "mode": world.mode,
        "speed_limit": {
            "max_speed": sc.control.max_speed,
            "clipped": int(world.clipped.sum()),  # agent-steps whose velocity was clipped
            "agents": {str(i): int(c) for i, c in zip(sc.ids, world.clipped) if c},
            "first": world.first_clip,
        },
        "assumptions": world.assumptions,
        "agreement": world.agreement_numbers(),
    }
    if world.realtime is not None:
        stats["realtime"] = world.realtime
    stats.update(numbers)
    return stats
