"""Scripted skill outcomes and status tables for the sequencer tests (a helper module, not a
conftest: a second ``conftest`` module would shadow tests/conftest.py for ``from conftest import``).

Status letters in the tables: I idle, R running, S succeeded, F failed, H halted.
"""

from __future__ import annotations

from layers.sequencer.execution import Execution
from layers.sequencer.tick import Context, SkillEvent, StartGoal, State

LETTER = {State.IDLE: "I", State.RUNNING: "R", State.SUCCEEDED: "S", State.FAILED: "F", State.HALTED: "H"}


class Driver:
    """Ticks an execution; an outcome ``(path suffix, status[, reason])`` answers the goal of the
    running node whose path ends so (or, if none runs, of the one node that started it)."""

    def __init__(self, ex: Execution) -> None:
        self.ex = ex
        self.goals: dict[str, str] = {}  # node path -> latest goal id
        self.started: list[StartGoal] = []
        self.cancelled: list[str] = []
        self.ticks = []

    def goal(self, suffix: str) -> str:
        running = {p for p, s in self.ex.states().items() if s is State.RUNNING}
        hits = [p for p in self.goals if p.endswith(suffix) and p in running]
        hits = hits or [p for p in self.goals if p.endswith(suffix)]
        if len(hits) != 1:
            raise KeyError(f"{suffix}: {hits or list(self.goals)}")
        return self.goals[hits[0]]

    def tick(self, now_ns: int, *outcomes: tuple[str, str] | tuple[str, str, str], belief=None, features=None):
        events = tuple(SkillEvent(self.goal(o[0]), o[1], o[2] if len(o) > 2 else "") for o in outcomes)
        t = self.ex.tick(now_ns, Context(belief or {}, features or {}, events))
        self._record(t)
        return t

    def halt(self, now_ns: int, reason: str):
        t = self.ex.halt(now_ns, reason)
        self._record(t)
        return t

    def _record(self, t) -> None:
        self.ticks.append(t)
        for c in t.commands:
            if isinstance(c, StartGoal):
                self.goals[c.path] = c.goal_id
                self.started.append(c)
            else:
                self.cancelled.append(c.goal_id)

    def row(self) -> dict[str, str]:
        """Node (path without the root program's name) -> status letter."""
        return {p.split("/", 1)[1]: LETTER[s] for p, s in self.ex.states().items()}

