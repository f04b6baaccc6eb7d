"""Key expressions: the only place that builds a zenoh key string.

    formation/<run>/world/sense/<i>    world -> agent i: what i senses (lockstep step k)
    formation/<run>/agent/<i>/cmd      agent i -> world: velocity command
    formation/<run>/agent/<i>/status   agent i -> agents that sense it: offset (queryable too)
    formation/<run>/agent/<i>/round    agent i -> its communication neighbours: Algorithm 1
    formation/<run>/agent/<i>/agreed   agent i -> its communication neighbours: its latest Algorithm 1 result
    formation/<run>/agent/<i>/evasion  agent i -> agents that sense it: Algorithm 2 notices
    formation/<run>/agent/<i>/ack      agent i -> the agents it senses: notice applied
    formation/<run>/world/progress     world -> launcher
    formation/<run>/world/state        world -> a ROS 2 bridge: every agent's position, throttled, only when one listens
    formation/<run>/alive/agent/<i>/<zid>  liveliness token of agent i's process (session zid), declared when ready
    formation/<run>/alive/world        liveliness token of the world
    formation/<run>/alive/launcher     liveliness token of the launcher: status/stop find it, children and hosts stop when it goes
    formation/<run>/control/fault      `formation fault` -> world: inject a fault now
    formation/<run>/control/stop       `formation stop` -> launcher: stop the run, as Ctrl-C
    formation/<run>/world/faults       world -> agents, launcher: a fault added, started, ended

Between the launcher and a `formation host` daemon (not per run; the messages carry the run id):

    formation/host/<name>/alive        liveliness token of host <name>
    formation/host/<name>/request      queryable: start agents, signal one, send the files, release
    formation/host/<name>/exit         host -> launcher: one of its processes ended
"""

from __future__ import annotations

ROOT = "formation"


def _check(run: str) -> str:
    if not run or any(c in run for c in "/*$?#"):
        raise ValueError(f"run id: not a valid key chunk: {run!r}")
    return run


def sensing(run: str, agent: int) -> str:
    return f"{ROOT}/{_check(run)}/world/sense/{int(agent)}"


def command(run: str, agent: int) -> str:
    return f"{ROOT}/{_check(run)}/agent/{int(agent)}/cmd"


def all_commands(run: str) -> str:
    """The world's one wildcard: every agent's commands."""
    return f"{ROOT}/{_check(run)}/agent/*/cmd"


def status(run: str, agent: int) -> str:
    return f"{ROOT}/{_check(run)}/agent/{int(agent)}/status"


def round_(run: str, agent: int) -> str:
    return f"{ROOT}/{_check(run)}/agent/{int(agent)}/round"


def agreed(run: str, agent: int) -> str:
    return f"{ROOT}/{_check(run)}/agent/{int(agent)}/agreed"


def evasion(run: str, agent: int) -> str:
    return f"{ROOT}/{_check(run)}/agent/{int(agent)}/evasion"


def ack(run: str, agent: int) -> str:
    return f"{ROOT}/{_check(run)}/agent/{int(agent)}/ack"


def progress(run: str) -> str:
    return f"{ROOT}/{_check(run)}/world/progress"


def state(run: str) -> str:
    return f"{ROOT}/{_check(run)}/world/state"


def alive_agent(run: str, agent: int, process: str = "0") -> str:
    """The token of one process of agent i: `process` is its session's zid, so that two
    processes (a restart, or anyone else holding i's credentials) never share a token."""
    if not process or any(c in process for c in "/*$?#"):
        raise ValueError(f"process: not a valid key chunk: {process!r}")
    return f"{ROOT}/{_check(run)}/alive/agent/{int(agent)}/{process}"


def alive_agent_processes(run: str, agent: int) -> str:
    """Every process token of agent i (what agent i may declare)."""
    return f"{ROOT}/{_check(run)}/alive/agent/{int(agent)}/*"


def alive_agents(run: str) -> str:
    return f"{ROOT}/{_check(run)}/alive/agent/*/*"


def process_of(key: str) -> str:
    """The process chunk of an `.../alive/agent/<i>/<process>` key."""
    return str(key).rsplit("/", 1)[-1]


def alive_world(run: str) -> str:
    return f"{ROOT}/{_check(run)}/alive/world"


def alive_launcher(run: str) -> str:
    return f"{ROOT}/{_check(run)}/alive/launcher"


def control_fault(run: str) -> str:
    return f"{ROOT}/{_check(run)}/control/fault"


def control_stop(run: str) -> str:
    return f"{ROOT}/{_check(run)}/control/stop"


def control(run: str) -> str:
    """Every control key (`control/fault`, and those a later command adds)."""
    return f"{ROOT}/{_check(run)}/control/**"


def run_space(run: str) -> str:
    """Every key of a run."""
    return f"{ROOT}/{_check(run)}/**"


def faults(run: str) -> str:
    return f"{ROOT}/{_check(run)}/world/faults"


def alive_all(run: str) -> str:
    """Every liveliness token of the run: the launcher's, the world's, the agents'."""
    return f"{ROOT}/{_check(run)}/alive/**"


def check_host_name(name: str) -> str:
    """A host name is one key chunk of letters, digits, '-' and '_'."""
    if not name or not all(c.isascii() and (c.isalnum() or c in "-_") for c in name):
        raise ValueError(f"host name: expected letters, digits, '-' or '_', got {name!r}")
    return name


def host_alive(name: str) -> str:
    return f"{ROOT}/host/{check_host_name(name)}/alive"


def all_hosts_alive() -> str:
    return f"{ROOT}/host/*/alive"


def host_of(key: str) -> str:
    """The host name in a `formation/host/<name>/...` key."""
    parts = str(key).split("/")
    if len(parts) < 3 or parts[0] != ROOT or parts[1] != "host":
        raise ValueError(f"no host name in key {key!r}")
    return parts[2]


def host_space(name: str) -> str:
    """Every key of host `name`'s daemon: its token, its requests, its agents' exits."""
    return f"{ROOT}/host/{check_host_name(name)}/**"


def host_request(name: str) -> str:
    return f"{ROOT}/host/{check_host_name(name)}/request"


def host_exit(name: str) -> str:
    return f"{ROOT}/host/{check_host_name(name)}/exit"


def agent_of(key: str) -> int:
    """The agent id in an `.../agent/<i>/...` or `.../alive/agent/<i>` or `.../sense/<i>` key."""
    parts = str(key).split("/")
    for marker in ("agent", "sense"):
        if marker in parts:
            k = parts.index(marker)
            if k + 1 < len(parts) and parts[k + 1].isdigit():
                return int(parts[k + 1])
    raise ValueError(f"no agent id in key {key!r}")


def sender_name(agent: int | None) -> str:
    """The `sender` field of messages from agent i ("agent-i") or the world (None)."""
    return "world" if agent is None else f"agent-{int(agent)}"
