"""Flexible Programs: the node kinds a program is a tree of (seed 001, sections IV.C, VI.B).

A task is a tree of named nodes whose leaves are robot skills with parameters; it is processed
depth-first, left to right. Definitions (:class:`Program` and the node classes) are frozen and
checked when built; one run of a program is an :class:`~layers.sequencer.execution.Execution`
(the engine), ticked with what :mod:`layers.sequencer.tick` defines. Select branches and checks
hold a :class:`~layers.sequencer.condition.Condition`; :mod:`layers.sequencer.loader` reads
programs from TOML.

Node kinds (a node's ``path`` is the program name, then node names joined by ``/``; below an
``Expand`` node the expanded program's name starts a new segment run):

- ``Skill``: start a goal; finish with its outcome (``failed`` and ``aborted`` fail the node).
- ``Sequence``: children in order; fails with the first failing child's reason.
- ``Select``: when it starts, take the first branch whose condition holds on the context
  (a branch without condition is ``else``); fail if none holds. This is dynamic branching.
- ``Parallel``: tick all children; policy ``all`` (succeed when all have, fail at the first
  failure) or ``any`` (succeed at the first success, fail when all have failed); the children
  still running when it is decided are halted.
- ``Retry``: rerun a failing child, ``attempts`` tries in all.
- ``Timeout``: halt the child and fail once it has run ``duration_ns``.
- ``Expand``: when it starts, instantiate a program (maybe its own: recursive expansion) below
  it, with arguments; nesting deeper than ``max_depth`` fails. With ``tail=True`` the expanded
  program *replaces* the program the node is the last step of, so a finite state machine (states
  = programs that end in a selection of tail expansions to the next state) runs in constant depth;
  more than ``max_depth`` tail expansions within one tick fail (a loop that never waits).
- ``Wait`` (succeed after ``duration_ns``) and ``Check`` (succeed or fail on a condition at once).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Mapping, Union

from layers.sequencer.condition import Condition
from layers.sequencer.tick import Param


@dataclass(frozen=True)
class Skill:
    """Leaf: run skill ``skill`` with ``params``; a string value ``"$p"`` is the program argument p."""

    name: str
    skill: str
    params: Mapping[str, Param] = field(default_factory=lambda: MappingProxyType({}))


@dataclass(frozen=True)
class Sequence:
    name: str
    children: tuple["Node", ...]


@dataclass(frozen=True)
class Branch:
    """One branch of a :class:`Select`; ``condition`` None is ``else``."""

    condition: Condition | None
    child: "Node"


@dataclass(frozen=True)
class Select:
    name: str
    branches: tuple[Branch, ...]

    def __post_init__(self) -> None:
        if not self.branches:
            raise ValueError(f"select '{self.name}': no branches")


@dataclass(frozen=True)
class Parallel:
    name: str
    children: tuple["Node", ...]
    policy: str = "all"

    def __post_init__(self) -> None:
        if self.policy not in ("all", "any"):
            raise ValueError(f"parallel '{self.name}': policy '{self.policy}', expected 'all' or 'any'")
        if not self.children:
            raise ValueError(f"parallel '{self.name}': no children")


@dataclass(frozen=True)
class Retry:
    name: str
    child: "Node"
    attempts: int

    def __post_init__(self) -> None:
        if isinstance(self.attempts, bool) or not isinstance(self.attempts, int) or self.attempts < 1:
            raise ValueError(f"retry '{self.name}': attempts {self.attempts!r}, expected an integer >= 1")


@dataclass(frozen=True)
class Timeout:
    name: str
    child: "Node"
    duration_ns: int

    def __post_init__(self) -> None:
        if not isinstance(self.duration_ns, int) or self.duration_ns <= 0:
            raise ValueError(f"timeout '{self.name}': duration {self.duration_ns!r} ns, expected > 0")


@dataclass(frozen=True)
class Expand:
    """Leaf that becomes program ``program`` (with ``args``) when it starts."""

    name: str
    program: str
    args: Mapping[str, Param] = field(default_factory=lambda: MappingProxyType({}))
    tail: bool = False


@dataclass(frozen=True)
class Wait:
    name: str
    duration_ns: int

    def __post_init__(self) -> None:
        if not isinstance(self.duration_ns, int) or self.duration_ns < 0:
            raise ValueError(f"wait '{self.name}': duration {self.duration_ns!r} ns, expected >= 0")


@dataclass(frozen=True)
class Check:
    name: str
    condition: Condition


Node = Union[Skill, Sequence, Select, Parallel, Retry, Timeout, Expand, Wait, Check]


def children(node: Node) -> tuple[Node, ...]:
    """The node's children, left to right."""
    if isinstance(node, (Sequence, Parallel)):
        return node.children
    if isinstance(node, Select):
        return tuple(b.child for b in node.branches)
    if isinstance(node, (Retry, Timeout)):
        return (node.child,)
    return ()


@dataclass(frozen=True)
class Program:
    """A named tree of nodes; ``params`` are the names of the arguments it takes."""

    name: str
    root: Node
    params: tuple[str, ...] = ()
    description: str = ""
    source: str = ""

    def __post_init__(self) -> None:
        seen: set[str] = set()

        def visit(node: Node, tail_ok: bool) -> None:
            if node.name in seen:
                raise ValueError(f"program '{self.name}': node name '{node.name}' appears twice")
            seen.add(node.name)
            if isinstance(node, Expand) and node.tail and not tail_ok:
                raise ValueError(f"program '{self.name}': tail expansion '{node.name}' is not the program's last step")
            kids = children(node)
            for i, k in enumerate(kids):
                last = i == len(kids) - 1
                visit(k, tail_ok and (isinstance(node, Select) or (isinstance(node, Sequence) and last)))

        visit(self.root, True)


def bind(value: Param, args: Mapping[str, Param]) -> Param:
    """``"$p"`` -> ``args["p"]``; any other value is itself."""
    if isinstance(value, str) and value.startswith("$") and value[1:] in args:
        return args[value[1:]]
    return value
