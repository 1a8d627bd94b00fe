"""The pure-Python key-expression matcher used by MemoryBus and the registry."""

from __future__ import annotations

import pytest
from hypothesis import given, strategies as st

from layers.transport import keyexpr as ke


@pytest.mark.parametrize(
    "pattern, key, expected",
    [
        ("robot/clock", "robot/clock", True),
        ("robot/clock", "robot/clocks", False),
        ("robot/*", "robot/clock", True),
        ("robot/*", "robot/control/speech", False),
        ("robot/**", "robot/control/speech", True),
        ("robot/**", "robot", True),  # ** matches zero chunks
        ("**", "a/b/c", True),
        ("robot/control/skill/*/goal", "robot/control/skill/drive/goal", True),
        ("robot/control/skill/*/goal", "robot/control/skill/drive/status", False),
        ("robot/**/goal", "robot/control/skill/drive/goal", True),
        ("robot/**/goal", "robot/goal", True),
        ("*/clock", "robot/clock", True),
        ("*", "a/b", False),
    ],
)
def test_pattern_matches_concrete_key(pattern, key, expected):
    assert ke.includes(pattern, key) is expected
    assert ke.intersects(pattern, key) is expected
    assert ke.intersects(key, pattern) is expected


def test_inclusion_between_patterns():
    assert ke.includes("control/skill/*/goal", "control/skill/*/goal")
    assert ke.includes("control/**", "control/skill/*/goal")
    assert not ke.includes("control/skill/*/goal", "control/**")
    assert ke.intersects("control/skill/*/goal", "control/**")
    assert not ke.includes("*", "**")
    assert ke.includes("faults/**", "faults/**")


@pytest.mark.parametrize(
    "key, match",
    [
        ("", "non-empty string"),
        ("/robot", "must not start or end with '/'"),
        ("robot/", "must not start or end with '/'"),
        ("robot//clock", r"empty chunk \('//'\)"),
        ("robot/cl*ck", "mixes '\\*' with text"),
        ("robot/**/**", "not canonical"),
        ("robot/$*", "forbidden characters"),
        ("robot/a b", "forbidden characters"),
    ],
)
def test_malformed_keys_are_refused(key, match):
    with pytest.raises(ke.KeyExprError, match=match):
        ke.check(key)


chunks = st.lists(st.sampled_from(["a", "b", "c"]), min_size=0, max_size=4)


@given(chunks, chunks, chunks)
def test_double_star_matches_any_middle(prefix, middle, suffix):
    key = "/".join(prefix + middle + suffix + ["end"])
    pattern = "/".join(prefix + ["**"] + suffix + ["end"])
    assert ke.includes(pattern, key)


@given(st.lists(st.sampled_from(["a", "b", "*"]), min_size=1, max_size=4),
       st.lists(st.sampled_from(["a", "b"]), min_size=1, max_size=4))
def test_single_star_matches_exactly_one_chunk(pattern, key):
    expected = len(pattern) == len(key) and all(p in ("*", k) for p, k in zip(pattern, key))
    assert ke.includes("/".join(pattern), "/".join(key)) is expected
