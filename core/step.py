"""One agent's step as a pure transition: `step(params, state, percept) -> (state, out)`.

The agent process (`agents/node.py`) and the in-process reference (`core/reference.py`)
both call these functions and nothing else to change an agent's state, so the two compute
bit-identical commands; what differs between them is only how messages travel.

- `step`: one sensing in, one command out (eq. 6-8, or eq. 12 while Ω_i = 1), with the
  agent's (σ, θ) proposal (Sec. 3.2) and whether Ω_i changed (Algorithm 2).
- `joined` / `agree`: an Algorithm 1 instance began / ended with an agreed (σ, θ).
- `follow`: a neighbour started or stopped evading (Algorithm 2: A_ij ← 0 while it does).
- `learn_offset`: a neighbour told its offset δ_j (at start, or after a restart).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import NamedTuple

import numpy as np

from formation_swarm.core.agreement import (
    AUTO_ROTATION,
    NO_PASSAGE,
    margin_of,
    passage_proposal,
    passed_any,
    should_start,
    within,
)
from formation_swarm.core.controller import (  # noqa: F401
    AgentModel,
    AgentParams,
    LawFailure,
    Percept,
    Terms,
    build_model,
    command,
    velocity_estimate,
)

NEVER_AGREED = -(10**9)
NO_MARGIN = (0.0, 0.0)  # the step of the last Algorithm 1 instance before any


@dataclass(frozen=True)
class AgentState:
    """Everything an agent carries from one step to the next."""

    model: AgentModel  # its law now (derived from the fields below and the params)
    offsets: dict[int, np.ndarray]  # δ_j as each neighbour told it
    unknown: frozenset = frozenset()  # neighbours whose offset it does not know: A_ij = 0
    agreed: tuple[float, float] = (1.0, 0.0)  # (σ, θ), Algorithm 1
    muted: frozenset = frozenset()  # neighbours it does not follow while they evade
    v_est: np.ndarray = field(kw_only=True)  # (m,) its smoothed velocity, eq. (11)'s ray (zero at first)
    hold: np.ndarray | None = None  # u^o_i and the course held while Ω_i = 1
    evading: bool = False  # Ω_i
    memory: dict = field(default_factory=dict)  # the passages it has seen
    last_instance: int = NEVER_AGREED  # the step of the last Algorithm 1 instance
    last_step: int = -1  # the last step it answered


class StepOut(NamedTuple):
    terms: Terms  # the command `terms.v` and the terms of the law that made it
    proposal: tuple[float, float]  # (σ_i, θ_i) it would propose now
    margin: tuple[float, float]  # how far another agent's proposal may differ by noise (`agreement.Rule.margin`)
    start_agreement: bool  # it needs another (σ, θ): start Algorithm 1
    evasion: bool | None  # Ω_i's new value when it changed this step, else None


def initial_state(params: AgentParams, offsets: dict[int, np.ndarray], unknown=frozenset()) -> AgentState:
    """The state before the first step. A neighbour in `unknown` (its offset could not be
    fetched) counts as not sensed until `learn_offset`; its entry in `offsets` is ignored."""
    offsets = {j: (offsets[j] if j in offsets else params.offset) for j in params.neighbours}
    return AgentState(model=build_model(params, offsets), offsets=offsets, unknown=frozenset(unknown),
                      v_est=np.zeros(params.dim))


def _rebuilt(params: AgentParams, s: AgentState, **changes) -> AgentState:
    s = replace(s, **changes)
    return replace(s, model=build_model(params, s.offsets, *s.agreed, s.muted))


def step(params: AgentParams, s: AgentState, x: Percept) -> tuple[AgentState, StepOut]:
    """One step: the command for percept `x` (a `Percept`, or a `bus.wire.Sensing`, which has
    its fields), the proposal and the Algorithm 2 flag. LawFailure when its law fails."""
    ids, rel = tuple(x.neighbours), x.rel_neighbours
    if s.unknown:
        keep = [r for r, j in enumerate(ids) if j not in s.unknown]
        ids, rel = tuple(ids[r] for r in keep), rel[keep]
    x = Percept(x.step, x.t, ids, rel, x.rel_proximity, x.rel_obstacles, x.rel_circles, x.circle_radii,
                x.circle_velocities, x.passages)
    terms = command(s.model, x, s.v_est, s.hold)
    rule = params.rule
    if len(x.passages) or s.memory:
        offsets = None  # those it knows, for an extent across a passage's axis
        if rule.extent != "circle" or (x.passages[:, 7] == AUTO_ROTATION).any():
            offsets = np.vstack([params.offset[None, :], s.model.delta_N])
        proposal, memory = passage_proposal(x.passages, s.model.diameter, params.d, s.memory, rule, offsets)
        margin = margin_of(memory, proposal) if rule.noise else NO_MARGIN
    else:  # what passage_proposal gives for no passage, seen now or before
        proposal, memory, margin = NO_PASSAGE, s.memory, NO_MARGIN
    if margin != NO_MARGIN and within(proposal, s.agreed, margin):
        proposal = s.agreed  # the pair held still meets its need, by noise alone: it proposes that
    # A proposal equal to the agreed pair ranks neither above nor below it: no agreement.
    start = proposal != s.agreed and should_start(proposal, s.agreed, x.step - s.last_instance, params.retry_steps,
                                                  passed_any(memory), margin)
    evasion = terms.omega if terms.omega != s.evading else None
    new = _updated(s, v_est=velocity_estimate(s.v_est, terms.v, params.dt), hold=terms.hold, memory=memory,
                   evading=terms.omega, last_step=x.step)
    return new, StepOut(terms, proposal, margin, start, evasion)


def _updated(s: AgentState, **changes) -> AgentState:
    """`replace(s, **changes)` for the fields `step` sets, none of which `__init__` derives:
    a copy of the fields, not a call of the frozen dataclass's `__init__` (a few µs a step)."""
    new = object.__new__(AgentState)
    new.__dict__.update(s.__dict__)
    new.__dict__.update(changes)
    return new


def joined(s: AgentState, instance: int) -> AgentState:
    """It takes part in the Algorithm 1 instance started at step `instance`."""
    return replace(s, last_instance=instance)


def agree(params: AgentParams, s: AgentState, value: tuple[float, float]) -> AgentState:
    """An instance ended with `value` = (σ, θ): the offsets scale and turn by eq. (9)-(10)."""
    return s if value == s.agreed else _rebuilt(params, s, agreed=value)


def follow(params: AgentParams, s: AgentState, j: int, evading: bool) -> AgentState:
    """Neighbour j started (`evading`) or stopped evading: A_ij = 0 while it does."""
    muted = s.muted | {j} if evading else s.muted - {j}
    return s if muted == s.muted else _rebuilt(params, s, muted=frozenset(muted))


def learn_offset(params: AgentParams, s: AgentState, j: int, offset: np.ndarray) -> AgentState:
    """Neighbour j told its offset δ_j; a neighbour whose offset was unknown is sensed again."""
    if j not in s.unknown and np.array_equal(s.offsets[j], offset):
        return s
    return _rebuilt(params, s, offsets={**s.offsets, j: np.asarray(offset, float)}, unknown=s.unknown - {j})
