"""Parameter expressions and the line finder of kb errors."""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from layers.kb.errors import locate
from layers.kb.expression import ExpressionError, evaluate

P = {"rate": 0.05, "step": 5.0, "p": 0.6}


def ev(text: str) -> float:
    return evaluate(text, P.__getitem__, P)


def test_arithmetic_by_hand():
    assert ev("1 - exp(-rate * step)") == pytest.approx(1 - math.exp(-0.25))
    assert ev("2 ^ 3 ^ 2") == 512.0            # right-associative
    assert ev("-2 ^ 2") == -4.0                 # unary minus binds looser than ^
    assert ev("(1 - p) / 2 + max(p, 0.7) * min(1, 2)") == pytest.approx(0.2 + 0.7)
    assert ev("1 / 120") == pytest.approx(1 / 120)
    assert ev("sqrt(4) + log(exp(1.5)) + 1e-3") == pytest.approx(3.501)


@given(st.floats(-1e6, 1e6), st.floats(-1e6, 1e6))
def test_numbers_round_trip(x, y):
    assert evaluate(f"{x!r} + {y!r}", P.__getitem__, P) == x + y


@pytest.mark.parametrize("text, message", [
    ("1 - rat", r"'1 - rat' names unknown parameter 'rat'; did you mean 'rate'\?"),
    ("1 / (p - 0.6)", r"divides by zero"),
    ("2 *", r"unexpected 'end' at the end"),
    ("(1 + 2", r"expected '\)' at the end"),
    ("1 + $", r"cannot read '1 \+ \$' at column 5"),
    ("log(0 * p)", r"log\(0\.0,\) cannot be computed"),
    ("exp(1000)", r"cannot be computed"),
    ("1 2", r"unexpected '2' at column 3"),
])
def test_errors_say_what_is_wrong(text, message):
    with pytest.raises(ExpressionError, match=message):
        ev(text)


def test_locate_follows_tables_arrays_and_inline_arrays(tmp_path):
    f = tmp_path / "x.toml"
    f.write_text(
        "# comment\n"          # 1
        "[params]\n"           # 2
        "a = 1\n"              # 3
        "[[rules]]\n"          # 4
        "op = 'set'\n"         # 5
        "[[rules]]\n"          # 6
        "name = 'two'\n"       # 7
        "op = 'scal'\n"        # 8
        "[rules.extra]\n"      # 9
        "k = 2\n"              # 10
        "[regions]\n"          # 11
        "cells = [\n"          # 12
        "  { x = [1, 2] },\n"  # 13
        "  { x = [3, 4] },\n"  # 14
        "]\n"                  # 15
        "after = 1\n",         # 16
        encoding="utf-8")
    assert locate(f, ("params", "a")) == 3
    assert locate(f, ("rules", 1, "op")) == 8
    assert locate(f, ("rules", 0, "op")) == 5
    assert locate(f, ("rules", 1, "extra", "k")) == 10
    assert locate(f, ("regions", "cells", 1, "x")) == 14
    assert locate(f, ("regions", "after")) == 16
    assert locate(f, ("rules", 1, "missing")) == 6   # the nearest enclosing table
    assert locate(f, ("nothing",)) is None
