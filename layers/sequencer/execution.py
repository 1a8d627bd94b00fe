"""The Flexible Programs engine: one run of a program, ticked on simulated time (seed 001, IV.C).

:class:`Execution` walks the tree of :mod:`layers.sequencer.program`'s node kinds depth-first,
left to right; each :meth:`Execution.tick` takes the time and a
:class:`~layers.sequencer.tick.Context` and returns a :class:`~layers.sequencer.tick.Tick`.
Nothing here reads a clock or does I/O.

Goal ids are deterministic: ``"{instance}:{path}#{n}"``, ``n`` counting the starts of that path
in this execution (a retried skill gets a new id).
"""

from __future__ import annotations

import logging
from types import MappingProxyType
from typing import Mapping

from layers.suggest import suggest
from layers.sequencer.condition import EvalError, evaluate
from layers.sequencer.program import (
    Check, Expand, Node, Parallel, Program, Retry, Select, Sequence, Skill, Timeout, Wait, bind, children,
)
from layers.sequencer.tick import (
    DONE, CancelGoal, Change, Command, Context, Param, SkillEvent, StartGoal, State, Tick,
)

log = logging.getLogger(__name__)


class _Run:
    """Runtime state of one node of an execution."""

    __slots__ = ("spec", "path", "program", "args", "depth", "frame", "state", "reason",
                 "kids", "index", "deadline_ns", "goal_id", "attempt")

    def __init__(self, spec: Node, path: str, program: str, args: Mapping[str, Param],
                 depth: int, frame: "_Run | None") -> None:
        self.spec, self.path, self.program, self.args = spec, path, program, args
        self.depth, self.frame = depth, frame
        self.state, self.reason = State.IDLE, ""
        self.kids = [_Run(c, f"{path}/{c.name}", program, args, depth, frame) for c in children(spec)]
        self.index = 0
        self.deadline_ns = 0
        self.goal_id = ""
        self.attempt = 0

    def walk(self):
        yield self
        for k in self.kids:
            yield from k.walk()


def _check_args(program: Program, args: Mapping[str, Param]) -> str:
    """'' if ``args`` fit the program's parameters, else what is wrong."""
    missing = [p for p in program.params if p not in args]
    extra = [a for a in args if a not in program.params]
    if missing:
        return f"program '{program.name}' needs argument(s) {', '.join(missing)}"
    if extra:
        return f"program '{program.name}' takes no argument '{extra[0]}' (it takes {list(program.params)})"
    return ""


class Execution:
    """One run of a program: tick it with the simulated time and a context until it is done.

    ``instance`` goes into every goal id, so that the goals of successive executions differ.
    ``max_depth`` bounds nested expansion and the number of tail expansions in one tick.
    """

    def __init__(self, programs: Mapping[str, Program], name: str,
                 args: Mapping[str, Param] | None = None, *, instance: int = 0, max_depth: int = 16) -> None:
        if name not in programs:
            raise ValueError(f"unknown program '{name}'{suggest(name, programs)}")
        args = MappingProxyType(dict(args or {}))
        problem = _check_args(programs[name], args)
        if problem:
            raise ValueError(problem)
        self.programs = programs
        self.instance = instance
        self.max_depth = max_depth
        prog = programs[name]
        self._root = _Run(prog.root, f"{prog.name}/{prog.root.name}", prog.name, args, 0, None)
        self.state, self.reason = State.IDLE, ""
        self._results: dict[str, str] = {}
        self._starts: dict[str, int] = {}
        self._tail: tuple[_Run | None, Program, Mapping[str, Param]] | None = None
        self._now = 0
        self._ctx = Context()
        self._events: dict[str, SkillEvent] = {}
        self._cmds: list[Command] = []
        self._changes: list[Change] = []
        self._tails = 0

    # public ------------------------------------------------------------------------------------
    @property
    def program(self) -> str:
        """Name of the program at the top (changes with tail expansion)."""
        return self._root.program

    def tick(self, now_ns: int, ctx: Context) -> Tick:
        """Advance the execution to ``now_ns`` given ``ctx``; start it on the first tick."""
        self._begin(now_ns, ctx)
        if self.state in (State.IDLE, State.RUNNING):
            while True:
                self._tick(self._root)
                if self._tail is not None and self._tail[0] is None:
                    self._root = self._replace(None)
                    continue
                break
            self.state, self.reason = self._root.state, self._root.reason
        return self._end()

    def halt(self, now_ns: int, reason: str) -> Tick:
        """Halt every running node (cancelling its skill) and end the execution as halted."""
        self._begin(now_ns, Context())
        if self.state in (State.IDLE, State.RUNNING):
            self._stop(self._root, State.HALTED, reason)
            self.state, self.reason = State.HALTED, reason
        return self._end()

    def states(self) -> dict[str, State]:
        """Every instantiated node's path and state, depth-first."""
        return {r.path: r.state for r in self._root.walk()}

    def running_leaves(self) -> tuple[str, ...]:
        """Paths of the running nodes none of whose children run (what the robot is doing)."""
        return tuple(r.path for r in self._root.walk()
                     if r.state is State.RUNNING and not any(k.state is State.RUNNING for k in r.kids))

    def next_deadline_ns(self) -> int | None:
        """Earliest time a running wait or timeout will act, if any (to schedule the next tick)."""
        times = [r.deadline_ns for r in self._root.walk()
                 if r.state is State.RUNNING and isinstance(r.spec, (Wait, Timeout))]
        return min(times) if times else None

    # bookkeeping -------------------------------------------------------------------------------
    def _begin(self, now_ns: int, ctx: Context) -> None:
        self._now, self._ctx = now_ns, ctx
        self._cmds, self._changes, self._tails = [], [], 0
        self._events = {}
        for e in ctx.events:
            prev = self._events.get(e.goal_id)
            if prev is None or not prev.terminal:
                self._events[e.goal_id] = e

    def _end(self) -> Tick:
        return Tick(self._now, tuple(self._cmds), tuple(self._changes), self.state, self.reason)

    def _set(self, r: _Run, state: State, reason: str = "") -> None:
        if r.state is not state:
            self._changes.append(Change(r.path, r.state, state, reason))
            log.debug("%s: %s -> %s %s", r.path, r.state.value, state.value, reason)
        r.state, r.reason = state, reason
        self._results[r.spec.name] = state.value

    def _stop(self, r: _Run, state: State, reason: str) -> None:
        """End every running node of the subtree in ``state``; cancel running skills (a skill whose
        outcome arrived in this tick but was not yet read keeps that outcome instead)."""
        if r.state is not State.RUNNING:
            return
        if isinstance(r.spec, Skill):
            e = self._events.get(r.goal_id)
            if e is not None and e.terminal:
                self._step(r)  # it ended in this tick: keep its own outcome, nothing to cancel
                return
            self._cmds.append(CancelGoal(r.goal_id, r.spec.skill, reason, r.path))
        for k in r.kids:
            self._stop(k, state, reason)
        self._set(r, state, reason)

    def _reset(self, r: _Run) -> None:
        """Back to idle, for another attempt."""
        for k in r.kids:
            self._reset(k)
        if isinstance(r.spec, Expand):
            r.kids = []
        if r.state is not State.IDLE:
            self._set(r, State.IDLE, "reset for retry")
        r.index, r.goal_id = 0, ""

    # ticking -----------------------------------------------------------------------------------
    def _tick(self, r: _Run) -> State:
        if r.state is State.IDLE:
            self._set(r, State.RUNNING)
            self._start(r)
        if r.state is State.RUNNING:
            self._step(r)
        return r.state

    def _start(self, r: _Run) -> None:
        spec = r.spec
        if isinstance(spec, Skill):
            n = self._starts.get(r.path, 0) + 1
            self._starts[r.path] = n
            r.goal_id = f"{self.instance}:{r.path}#{n}"
            params = {k: bind(v, r.args) for k, v in spec.params.items()}
            self._cmds.append(StartGoal(r.goal_id, spec.skill, params, r.path))
        elif isinstance(spec, Select):
            self._choose(r, spec)
        elif isinstance(spec, Retry):
            r.attempt = 1
        elif isinstance(spec, (Timeout, Wait)):
            r.deadline_ns = self._now + spec.duration_ns
        elif isinstance(spec, Expand):
            self._expand(r, spec)
        elif isinstance(spec, Check):
            try:
                ok = evaluate(spec.condition, self._ctx, self._results)
            except EvalError as exc:
                self._set(r, State.FAILED, f"{r.path}: {exc}")
                return
            if ok:
                self._set(r, State.SUCCEEDED)
            else:
                self._set(r, State.FAILED, f"{r.path}: condition '{spec.condition.text}' is false")
        else:
            r.index = 0

    def _choose(self, r: _Run, spec: Select) -> None:
        for i, b in enumerate(spec.branches):
            try:
                if b.condition is None or evaluate(b.condition, self._ctx, self._results):
                    r.index = i
                    return
            except EvalError as exc:
                self._set(r, State.FAILED, f"{r.path}: {exc}")
                return
        texts = ", ".join(f"'{b.condition.text}'" for b in spec.branches if b.condition is not None)
        self._set(r, State.FAILED, f"{r.path}: no condition held ({texts})")

    def _expand(self, r: _Run, spec: Expand) -> None:
        prog = self.programs.get(spec.program)
        if prog is None:
            self._set(r, State.FAILED, f"{r.path}: unknown program '{spec.program}'")
            return
        args = MappingProxyType({k: bind(v, r.args) for k, v in spec.args.items()})
        problem = _check_args(prog, args)
        if problem:
            self._set(r, State.FAILED, f"{r.path}: {problem}")
            return
        if spec.tail:
            self._tails += 1
            if self._tails > self.max_depth:
                self._set(r, State.FAILED, f"{r.path}: more than {self.max_depth} tail expansions in one "
                          f"tick (last into '{prog.name}'): a loop that never waits")
                return
            self._tail = (r.frame, prog, args)  # carried out by the frame, see _replace
            return
        if r.depth + 1 > self.max_depth:
            programs, f = [r.program], r.frame
            while f is not None:
                programs.append(f.program)
                f = f.frame
            chain = " -> ".join([*reversed(programs), prog.name])
            self._set(r, State.FAILED, f"{r.path}: expansion depth exceeds the bound {self.max_depth} ({chain})")
            return
        r.kids = [_Run(prog.root, f"{r.path}/{prog.name}/{prog.root.name}", prog.name, args, r.depth + 1, r)]

    def _replace(self, frame: _Run | None) -> _Run:
        """Carry out a pending tail expansion: the frame's program is replaced by the new one."""
        assert self._tail is not None, "no tail expansion pending"  # invariant: called when one is
        _, prog, args = self._tail
        self._tail = None
        old = frame.kids[0] if frame is not None else self._root
        self._stop(old, State.SUCCEEDED, f"continued as '{prog.name}'")
        path = f"{frame.path}/{prog.name}/{prog.root.name}" if frame is not None else f"{prog.name}/{prog.root.name}"
        new = _Run(prog.root, path, prog.name, args, old.depth, frame)
        if frame is not None:
            frame.kids = [new]
        return new

    def _step(self, r: _Run) -> None:
        spec = r.spec
        if isinstance(spec, Skill):
            e = self._events.get(r.goal_id)
            if e is None or not e.terminal:
                return
            if e.status == "succeeded":
                self._set(r, State.SUCCEEDED, e.reason)
            else:
                self._set(r, State.FAILED, f"{r.path}: {spec.skill} {e.status}" + (f": {e.reason}" if e.reason else ""))
        elif isinstance(spec, Sequence):
            while r.index < len(r.kids):
                k = r.kids[r.index]
                s = self._tick(k)
                if s is State.RUNNING:
                    return
                if s is not State.SUCCEEDED:
                    self._set(r, State.FAILED, k.reason)
                    return
                r.index += 1
            self._set(r, State.SUCCEEDED)
        elif isinstance(spec, Select):
            k = r.kids[r.index]
            s = self._tick(k)
            if s in DONE:
                self._set(r, State.SUCCEEDED if s is State.SUCCEEDED else State.FAILED, k.reason)
        elif isinstance(spec, Parallel):
            self._step_parallel(r, spec)
        elif isinstance(spec, Retry):
            k = r.kids[0]
            while True:
                s = self._tick(k)
                if s is State.RUNNING:
                    return
                if s is State.SUCCEEDED:
                    self._set(r, State.SUCCEEDED)
                    return
                if r.attempt >= spec.attempts:
                    self._set(r, State.FAILED, f"{k.reason} (after {spec.attempts} attempts)")
                    return
                r.attempt += 1
                self._reset(k)
        elif isinstance(spec, Timeout):
            k = r.kids[0]
            s = self._tick(k)
            if s in DONE:
                self._set(r, State.SUCCEEDED if s is State.SUCCEEDED else State.FAILED, k.reason)
            elif self._now >= r.deadline_ns:
                why = f"{r.path}: timed out after {spec.duration_ns / 1e9:g} s"
                self._stop(k, State.HALTED, why)
                self._set(r, State.FAILED, why)
        elif isinstance(spec, Expand):
            if not r.kids:
                return  # a tail expansion waiting for its frame
            s = State.RUNNING
            while True:
                s = self._tick(r.kids[0])
                if self._tail is not None and self._tail[0] is r:
                    self._replace(r)
                    continue
                break
            if s in DONE:
                self._set(r, State.SUCCEEDED if s is State.SUCCEEDED else State.FAILED, r.kids[0].reason)
        elif isinstance(spec, Wait):
            if self._now >= r.deadline_ns:
                self._set(r, State.SUCCEEDED)

    def _step_parallel(self, r: _Run, spec: Parallel) -> None:
        policy = spec.policy
        for k in r.kids:
            if k.state in (State.IDLE, State.RUNNING):
                self._tick(k)
            states = [c.state for c in r.kids]
            outcome = None
            if policy == "all":
                if State.FAILED in states or State.HALTED in states:
                    bad = next(c for c in r.kids if c.state in (State.FAILED, State.HALTED))
                    outcome = (State.FAILED, bad.reason)
                elif all(s is State.SUCCEEDED for s in states):
                    outcome = (State.SUCCEEDED, "")
            else:
                if State.SUCCEEDED in states:
                    outcome = (State.SUCCEEDED, "")
                elif all(s in (State.FAILED, State.HALTED) for s in states):
                    outcome = (State.FAILED, "; ".join(c.reason for c in r.kids))
            if outcome is not None:
                for c in r.kids:
                    self._stop(c, State.HALTED, f"{r.path}: parallel decided")
                self._set(r, *outcome)
                return
