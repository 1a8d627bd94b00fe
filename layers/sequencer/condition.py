"""Conditions of Flexible Programs: a small expression language, parsed, checked and evaluated.

``or``, ``and``, ``not``, comparisons, ``+`` and ``-`` of numbers, parentheses, numbers, quoted
strings, ``true``/``false``, e.g.
``feature.dialogue.cup_a + feature.dialogue.cup_b > 0.6 and belief_max == "wait_wants"`` or
``result.grasp == "succeeded"``. Names: ``belief.S`` (probability of state S), ``belief_max`` (the most probable state),
``feature.F.C`` (probability of category C of feature F), ``feature_max.F`` (its most probable
category), ``result.N`` (the state of the node named N in this execution, ``idle`` if not run).

:func:`parse_condition` turns the text into a syntax tree (never ``eval``); :func:`check_condition`
also checks the names against what a scenario has (:class:`Names`) and that the whole is a truth
value; :func:`evaluate` computes it on a tick's :class:`~layers.sequencer.tick.Context`.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from types import MappingProxyType
from typing import Collection, Mapping, Union

from layers.errors import PartsError
from layers.suggest import suggest
from layers.sequencer.tick import Context, State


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


def _value(e: Expr, ctx: Context, results: Mapping[str, str]):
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


def evaluate(cond: Condition, ctx: Context, results: Mapping[str, str] = MappingProxyType({})) -> bool:
    """Truth of ``cond`` on the context; raises :class:`EvalError` naming what is missing."""
    try:
        return bool(_value(cond.expr, ctx, results))
    except EvalError as exc:
        raise EvalError(f"condition '{cond.text}': {exc}") from None


class ConditionError(PartsError):
    """A condition does not parse or names something unknown."""

    _parts = ("text", "problem", "column")

    def __init__(self, text: str, problem: str, column: int | None = None) -> None:
        at = f" at column {column + 1}" if column is not None else ""
        super().__init__(f"condition '{text}': {problem}{at}")
        self.text, self.problem, self.column = text, problem, column


_TOKEN = re.compile(r"""\s*(?:
    (?P<num>(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?)
  | (?P<str>"[^"]*"|'[^']*')
  | (?P<op><=|>=|==|!=|<|>|\(|\)|\+|-)
  | (?P<name>[A-Za-z_]\w*(?:\.[A-Za-z_]\w*)*))""", re.X)
_COMPARE = ("<", "<=", ">", ">=", "==", "!=")


def _tokens(text: str) -> list[tuple[str, str, int]]:
    out, pos = [], 0
    while True:
        while pos < len(text) and text[pos].isspace():
            pos += 1
        if pos == len(text):
            out.append(("end", "", pos))
            return out
        m = _TOKEN.match(text, pos)
        if m is None:
            raise ConditionError(text, f"unexpected character '{text[pos]}'", pos)
        kind = m.lastgroup or ""  # every alternative of _TOKEN is a named group
        value = m.group(kind)
        out.append((kind, value, m.start(kind)))
        pos = m.end()


class _Parser:
    def __init__(self, text: str) -> None:
        self.text, self.toks, self.i = text, _tokens(text), 0

    def peek(self) -> tuple[str, str, int]:
        return self.toks[self.i]

    def take(self) -> tuple[str, str, int]:
        t = self.toks[self.i]
        self.i += 1
        return t

    def word(self, w: str) -> bool:
        kind, value, _ = self.peek()
        return kind == "name" and value == w

    def parse(self) -> Condition:
        e = self.either()
        kind, value, col = self.peek()
        if kind != "end":
            raise ConditionError(self.text, f"unexpected '{value}'", col)
        return Condition(self.text, e)

    def either(self):
        ops = [self.both()]
        while self.word("or"):
            self.take()
            ops.append(self.both())
        return ops[0] if len(ops) == 1 else BoolOp("or", tuple(ops))

    def both(self):
        ops = [self.negation()]
        while self.word("and"):
            self.take()
            ops.append(self.negation())
        return ops[0] if len(ops) == 1 else BoolOp("and", tuple(ops))

    def negation(self):
        if self.word("not"):
            self.take()
            return Not(self.negation())
        left = self.sum()
        kind, value, _ = self.peek()
        if kind == "op" and value in _COMPARE:
            self.take()
            return Compare(value, left, self.sum())
        return left

    def sum(self):
        e = self.unary()
        while self.peek()[:2] in (("op", "+"), ("op", "-")):
            op = self.take()[1]
            e = Arith(op, e, self.unary())
        return e

    def unary(self):
        if self.peek()[:2] == ("op", "-"):
            self.take()
            e = self.unary()
            return Const(-e.value) if isinstance(e, Const) and not isinstance(e.value, (str, bool)) \
                else Arith("-", Const(0), e)
        return self.atom()

    def atom(self):
        kind, value, col = self.take()
        if kind == "num":
            return Const(float(value) if any(c in value for c in ".eE") else int(value))
        if kind == "str":
            return Const(value[1:-1])
        if kind == "name" and value in ("true", "false"):
            return Const(value == "true")
        if kind == "name" and value not in ("and", "or", "not"):
            return Name(tuple(value.split(".")))
        if kind == "op" and value == "(":
            e = self.either()
            kind, value, col = self.take()
            if (kind, value) != ("op", ")"):
                raise ConditionError(self.text, f"expected ')', got '{value or 'the end'}'", col)
            return e
        raise ConditionError(self.text, f"expected a value, a name or '(', got '{value or 'the end'}'", col)


def parse_condition(text: str) -> Condition:
    """Parse a condition into a syntax tree (no names checked)."""
    return _Parser(text).parse()


_ROOTS = {"belief": 2, "belief_max": 1, "feature": 3, "feature_max": 2, "result": 2}
_NODE_STATES = tuple(s.value for s in State)


@dataclass(frozen=True)
class Names:
    """What a scenario has, to check a condition's names: node names, states, feature categories
    (``None``: not known, not checked)."""

    nodes: Collection[str]
    states: Collection[str] | None
    features: Mapping[str, Collection[str]] | None


def _name_type(text: str, n: Name, known: Names) -> tuple[str, Collection[str] | None]:
    """Type of a name ('num' or 'str') and the strings it can take (None: not known)."""
    dotted = ".".join(n.parts)
    root = n.parts[0]
    if root not in _ROOTS:
        raise ConditionError(text, f"unknown name '{dotted}'{suggest(root, _ROOTS)} "
                             f"(names start with {', '.join(_ROOTS)})")
    if len(n.parts) != _ROOTS[root]:
        forms = {"belief": "belief.STATE", "belief_max": "belief_max", "feature": "feature.FEATURE.CATEGORY",
                 "feature_max": "feature_max.FEATURE", "result": "result.NODE"}
        raise ConditionError(text, f"'{dotted}' should look like {forms[root]}")
    if root in ("belief", "belief_max"):
        if root == "belief" and known.states is not None and n.parts[1] not in known.states:
            raise ConditionError(text, f"unknown state '{n.parts[1]}'{suggest(n.parts[1], known.states)}")
        return ("num", None) if root == "belief" else ("str", known.states)
    if root in ("feature", "feature_max"):
        cats = None
        if known.features is not None:
            f = n.parts[1]
            if f not in known.features:
                raise ConditionError(text, f"unknown feature '{f}'{suggest(f, known.features)}")
            cats = known.features[f]
            if root == "feature" and n.parts[2] not in cats:
                raise ConditionError(text, f"feature '{f}' has no category '{n.parts[2]}'{suggest(n.parts[2], cats)}")
        return ("num", None) if root == "feature" else ("str", cats)
    if n.parts[1] not in known.nodes:
        raise ConditionError(text, f"no node named '{n.parts[1]}'{suggest(n.parts[1], known.nodes)}")
    return "str", _NODE_STATES


def _type(text: str, e, known: Names) -> tuple[str, Collection[str] | None]:
    if isinstance(e, Const):
        t = "bool" if isinstance(e.value, bool) else "str" if isinstance(e.value, str) else "num"
        return t, None
    if isinstance(e, Name):
        return _name_type(text, e, known)
    if isinstance(e, Arith):
        for x in (e.left, e.right):
            if _type(text, x, known)[0] != "num":
                raise ConditionError(text, f"'{e.op}' needs numbers")
        return "num", None
    if isinstance(e, Compare):
        (lt, ld), (rt, rd) = _type(text, e.left, known), _type(text, e.right, known)
        if lt != rt:
            raise ConditionError(text, f"'{e.op}' compares a {lt} with a {rt}")
        if e.op not in ("==", "!=") and lt != "num":
            raise ConditionError(text, f"'{e.op}' needs numbers, got {lt}s")
        for domain, other in ((ld, e.right), (rd, e.left)):
            if domain is not None and isinstance(other, Const) and other.value not in domain:
                raise ConditionError(text, f"'{other.value}' can never match{suggest(other.value, domain)}")
        return "bool", None
    operands = e.operands if isinstance(e, BoolOp) else (e.operand,)
    for x in operands:
        if _type(text, x, known)[0] != "bool":
            raise ConditionError(text, f"'{e.op if isinstance(e, BoolOp) else 'not'}' needs true/false operands")
    return "bool", None


def check_condition(text: str, known: Names) -> Condition:
    cond = parse_condition(text)
    t, _ = _type(text, cond.expr, known)
    if t != "bool":
        raise ConditionError(text, "a condition must be a comparison or true/false")
    return cond
