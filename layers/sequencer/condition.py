"""Conditions of Flexible Programs: a small expression language evaluated on a context.

``or``, ``and``, ``not``, comparisons, ``+`` and ``-`` of numbers and parentheses, e.g.
``feature.dialogue.cup_a + feature.dialogue.cup_b > 0.6 and belief_max == "wait_wants"`` or
``result.grasp == "succeeded"``. The text is parsed into these nodes by
:mod:`layers.sequencer.loader` (never by ``eval``). Names: ``belief.S``, ``belief_max``,
``feature.F.C``, ``feature_max.F`` and ``result.N`` (see :mod:`layers.sequencer.program`).
"""

from __future__ import annotations

from dataclasses import dataclass
from types import MappingProxyType
from typing import TYPE_CHECKING, Mapping, Union

if TYPE_CHECKING:
    from layers.sequencer.program import Context


@dataclass(frozen=True)
class Const:
    value: float | str | bool


@dataclass(frozen=True)
class Name:
    """A dotted name: ``("feature", "dialogue", "want_cup")``."""

    parts: tuple[str, ...]


@dataclass(frozen=True)
class Compare:
    op: str  # one of < <= > >= == !=
    left: "Expr"
    right: "Expr"


@dataclass(frozen=True)
class Arith:
    op: str  # "+" | "-"
    left: "Expr"
    right: "Expr"


@dataclass(frozen=True)
class BoolOp:
    op: str  # "and" | "or"
    operands: tuple["Expr", ...]


@dataclass(frozen=True)
class Not:
    operand: "Expr"


Expr = Union[Const, Name, Arith, Compare, BoolOp, Not]


@dataclass(frozen=True)
class Condition:
    """A parsed condition and the text it came from (for messages)."""

    text: str
    expr: Expr


class EvalError(ValueError):
    """A condition refers to something the context does not hold."""


def _argmax(dist: Mapping[str, float], what: str) -> str:
    if not dist:
        raise EvalError(f"{what} is empty")
    return max(dist, key=dist.__getitem__)  # first of equal maxima, in the mapping's order


def _lookup(dist: Mapping, key: str, what: str):
    try:
        return dist[key]
    except KeyError:
        raise EvalError(f"{what} has no '{key}'") from None


def _value(e: Expr, ctx: "Context", results: Mapping[str, str]):
    if isinstance(e, Const):
        return e.value
    if isinstance(e, Name):
        root, rest = e.parts[0], e.parts[1:]
        if root == "belief_max":
            return _argmax(ctx.belief, "the belief")
        if root == "belief":
            return _lookup(ctx.belief, rest[0], "the belief")
        if root == "feature":
            dist = _lookup(ctx.features, rest[0], "the feature state")
            return _lookup(dist, rest[1], f"feature '{rest[0]}'")
        if root == "feature_max":
            return _argmax(_lookup(ctx.features, rest[0], "the feature state"), f"feature '{rest[0]}'")
        if root == "result":
            return results.get(rest[0], "idle")  # a node that has not run (State.IDLE)
        raise EvalError(f"unknown name '{'.'.join(e.parts)}'")
    if isinstance(e, Arith):
        a, b = _value(e.left, ctx, results), _value(e.right, ctx, results)
        if isinstance(a, str) or isinstance(b, str):
            raise EvalError(f"cannot add or subtract {a!r} and {b!r}")
        return a + b if e.op == "+" else a - b
    if isinstance(e, Compare):
        a, b = _value(e.left, ctx, results), _value(e.right, ctx, results)
        if e.op == "==":
            return a == b
        if e.op == "!=":
            return a != b
        if isinstance(a, str) or isinstance(b, str):
            raise EvalError(f"cannot order {a!r} and {b!r}")
        return {"<": a < b, "<=": a <= b, ">": a > b, ">=": a >= b}[e.op]
    if isinstance(e, BoolOp):
        if e.op == "and":
            return all(_value(x, ctx, results) for x in e.operands)
        return any(_value(x, ctx, results) for x in e.operands)
    return not _value(e.operand, ctx, results)


def evaluate(cond: Condition, ctx: "Context", results: Mapping[str, str] = MappingProxyType({})) -> bool:
    """Truth of ``cond`` on the context; raises :class:`EvalError` naming what is missing."""
    try:
        return bool(_value(cond.expr, ctx, results))
    except EvalError as exc:
        raise EvalError(f"condition '{cond.text}': {exc}") from None


