"""Arithmetic over named parameters, for ``[params]`` and rule numbers (never Python's eval).

So that a model states its probabilities once, in the simulator's own terms, e.g.::

    p_arrive = "1 - exp(-arrival_rate_per_s * step_s)"
    value = "p_arrive * p_wants_cup * p_where_a"

Grammar: numbers, names, ``+ - * / ^`` (``^`` is power, right-associative), parentheses,
unary minus, and the functions ``exp log sqrt min max``.
"""

from __future__ import annotations

import math
import re
from typing import Callable, Mapping

from layers.suggest import suggest

_TOKEN = re.compile(r"\s*(?:(?P<num>(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?)|(?P<name>[A-Za-z_]\w*)|(?P<op>[-+*/^(),]))")
FUNCTIONS: Mapping[str, Callable[..., float]] = {
    "exp": math.exp, "log": math.log, "sqrt": math.sqrt, "min": min, "max": max,
}


class ExpressionError(ValueError):
    """An expression does not parse, names an unknown parameter or cannot be computed."""


def names_in(text: str) -> list[str]:
    """The parameter names an expression uses (functions excluded)."""
    return [n for n in re.findall(r"[A-Za-z_]\w*", text) if n not in FUNCTIONS]


def evaluate(text: str, lookup: Callable[[str], float], known: Mapping[str, object]) -> float:
    """Value of ``text``; ``lookup(name)`` gives a parameter's value, ``known`` the valid names."""
    tokens: list[tuple[str, str, int]] = []
    pos = 0
    while pos < len(text):
        if text[pos:].strip() == "":
            break
        m = _TOKEN.match(text, pos)
        if m is None:
            col = len(text) - len(text[pos:].lstrip())
            raise ExpressionError(f"cannot read '{text}' at column {col + 1}")
        kind = m.lastgroup or "op"
        tokens.append((kind, m.group(kind), m.start(kind)))
        pos = m.end()
    tokens.append(("end", "", len(text)))
    at = 0

    def peek() -> tuple[str, str, int]:
        return tokens[at]

    def take(value: str | None = None) -> tuple[str, str, int]:
        nonlocal at
        tok = tokens[at]
        if value is not None and tok[1] != value:
            where = f"column {tok[2] + 1}" if tok[0] != "end" else "the end"
            raise ExpressionError(f"cannot read '{text}': expected '{value}' at {where}")
        at += 1
        return tok

    def expr() -> float:
        v = term()
        while peek()[1] in ("+", "-"):
            v = v + term() if take()[1] == "+" else v - term()
        return v

    def term() -> float:
        v = unary()
        while peek()[1] in ("*", "/"):
            op = take()[1]
            w = unary()
            if op == "/" and w == 0:
                raise ExpressionError(f"'{text}' divides by zero")
            v = v * w if op == "*" else v / w
        return v

    def unary() -> float:
        if peek()[1] in ("+", "-"):
            return -unary() if take()[1] == "-" else unary()
        v = atom()
        if peek()[1] == "^":
            take()
            v = v ** unary()
        return v

    def atom() -> float:
        kind, value, col = take()
        if kind == "num":
            return float(value)
        if kind == "name" and value in FUNCTIONS:
            take("(")
            args = [expr()]
            while peek()[1] == ",":
                take()
                args.append(expr())
            take(")")
            try:
                return float(FUNCTIONS[value](*args))
            except (ValueError, TypeError, OverflowError) as e:
                raise ExpressionError(f"'{text}': {value}{tuple(args)} cannot be computed ({e})") from None
        if kind == "name":
            if value not in known:
                raise ExpressionError(f"'{text}' names unknown parameter '{value}'{suggest(value, known)}")
            return lookup(value)
        if value == "(":
            v = expr()
            take(")")
            return v
        where = f"column {col + 1}" if kind != "end" else "the end"
        raise ExpressionError(f"cannot read '{text}': unexpected {value or 'end'!r} at {where}")

    result = expr()
    if peek()[0] != "end":
        raise ExpressionError(f"cannot read '{text}': unexpected '{peek()[1]}' at column {peek()[2] + 1}")
    if isinstance(result, complex) or not math.isfinite(result):
        raise ExpressionError(f"'{text}' is {result}, not a finite number")
    return float(result)
