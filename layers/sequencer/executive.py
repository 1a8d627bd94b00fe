"""The executive: when to ask the reasoner, which program to run, what to do when it fails.

Seed 001, section IV.C: each time the Flexible Program of the previous decision has finished,
the executive asks the reasoner for a decision on the latest belief, expands the chosen
action's program (``Execution(programs, action.program, action.params)``) and ticks it with
every clock message, while the filter keeps updating the belief and the feature state that
the program's conditions read. Pure: time, beliefs, features and skill events come in as
arguments; the reasoner's answer is given back by the caller (the node does the query).

One clock message, in the node::

    step = ex.tick(now_ns)            # skill events, belief and features given before
    if step.ask is not None:          # the previous program has finished: decide
        answer = query(step.ask)      # a Choice, or None with the problem (timeout, error)
        step2 = ex.decided(now_ns, answer, problem)

Staleness: a belief is stale at ``now_ns`` if ``now_ns - belief.stamp_ns > stale_ns`` (simulated
time). The executive never starts a skill on a stale belief:

- it does not ask on a stale belief (or none): it runs the safe action and asks again after;
- a decision whose belief stamp is stale when it comes back is not run (the safe action is);
- a decided program whose belief goes stale while it runs is halted (its skills cancelled,
  outcome ``aborted``) before it could start another skill, and the safe action runs.

A decided program is halted likewise, and the safe action run, when :meth:`Executive.interrupt`
says it cannot go on (the node does when the skill server's process goes away, and its goals with it).

The reasoner not answering (transport timeout), answering with an error or with an action the
scenario does not have: the safe action runs, then the executive asks again. The safe action
(the kb's, else ``idle``) must not depend on the belief: it is run without one.

Under the ``fsm`` controller there is no reasoner: the ``fsm`` program runs for ever (its states
are tail expansions), ticked only while the feature state is fresh (the same bound); should it
fail, the safe action runs (if the scenario has it), then the machine starts again. What it does is reported in the kb's terms: each
expansion of an action's program with that action's arguments (``drive`` with ``target =
"counter"`` is ``goto_counter``), wherever it sits in the machine, is a finished action when its
program ends (:func:`expansion_at` binds the arguments as the execution does), so that the
filter's HMMs see the robot's acts as under the other controllers.

Outcomes: a program that succeeded, failed or was halted is ``succeeded``, ``failed`` or
``aborted``. Every node state change is reported as a :class:`Status`.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Mapping

from layers.control.skills import SkillState
from layers.sequencer.execution import Execution
from layers.sequencer.program import Expand, Program, bind, children
from layers.sequencer.tick import Change, Command, Context, Param, SkillEvent, StartGoal, State, Tick

log = logging.getLogger(__name__)

MODES = ("reasoner", "fsm")
OUTCOME = {State.SUCCEEDED: SkillState.SUCCEEDED.value, State.FAILED: SkillState.FAILED.value,
           State.HALTED: SkillState.ABORTED.value}
"""How a program ended, in the skills' words (:data:`layers.control.skills.OUTCOMES`)."""
NODE_STATE = {s: OUTCOME.get(s, s.value) for s in State}
"""A node's state as reported: its own, but a halted node is ``aborted``, as its goals are."""


@dataclass(frozen=True)
class Snapshot:
    """A belief as the filter published it: the state names and their probabilities."""

    stamp_ns: int
    states: tuple[str, ...]
    probs: tuple[float, ...]


@dataclass(frozen=True)
class Choice:
    """The reasoner's answer: the action and the stamp of the belief it decided on."""

    action: str
    belief_stamp_ns: int
    value: float = 0.0


@dataclass(frozen=True)
class Status:
    """A node of the running program changed state (``node_path`` empty: the executive itself)."""

    program: str
    node_path: tuple[str, ...]
    state: str  # idle | running | succeeded | failed | aborted
    action: str
    reason: str = ""


@dataclass(frozen=True)
class Finished:
    """An action's program ran from ``start_ns`` to ``end_ns`` with ``outcome``."""

    action: str
    start_ns: int
    end_ns: int
    outcome: str
    reason: str = ""


@dataclass(frozen=True)
class Step:
    """What a tick or a decision produced; ``ask`` is the belief to decide on, if one is due."""

    stamp_ns: int
    commands: tuple[Command, ...] = ()
    statuses: tuple[Status, ...] = ()
    finished: tuple[Finished, ...] = ()
    ask: Snapshot | None = None


@dataclass(frozen=True)
class Config:
    """``stale_ns``: age (simulated ns) beyond which a belief or feature state is stale;
    ``safe_action``: run when no decision can be trusted; ``max_depth``: program nesting bound."""

    stale_ns: int = 1_000_000_000
    safe_action: str = "idle"
    fsm_program: str = "fsm"
    max_depth: int = 16

    def __post_init__(self) -> None:
        if isinstance(self.stale_ns, bool) or not isinstance(self.stale_ns, int) or self.stale_ns <= 0:
            raise ValueError(f"stale_ns {self.stale_ns!r}: expected a positive integer number of nanoseconds")


@dataclass
class _Running:
    action: str
    execution: Execution
    start_ns: int
    safe: bool
    program: str = ""  # fsm: the state program being run


@dataclass
class Counters:
    """What went wrong so far, by reason (for diagnostics and tests)."""

    decisions: int = 0
    safe_runs: dict[str, int] = field(default_factory=dict)

    def count(self, reason: str) -> None:
        self.safe_runs[reason] = self.safe_runs.get(reason, 0) + 1


class Executive:
    """Runs decided actions' programs (``mode="reasoner"``) or the FSM program (``mode="fsm"``).

    ``actions``: action name -> (program name, arguments), as the kb's actions give them.
    """

    def __init__(self, programs: Mapping[str, Program], actions: Mapping[str, tuple[str, Mapping[str, Param]]],
                 *, mode: str = "reasoner", config: Config = Config()) -> None:
        if mode not in MODES:
            raise ValueError(f"executive mode '{mode}', expected one of {', '.join(MODES)}")
        self.programs = programs
        self.actions = MappingProxyType({a: (p, MappingProxyType(dict(args))) for a, (p, args) in actions.items()})
        self.mode = mode
        self.config = config
        for a, (p, _) in self.actions.items():
            if p not in programs:
                raise ValueError(f"action '{a}' runs program '{p}', which is not loaded")
        if mode == "reasoner" and config.safe_action not in self.actions:
            raise ValueError(f"safe action '{config.safe_action}' is not an action of the scenario "
                             f"(actions: {', '.join(self.actions)})")
        if mode == "fsm" and config.fsm_program not in programs:
            raise ValueError(f"no program '{config.fsm_program}' for the fsm controller")
        self.belief: Snapshot | None = None
        self._belief_map: Mapping[str, float] = MappingProxyType({})
        self.features: Mapping[str, Mapping[str, float]] = MappingProxyType({})
        self.features_stamp_ns: int | None = None
        self.counters = Counters()
        self._events: list[SkillEvent] = []
        self._running: _Running | None = None
        self._asked: Snapshot | None = None
        self._instances = 0
        self._action_of = {(p, _key(args)): a for a, (p, args) in self.actions.items()}
        self._fsm_args: dict[str, Mapping[str, Param]] = {}  # fsm: each state program's arguments
        self._fsm_starts: dict[str, int] = {}  # fsm: node path -> start of the action it runs
        self._interrupted = ""                 # why the running program must stop at the next tick

    # inputs ------------------------------------------------------------------------------------
    def on_belief(self, belief: Snapshot) -> None:
        """The filter's latest belief (a belief older than the one held is ignored)."""
        if self.belief is None or belief.stamp_ns >= self.belief.stamp_ns:
            self.belief = belief
            self._belief_map = MappingProxyType(dict(zip(belief.states, belief.probs)))

    def on_features(self, stamp_ns: int, features: Mapping[str, Mapping[str, float]]) -> None:
        """The filter's latest feature state (feature -> category -> probability)."""
        if self.features_stamp_ns is None or stamp_ns >= self.features_stamp_ns:
            self.features_stamp_ns = stamp_ns
            self.features = MappingProxyType({f: MappingProxyType(dict(d)) for f, d in features.items()})

    def on_skill(self, goal_id: str, status: str, reason: str = "") -> None:
        """A skill server's report; read at the next tick."""
        self._events.append(SkillEvent(goal_id, status, reason))

    def interrupt(self, why: str) -> None:
        """The decided program cannot go on (its skill server went away with its goals): at the
        next tick it is halted as on a stale belief, the safe action runs, then the executive asks again."""
        self._interrupted = why

    # state -------------------------------------------------------------------------------------
    @property
    def action(self) -> str | None:
        """The action whose program runs now, if any."""
        return self._running.action if self._running else None

    @property
    def execution(self) -> Execution | None:
        return self._running.execution if self._running else None

    def current_status(self) -> Status:
        """The executive's own state (``node_path`` empty): the program it runs, or idle."""
        r = self._running
        if r is None:
            return Status("", (), "idle", "")
        return Status(r.program or r.execution.program, (), "running", r.action)

    def stale(self, now_ns: int) -> str:
        """Why the belief (fsm: the feature state) cannot be used at ``now_ns``; '' if it can."""
        if self.mode == "fsm":
            stamp, what = self.features_stamp_ns, "feature state"
        else:
            stamp, what = (self.belief.stamp_ns if self.belief else None), "belief"
        if stamp is None:
            return f"no {what} yet"
        age = now_ns - stamp
        if age > self.config.stale_ns:
            return (f"{what} is stale: stamped {stamp} ns, {age / 1e9:g} s old at {now_ns} ns "
                    f"(bound {self.config.stale_ns / 1e9:g} s)")
        return ""

    # the clock ---------------------------------------------------------------------------------
    def tick(self, now_ns: int) -> Step:
        """Advance to ``now_ns``: tick the running program; if none runs (or it just finished),
        ask for a decision (``Step.ask``) or run the safe action."""
        out = _Out(now_ns)
        if self.mode == "fsm":
            self._tick_fsm(now_ns, out)
            return out.step()
        r = self._running
        interrupted, self._interrupted = self._interrupted, ""
        if r is not None and not r.safe:
            why = self.stale(now_ns) or interrupted
            if why:
                self._finish(r.execution.halt(now_ns, why), out)
                self._start_safe(now_ns, why, out)
                return out.step()
        if self._running is not None:
            self._finish(self._tick_running(now_ns), out)
        if self._running is None:
            why = self.stale(now_ns)
            if why:
                self._start_safe(now_ns, why, out)
            else:
                self._asked = self.belief
                out.ask = self.belief
        return out.step()

    def decided(self, now_ns: int, choice: Choice | None, problem: str = "") -> Step:
        """Run the reasoner's ``choice`` for the belief of the last ``Step.ask`` (None with a
        ``problem``: the query failed); starts and ticks the program once."""
        out = _Out(now_ns)
        asked, self._asked = self._asked, None
        if self.mode == "fsm" or self._running is not None or asked is None:
            raise RuntimeError("decided() without a pending ask (call it once after a tick() that asked)")
        if choice is None:
            why = f"no decision: {problem or 'the reasoner did not answer'}"
        elif choice.action not in self.actions:
            why = f"unknown action: the reasoner chose '{choice.action}', which the scenario does not have"
        elif choice.belief_stamp_ns != asked.stamp_ns:
            why = (f"wrong belief: the decision is for the belief stamped {choice.belief_stamp_ns} ns, "
                   f"not {asked.stamp_ns} ns as asked")
        else:
            age = now_ns - choice.belief_stamp_ns
            why = "" if age <= self.config.stale_ns else (
                f"late decision: it came back on a stale belief ({age / 1e9:g} s old, "
                f"bound {self.config.stale_ns / 1e9:g} s)")
        if why or choice is None:
            self._start_safe(now_ns, why, out)
            return out.step()
        self.counters.decisions += 1
        self._start(now_ns, choice.action, False, out)
        self._finish(self._tick_running(now_ns), out)
        return out.step()

    # internals ---------------------------------------------------------------------------------
    def _context(self) -> Context:
        events, self._events = tuple(self._events), []
        return Context(self._belief_map, self.features, events)

    def _start(self, now_ns: int, action: str, safe: bool, out: "_Out") -> None:
        args: Mapping[str, Param]
        if self.mode == "fsm" and not safe:
            program, args = self.config.fsm_program, {}
        else:
            program, args = self.actions[action]
        self._instances += 1
        ex = Execution(self.programs, program, args, instance=self._instances, max_depth=self.config.max_depth)
        self._running = _Running(action, ex, now_ns, safe, ex.program)
        out.status(Status(program, (), "running", action))
        log.debug("%d ns: %s runs program %s", now_ns, action, program)

    def _start_safe(self, now_ns: int, why: str, out: "_Out") -> None:
        """Run the safe action because of ``why`` ("short reason: details"; counted by the reason)."""
        self.counters.count(why.split(":")[0])
        log.info("%d ns: running the safe action '%s': %s", now_ns, self.config.safe_action, why)
        self._start(now_ns, self.config.safe_action, True, out)
        out.statuses[-1] = Status(out.statuses[-1].program, (), "running", self.config.safe_action, why)
        self._finish(self._tick_running(now_ns), out)

    @property
    def _current(self) -> "_Running":
        """The running action (the callers run only while there is one)."""
        if self._running is None:
            raise RuntimeError("no action is running")
        return self._running

    def _tick_running(self, now_ns: int) -> Tick:
        return self._current.execution.tick(now_ns, self._context())

    def _finish(self, tick: Tick, out: "_Out") -> None:
        """Report ``tick`` of the running execution; end the action if its execution is done."""
        r = self._current
        out.commands.extend(tick.commands)
        for c in tick.changes:
            out.status(_status(r.action, c))
        if tick.state in OUTCOME:
            out.finished.append(Finished(r.action, r.start_ns, tick.stamp_ns, OUTCOME[tick.state], tick.reason))
            self._running = None

    def _tick_fsm(self, now_ns: int, out: "_Out") -> None:
        if self.stale(now_ns):
            return  # hold: no tick, so no new goal, until the feature state is fresh again
        if self._running is not None and self._running.safe:
            self._finish(self._tick_running(now_ns), out)
            if self._running is not None:
                return
        if self._running is None:
            self._start(now_ns, self.config.fsm_program, False, out)
            self._fsm_args = {self.config.fsm_program: MappingProxyType({})}
            self._fsm_starts = {}
        r = self._current
        tick = self._tick_running(now_ns)
        out.commands.extend(tick.commands)
        top_args = self._fsm_args.get(r.program, MappingProxyType({}))
        for c in tick.changes:
            out.status(_status(None, c))
            top = c.path.split("/", 1)[0]
            args = top_args if top == r.program else self._fsm_args.get(top, MappingProxyType({}))
            found = expansion_at(self.programs, c.path, args)
            if found is None:
                continue
            node, program, bound = found
            if node == "tail" and c.new is State.RUNNING:
                self._fsm_args[program] = bound  # the next state's arguments
            elif node == "root":
                action = self._action_of.get((program, _key(bound)))
                if action is None:
                    continue
                if c.new is State.RUNNING:
                    self._fsm_starts[c.path] = now_ns
                elif c.new in OUTCOME:
                    start = self._fsm_starts.pop(c.path, now_ns)
                    out.finished.append(Finished(action, start, now_ns, OUTCOME[c.new], c.reason))
        r.program = r.execution.program
        if tick.state in OUTCOME:
            self._running = None
            if tick.state is not State.SUCCEEDED and self.config.safe_action in self.actions:
                self._start_safe(now_ns, f"fsm ended: {tick.reason}", out)  # then start it again


def _key(args: Mapping[str, Param]) -> tuple:
    return tuple(sorted(args.items()))


def expansion_at(programs: Mapping[str, Program], path: str, top_args: Mapping[str, Param]):
    """What the node at ``path`` is, if it is the root of an expanded program or a tail expansion:
    ``("root", program, args)`` or ``("tail", program, args)`` with the arguments bound as the
    execution binds them (``top_args``: those of the path's first program); None otherwise (or
    when the path leaves the definitions, e.g. below a nested tail expansion)."""
    seg = path.split("/")
    prog = programs.get(seg[0])
    if prog is None or len(seg) < 2 or seg[1] != prog.root.name:
        return None
    node, args, i, last = prog.root, top_args, 1, None
    while i + 1 < len(seg):
        nxt = seg[i + 1]
        if isinstance(node, Expand):
            target = programs.get(node.program)
            if nxt != node.program or target is None or i + 2 >= len(seg) or seg[i + 2] != target.root.name:
                return None
            args = MappingProxyType({k: bind(v, args) for k, v in node.args.items()})
            node, i, last = target.root, i + 2, target.name
            continue
        child = next((k for k in children(node) if k.name == nxt), None)
        if child is None:
            return None
        node = child
        i += 1
    if isinstance(node, Expand) and node.tail:
        return "tail", node.program, MappingProxyType({k: bind(v, args) for k, v in node.args.items()})
    if last is not None and seg[-1] == node.name and i == len(seg) - 1 and node is programs[last].root:
        return "root", last, args
    return None


def _status(action: str | None, c: Change) -> Status:
    """The status of change ``c``; its program is the first segment of the node's path (under the
    fsm controller, a tail expansion reports the old state's nodes and the new one's in one tick),
    and so is the action when ``action`` is None (fsm: the machine's state)."""
    path = tuple(c.path.split("/"))
    return Status(path[0], path, NODE_STATE[c.new], path[0] if action is None else action, c.reason)


class _Out:
    """Accumulates a :class:`Step`."""

    def __init__(self, now_ns: int) -> None:
        self.now_ns = now_ns
        self.commands: list[Command] = []
        self.statuses: list[Status] = []
        self.finished: list[Finished] = []
        self.ask: Snapshot | None = None

    def status(self, s: Status) -> None:
        self.statuses.append(s)

    def step(self) -> Step:
        return Step(self.now_ns, tuple(self.commands), tuple(self.statuses), tuple(self.finished), self.ask)


def goals(step: Step) -> tuple[StartGoal, ...]:
    """The goals a step starts."""
    return tuple(c for c in step.commands if isinstance(c, StartGoal))
