"""Action hierarchies (seed 000, sections 3.1 and 3.2), checked once when they are built.

An action hierarchy is a tree whose leaves are the primitive actions of a model and whose
internal nodes are abstract actions, here called *tasks*. Every primitive action must hang
under at least one task (3.1); a primitive may hang under several. A task together with its
children is a *subtask* P_i (3.2): a POMDP over the model's full state and observation spaces
whose actions are only those children, some primitive and some abstract (the tasks below).

A task may be listed under more than one parent. That is notation for identical copies of its
subtree: a subtask is defined by its children alone, so the copies are one POMDP with one
policy, solved once. Cycles are not allowed (a task cannot be below itself).

Each task may name the solver (:mod:`layers.pomdp.solvers`) and precision of its subtask; the
hierarchy gives defaults for the others. ``abstraction`` says whether each subtask is solved on
its minimised model (section 3.5, :mod:`layers.pomdp.abstraction`).

A task below the root may name the states where its job is *done* (``done``: state names, or
patterns with ``*`` and ``?``). An extension of ours beyond seed 000, whose subtasks have no
end: its subtask P_i makes those states absorbing with reward 0 (termination in the manner of
MAXQ, Dietterich 2000), so that once the passenger is aboard a Get subtask no longer pays for
steps that its choices cannot change, and does not gather information it no longer needs
(measured in ``benchmarks/hpomdp_loss.py``'s note and the README's H-POMDP section).
The parent is unchanged: its abstract actions are parameterised from the full model (eqs. 5-7).

Problems raise :class:`HierarchyError` with the key of the offending entry, e.g.
``[tasks.deliver.children.2] 'plce' is neither a task nor an action of the model; did you mean
'place'?``; the kb loader prefixes the file, the line and ``hierarchy.``.
"""

from __future__ import annotations

import fnmatch
import math
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Iterable, Mapping, Sequence

from layers.errors import PartsError
from layers.suggest import suggest

Key = tuple[str | int, ...]


class HierarchyError(PartsError):
    """A hierarchy is malformed; ``key`` is the path of the entry at fault (``("tasks", "serve")``)."""

    _parts = ("key", "problem")

    def __init__(self, key: Key, problem: str) -> None:
        self.key = tuple(key)
        self.problem = problem
        text = ".".join(str(k) for k in self.key)
        super().__init__(f"[{text}] {problem}" if text else problem)


@dataclass(frozen=True)
class Task:
    """An abstract action and its children (names of tasks or primitive actions), in order.

    ``solver`` and ``precision`` override the hierarchy's defaults for this subtask; ``done``
    names the states where its job is done (module doc).
    """

    name: str
    children: tuple[str, ...]
    solver: str | None = None
    precision: float | None = None
    description: str = ""
    done: tuple[str, ...] = ()


@dataclass(frozen=True)
class Hierarchy:
    """A checked action hierarchy over the primitive actions ``actions`` of a model.

    Build it with :func:`build`, which checks everything; the fields are then trusted.
    ``tasks`` keeps the order in which the tasks were given.
    """

    root: str
    tasks: Mapping[str, Task]
    actions: tuple[str, ...]
    solver: str | None = None
    precision: float | None = None
    abstraction: bool = True
    description: str = ""
    _order: tuple[str, ...] = field(default=(), repr=False)

    def is_task(self, name: str) -> bool:
        return name in self.tasks

    def bottom_up(self) -> tuple[str, ...]:
        """Every task under the root once, each after all the tasks below it (3.3's order)."""
        return self._order

    def solver_of(self, task: str, default: str) -> str:
        return self.tasks[task].solver or self.solver or default

    def precision_of(self, task: str, default: float) -> float:
        p = self.tasks[task].precision
        return p if p is not None else (self.precision if self.precision is not None else default)

    def done_states(self, task: str, states: Sequence[str]) -> tuple[int, ...]:
        """Indices of the ``states`` matched by ``task``'s ``done`` patterns (module doc)."""
        return tuple(sorted({i for p in self.tasks[task].done for i in matching(p, states)}))

    def primitives(self, task: str) -> tuple[str, ...]:
        """The primitive actions anywhere below ``task``, in model order."""
        seen: set[str] = set()
        todo = [task]
        while todo:
            for c in self.tasks[todo.pop()].children:
                if c in self.tasks:
                    todo.append(c)
                else:
                    seen.add(c)
        return tuple(a for a in self.actions if a in seen)

    def path_to(self, action: str) -> tuple[str, ...]:
        """The tasks from the root down to the first leaf labelled ``action`` (depth first)."""

        def walk(task: str) -> tuple[str, ...] | None:
            for c in self.tasks[task].children:
                if c == action:
                    return (task,)
                if c in self.tasks:
                    below = walk(c)
                    if below is not None:
                        return (task, *below)
            return None

        found = walk(self.root)
        if found is None:
            raise KeyError(action)
        return found


def flat(actions: Sequence[str], name: str = "root", solver: str | None = None) -> Hierarchy:
    """The trivial hierarchy: one task holding every primitive action (the flat POMDP)."""
    return build([Task(name, tuple(actions))], actions, root=name, solver=solver)


def build(
    tasks: Sequence[Task],
    actions: Sequence[str],
    *,
    root: str | None = None,
    solver: str | None = None,
    precision: float | None = None,
    abstraction: bool = True,
    solvers: Sequence[str] | None = None,
    description: str = "",
    states: Sequence[str] | None = None,
) -> Hierarchy:
    """Check the tasks against the model's ``actions`` and return the :class:`Hierarchy`.

    ``root`` defaults to the one task that no task lists as a child. ``solvers``, when given,
    are the names a ``solver`` may take; ``states``, when given, the model's states, which every
    ``done`` pattern must match. Raises :class:`HierarchyError` naming the entry:
    a task without children, a child named twice, a name that is neither a task nor an action
    (with the closest name), a task named like an action, a cycle, a task not under the root, a
    primitive action under no task, an unknown solver, a precision that is not positive, a
    ``done`` on the root or a ``done`` pattern that matches no state.
    """
    actions = tuple(actions)
    by_name: dict[str, Task] = {}
    if not tasks:
        raise HierarchyError(("tasks",), "no tasks: expected at least one abstract action and its children")
    for t in tasks:
        if not t.name:
            raise HierarchyError(("tasks",), "a task has an empty name")
        if t.name in by_name:
            raise HierarchyError(("tasks", t.name), f"task '{t.name}' is defined twice")
        if t.name in actions:
            raise HierarchyError(("tasks", t.name), f"'{t.name}' names both a task and a primitive action of the model")
        by_name[t.name] = t
    names = (*by_name, *actions)
    for t in tasks:
        _check_task(t, by_name, actions, names, solvers)
    if solver is not None:
        _check_solver(("solver",), solver, solvers)
    if precision is not None:
        _check_precision(("precision",), precision)
    root = _root(root, by_name)
    if by_name[root].done:
        raise HierarchyError(("tasks", root, "done"),
                             f"the root '{root}' is never done: top-down execution starts from it at every "
                             "step (3.4); name the states of a task below it")
    missed = unmatched_done(tasks, states) if states is not None else None
    if states is not None and missed is not None:
        t, i, p = missed
        raise HierarchyError(("tasks", t.name, "done", i),
                             f"'{p}' matches no state of the model{suggest(p, list(states))}")
    order = _bottom_up(root, by_name)
    unreached = [t for t in by_name if t not in order]
    if unreached:
        raise HierarchyError(("tasks", unreached[0]), f"task '{unreached[0]}' is not under the root '{root}'")
    placed = {c for t in by_name.values() for c in t.children}
    missing = [a for a in actions if a not in placed]
    if missing:
        raise HierarchyError(
            ("tasks",),
            f"primitive action{'s' if len(missing) > 1 else ''} {', '.join(repr(a) for a in missing)} of the model "
            "under no task; every primitive action must be attached to at least one leaf (seed 000, 3.1)",
        )
    return Hierarchy(root, MappingProxyType(by_name), actions, solver, precision, bool(abstraction),
                     description, order)


def _check_task(t: Task, tasks: Mapping[str, Task], actions: tuple[str, ...], names: tuple[str, ...],
                solvers: Sequence[str] | None) -> None:
    key = ("tasks", t.name)
    if not t.children:
        raise HierarchyError((*key, "children"), "no children: expected the names of the actions and tasks below it")
    for i, c in enumerate(t.children):
        if c not in tasks and c not in actions:
            raise HierarchyError((*key, "children", i),
                                 f"'{c}' is neither a task nor an action of the model{suggest(c, names)}")
        if c in t.children[:i]:
            raise HierarchyError((*key, "children", i), f"'{c}' appears twice")
    if t.solver is not None:
        _check_solver((*key, "solver"), t.solver, solvers)
    if t.precision is not None:
        _check_precision((*key, "precision"), t.precision)


def matching(pattern: str, states: Sequence[str]) -> tuple[int, ...]:
    """Indices of the ``states`` that ``pattern`` (a name, or ``*`` and ``?`` wildcards) matches."""
    return tuple(i for i, s in enumerate(states) if fnmatch.fnmatchcase(s, pattern))


def unmatched_done(tasks: Iterable[Task], states: Sequence[str]) -> tuple[Task, int, str] | None:
    """The first ``done`` pattern of ``tasks`` that matches none of ``states`` (task, index,
    pattern), or None."""
    for t in tasks:
        for i, p in enumerate(t.done):
            if not matching(p, states):
                return t, i, p
    return None


def _check_solver(key: Key, solver: str, solvers: Sequence[str] | None) -> None:
    if solvers is not None and solver not in solvers:
        raise HierarchyError(key, f"unknown solver '{solver}'{suggest(solver, list(solvers))}; "
                                  f"expected one of {', '.join(solvers)}")


def _check_precision(key: Key, precision: float) -> None:
    if isinstance(precision, bool) or not isinstance(precision, (int, float)) or not math.isfinite(precision) \
            or precision <= 0:
        raise HierarchyError(key, f"{precision!r}, expected a number > 0")


def _root(root: str | None, tasks: Mapping[str, Task]) -> str:
    if root is not None:
        if root not in tasks:
            raise HierarchyError(("root",), f"'{root}' is not a task{suggest(root, list(tasks))}")
        return root
    children = {c for t in tasks.values() for c in t.children}
    tops = [t for t in tasks if t not in children]
    if len(tops) == 1:
        return tops[0]
    if not tops:
        raise HierarchyError(("root",), "every task is the child of another, so the tasks form a cycle")
    raise HierarchyError(("root",), f"tasks {', '.join(repr(t) for t in tops)} are nobody's child; "
                                    "name the root with root = \"...\"")


def _bottom_up(root: str, tasks: Mapping[str, Task]) -> tuple[str, ...]:
    """Post-order from the root; a task met again on its own path is a cycle."""
    order: list[str] = []
    path: list[str] = []

    def visit(name: str) -> None:
        path.append(name)
        for i, c in enumerate(tasks[name].children):
            if c not in tasks:
                continue
            if c in path:
                cycle = " -> ".join(path[path.index(c):] + [c])
                raise HierarchyError(("tasks", name, "children", i), f"tasks form a cycle: {cycle}")
            if c not in order:
                visit(c)
        path.pop()
        order.append(name)

    visit(root)
    return tuple(order)
