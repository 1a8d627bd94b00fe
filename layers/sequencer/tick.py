"""What a tick of a Flexible Program sees and what it produces (seed 001, section IV.C).

An :class:`~layers.sequencer.execution.Execution` is ticked with the simulated time and a
:class:`Context`: the latest belief and feature state, and the skill servers' events since the
last tick. Each tick returns a :class:`Tick`: the commands for the skill servers
(:class:`StartGoal`, :class:`CancelGoal`) and every node's :class:`State` change. Plain frozen
records: nothing here reads a clock or does I/O.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Mapping, Union

from layers.control.skills import SkillState

Param = Union[str, int, float, bool, tuple]
"""A program argument or skill parameter value, as the kb gives it."""


class State(str, enum.Enum):
    """State of a node (and of an execution)."""

    IDLE = "idle"
    RUNNING = "running"
    SUCCEEDED = "succeeded"
    FAILED = "failed"
    HALTED = "halted"


DONE = (State.SUCCEEDED, State.FAILED, State.HALTED)
_STATUSES = tuple(s.value for s in SkillState)


@dataclass(frozen=True)
class SkillEvent:
    """A skill server's report on a goal; ``status`` is a :class:`~layers.control.skills.SkillState` value."""

    goal_id: str
    status: str
    reason: str = ""

    def __post_init__(self) -> None:
        if self.status not in _STATUSES:
            raise ValueError(f"skill event for '{self.goal_id}': status '{self.status}', expected one of {_STATUSES}")

    @property
    def terminal(self) -> bool:
        """The goal has ended (succeeded, failed or aborted)."""
        return SkillState(self.status).terminal


@dataclass(frozen=True)
class Context:
    """What a tick sees: the latest belief and feature state, and skill events since the last tick."""

    belief: Mapping[str, float] = field(default_factory=lambda: MappingProxyType({}))
    features: Mapping[str, Mapping[str, float]] = field(default_factory=lambda: MappingProxyType({}))
    events: tuple[SkillEvent, ...] = ()


@dataclass(frozen=True)
class StartGoal:
    goal_id: str
    skill: str
    params: Mapping[str, Param]
    path: str


@dataclass(frozen=True)
class CancelGoal:
    goal_id: str
    skill: str
    reason: str
    path: str


Command = Union[StartGoal, CancelGoal]


@dataclass(frozen=True)
class Change:
    """Node ``path`` went from ``old`` to ``new``."""

    path: str
    old: State
    new: State
    reason: str = ""


@dataclass(frozen=True)
class Tick:
    """What one tick (or halt) produced, and the execution's state after it."""

    stamp_ns: int
    commands: tuple[Command, ...]
    changes: tuple[Change, ...]
    state: State
    reason: str
