"""Robot-agnostic skills: goal in, feedback while running, one result, cancel at any time.

The control layer offers the sequencer a small set of skills (seed 001, IV.C: DriveToPos,
GraspObject, PlaceObject, SpeakText, MonitorHumanActivity), listed once in :data:`SKILLS`: each
:class:`SkillSpec` names the skill's parameters and the resources a goal holds. The sequencer
checks Flexible Programs against it, and a robot implements it (narrowing the allowed values to
its world, :meth:`SkillSpec.robot_params`). A skill is a state machine stepped at the control
rate on simulated (or robot) time; this module fixes what every implementation looks like, so
that the simulated robot in ``sim/`` and a real robot are interchangeable:

- a :class:`SkillGoal` names the skill, carries a goal id and parameters checked against the
  skill's :class:`Param` specs (:func:`check_params`);
- :meth:`Skill.step` returns :class:`SkillFeedback` while running and a :class:`SkillResult`
  once (success, or failure with a reason);
- :meth:`Skill.halt` stops the actuators at once (cancel, pre-emption, shutdown).

:class:`SkillServer` runs the goals: one active goal per skill; a new goal for a skill, or for a
skill that shares a resource (``base``, ``arm``, ``voice`` ...), aborts the running one. Every
change is reported as a :class:`SkillStatus` whose ``state`` (:class:`SkillState`, the one list
of goal states; :data:`OUTCOMES` its ends) walks ``accepted -> running -> succeeded | failed |
aborted`` (DESIGN.md, key ``{ns}/control/skill/{name}/status``). The server has no clock and no
I/O: time comes in as ``now_ns``.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field, replace
from enum import Enum
from types import MappingProxyType
from typing import Any, Iterable, Mapping, Protocol

from layers.suggest import suggest

log = logging.getLogger(__name__)


class SkillState(str, Enum):
    """Life cycle of one goal."""

    ACCEPTED = "accepted"
    RUNNING = "running"
    SUCCEEDED = "succeeded"
    FAILED = "failed"
    ABORTED = "aborted"

    @property
    def terminal(self) -> bool:
        return self in (SkillState.SUCCEEDED, SkillState.FAILED, SkillState.ABORTED)


OUTCOMES: tuple[str, ...] = tuple(s.value for s in SkillState if s.terminal)
"""How a goal (and an executed action) can end: succeeded, failed, aborted."""


class SkillError(ValueError):
    """A goal is malformed; the message names the skill, the parameter and what was expected."""


@dataclass(frozen=True)
class Param:
    """One parameter of a skill: its type, a default (``None`` = required) and allowed values."""

    name: str
    kind: type
    default: Any = None
    choices: tuple[Any, ...] = ()
    doc: str = ""


@dataclass(frozen=True)
class SkillSpec:
    """A skill as the control layer offers it, whatever the robot: its parameters (``default``
    ``None``: a goal must give it) and the resources a goal holds while it runs."""

    name: str
    params: tuple[Param, ...]
    resources: frozenset[str]
    doc: str = ""

    @property
    def required(self) -> tuple[str, ...]:
        return tuple(p.name for p in self.params if p.default is None)

    @property
    def optional(self) -> tuple[str, ...]:
        return tuple(p.name for p in self.params if p.default is not None)

    def robot_params(self, choices: Mapping[str, tuple[Any, ...]] = MappingProxyType({}),
                     defaults: Mapping[str, Any] = MappingProxyType({})) -> tuple[Param, ...]:
        """The parameters as one robot takes them: ``choices`` narrows a parameter to the values
        of its world (the nodes of its map ...), ``defaults`` fills in what the robot can assume."""
        names = [p.name for p in self.params]
        for key in (*choices, *defaults):
            if key not in names:
                raise SkillError(f"skill {self.name}: no parameter '{key}'{suggest(key, names)}")
        return tuple(replace(p, choices=tuple(choices.get(p.name, p.choices)),
                             default=defaults.get(p.name, p.default)) for p in self.params)


SKILLS: Mapping[str, SkillSpec] = MappingProxyType({s.name: s for s in (
    SkillSpec("DriveToPos", (Param("target", str, doc="node of the navigation graph"),
                             Param("timeout_s", float, 60.0), Param("tolerance_m", float, 0.12),
                             Param("stuck_s", float, 3.0, doc="no progress this long: stuck")),
              frozenset({"base"}), "drive along the navigation graph to a node"),
    SkillSpec("GraspObject", (Param("object", str), Param("timeout_s", float, 30.0)),
              frozenset({"arm", "base"}), "grasp an object within reach and lift it"),
    SkillSpec("PlaceObject", (Param("location", str), Param("timeout_s", float, 30.0)),
              frozenset({"arm", "base"}), "put the held object down on a surface"),
    SkillSpec("SpeakText", (Param("utterance", str, doc="the dialogue act the person hears"),
                            Param("text", str, "", doc="the words, for people and logs"),
                            Param("duration_s", float, 1.5)),
              frozenset({"voice"}), "say one robot utterance"),
    SkillSpec("MonitorHumanActivity", (Param("duration_s", float),),
              frozenset({"camera"}), "watch the person's activity for a while"),
)})
"""The control layer's skills (seed 001, IV.C), the one list the sequencer and the robots share."""


@dataclass(frozen=True)
class SkillGoal:
    """A request to run ``skill`` with ``params``, identified by ``goal_id``."""

    skill: str
    goal_id: str
    params: Mapping[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class SkillFeedback:
    """Progress of a running goal: ``progress`` in [0, 1], a phase name, numeric values."""

    progress: float = 0.0
    phase: str = ""
    values: Mapping[str, float] = field(default_factory=dict)


@dataclass(frozen=True)
class SkillResult:
    """The end of a goal: success, or failure with a reason a person can read."""

    succeeded: bool
    reason: str = ""
    values: Mapping[str, float] = field(default_factory=dict)


@dataclass(frozen=True)
class SkillStatus:
    """One state change (or feedback) of one goal, stamped with the time it happened."""

    skill: str
    goal_id: str
    state: SkillState
    stamp_ns: int
    reason: str = ""
    progress: float = 0.0
    phase: str = ""
    values: Mapping[str, float] = field(default_factory=dict)


class Skill(Protocol):
    """What a robot (simulated or real) implements for each skill."""

    name: str
    params: tuple[Param, ...]
    resources: frozenset[str]

    def start(self, params: Mapping[str, Any], now_ns: int) -> None:
        """Begin a goal whose parameters :func:`check_params` has already checked; raise
        ``ValueError`` (with the reason) when it cannot start."""

    def step(self, now_ns: int) -> SkillFeedback | SkillResult:
        """Advance by one control tick; return a result exactly once, when the goal ends."""

    def halt(self) -> None:
        """Stop at once and leave the robot safe (motors stopped, nothing dropped on purpose)."""


def check_params(skill: str, specs: Iterable[Param], params: Mapping[str, Any]) -> dict[str, Any]:
    """Return ``params`` with defaults filled in, or raise :class:`SkillError` naming the problem."""
    by_name = {p.name: p for p in specs}
    for key in params:
        if key not in by_name:
            raise SkillError(f"skill {skill}: unknown parameter '{key}'{suggest(key, by_name)}; "
                             f"expected one of {sorted(by_name)}")
    out: dict[str, Any] = {}
    for name, spec in by_name.items():
        if name not in params:
            if spec.default is None:
                raise SkillError(f"skill {skill}: parameter '{name}' is required ({spec.kind.__name__})")
            out[name] = spec.default
            continue
        value = params[name]
        if spec.kind is float and isinstance(value, int) and not isinstance(value, bool):
            value = float(value)
        if not isinstance(value, spec.kind) or (spec.kind is not bool and isinstance(value, bool)):
            raise SkillError(f"skill {skill}: parameter '{name}' = {value!r} is "
                             f"{type(value).__name__}, expected {spec.kind.__name__}")
        if spec.choices and value not in spec.choices:
            hint = suggest(str(value), [str(c) for c in spec.choices])
            raise SkillError(f"skill {skill}: parameter '{name}' = {value!r} is not one of "
                             f"{list(spec.choices)}{hint}")
        out[name] = value
    return out


@dataclass
class _Active:
    goal: SkillGoal


class SkillServer:
    """Runs goals on a set of skills; every call returns the statuses it caused, in order."""

    def __init__(self, skills: Iterable[Skill]) -> None:
        self.skills: dict[str, Skill] = {}
        for s in skills:
            if s.name in self.skills:
                raise SkillError(f"skill {s.name}: registered twice")
            self.skills[s.name] = s
        self._active: dict[str, _Active] = {}

    @property
    def active(self) -> dict[str, str]:
        """Skill name -> goal id of every goal not yet ended."""
        return {k: a.goal.goal_id for k, a in self._active.items()}

    def submit(self, goal: SkillGoal, now_ns: int) -> list[SkillStatus]:
        """Accept a goal (pre-empting conflicting ones) or fail it at once with the reason."""
        skill = self.skills.get(goal.skill)
        if skill is None:
            reason = f"unknown skill '{goal.skill}'{suggest(goal.skill, self.skills)}"
            return [SkillStatus(goal.skill, goal.goal_id, SkillState.FAILED, now_ns, reason)]
        try:
            params = check_params(skill.name, skill.params, goal.params)
        except SkillError as exc:
            return [SkillStatus(goal.skill, goal.goal_id, SkillState.FAILED, now_ns, str(exc))]
        out: list[SkillStatus] = []
        for name in list(self._active):
            other = self.skills[name]
            if name == skill.name or other.resources & skill.resources:
                out += self._end(name, now_ns, f"pre-empted by {goal.skill} goal {goal.goal_id}")
        try:
            skill.start(params, now_ns)
        except ValueError as exc:          # the robot cannot start it (no path to that node ...)
            out.append(SkillStatus(skill.name, goal.goal_id, SkillState.FAILED, now_ns, str(exc)))
            return out
        self._active[skill.name] = _Active(SkillGoal(goal.skill, goal.goal_id, params))
        out.append(SkillStatus(skill.name, goal.goal_id, SkillState.ACCEPTED, now_ns))
        log.debug("accepted %s goal %s %s", skill.name, goal.goal_id, params)
        return out

    def cancel(self, skill: str, goal_id: str | None, now_ns: int,
               reason: str = "cancelled") -> list[SkillStatus]:
        """Halt ``skill`` if it runs ``goal_id`` (any goal when ``None``); nothing otherwise."""
        active = self._active.get(skill)
        if active is None or (goal_id is not None and active.goal.goal_id != goal_id):
            return []
        return self._end(skill, now_ns, reason)

    def halt_all(self, now_ns: int, reason: str = "shutdown") -> list[SkillStatus]:
        out: list[SkillStatus] = []
        for name in list(self._active):
            out += self._end(name, now_ns, reason)
        return out

    def step(self, now_ns: int) -> list[SkillStatus]:
        """Step every active goal once: a running status with feedback, or its end."""
        out: list[SkillStatus] = []
        for name in list(self._active):
            active = self._active[name]
            r = self.skills[name].step(now_ns)
            gid = active.goal.goal_id
            if isinstance(r, SkillResult):
                del self._active[name]
                state = SkillState.SUCCEEDED if r.succeeded else SkillState.FAILED
                out.append(SkillStatus(name, gid, state, now_ns, r.reason,
                                       1.0 if r.succeeded else 0.0, "", dict(r.values)))
                log.debug("%s goal %s %s %s", name, gid, state.value, r.reason)
            else:
                out.append(SkillStatus(name, gid, SkillState.RUNNING, now_ns, "",
                                       float(r.progress), r.phase, dict(r.values)))
        return out

    def _end(self, name: str, now_ns: int, reason: str) -> list[SkillStatus]:
        active = self._active.pop(name)
        self.skills[name].halt()
        log.debug("%s goal %s aborted: %s", name, active.goal.goal_id, reason)
        return [SkillStatus(name, active.goal.goal_id, SkillState.ABORTED, now_ns, reason)]
