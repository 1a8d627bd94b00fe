"""Fuzzing bad input at every entry (issue 14, item 4): a fixed budget for CI, and what "a clear
error" means.

Every fuzz test draws mutations of real inputs with hypothesis under :data:`FUZZ` (derandomised,
so CI runs the same examples each time; no example database; each test a few seconds) and checks
each input with :func:`clear_error`: the entry either accepts the input or raises one of *our*
error types whose message names the file (or message type); any other exception is a traceback
a user would see, and an input that takes longer than :data:`HANG_S` is a hang.
"""

from __future__ import annotations

import signal
import threading
from contextlib import contextmanager
from typing import Callable

from hypothesis import HealthCheck, Phase, settings
from hypothesis import strategies as st

HANG_S = 10.0
"""Wall seconds one input may take (a loaded CI machine included) before it counts as a hang."""

FUZZ = settings(max_examples=80, deadline=None, derandomize=True, database=None,
                phases=(Phase.explicit, Phase.generate, Phase.shrink),
                suppress_health_check=(HealthCheck.too_slow, HealthCheck.data_too_large,
                                       HealthCheck.function_scoped_fixture))


class Hang(AssertionError):
    """An input took longer than :data:`HANG_S`."""


@contextmanager
def within(seconds: float = HANG_S):
    """Raise :class:`Hang` in the main thread if the block takes longer than ``seconds``."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def alarm(signum, frame):
        raise Hang(f"no answer within {seconds:g} s")

    old = signal.signal(signal.SIGALRM, alarm)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)


def clear_error(call: Callable[[], object], errors: type[BaseException] | tuple, names: str | tuple[str, ...]):
    """``call()``; None if it accepted its input, else the error, which must be one of ``errors``
    with a message naming one of ``names``. Anything else propagates and fails the test."""
    names = (names,) if isinstance(names, str) else names
    try:
        with within():
            call()
    except errors as e:
        text = str(e)
        assert any(n in text for n in names), f"{type(e).__name__} does not name {names}: {text}"
        assert "Traceback" not in text
        return e
    return None


TRICKY_TOKENS = ("", "0", "-1", "1e999", "-0", "nan", "NaN", "inf", "-inf", "1e-400", "0.5", "2",
                 "99999999999999999999", "*", ":", "[", "]", "{", "}", "\"", "'", "=", ",", "#",
                 "true", "\x00", "\u00e9", "\ufeff", "states", "actions", "T:", "O:", "R:", "identity",
                 "uniform", "reset", "\n", "\t")


@st.composite
def mutated(draw, text: str, tokens: tuple[str, ...] = TRICKY_TOKENS) -> str:
    """``text`` after one to three mutations: truncation, a line deleted, duplicated or swapped,
    a token replaced by a tricky or a random one, random characters inserted."""
    for _ in range(draw(st.integers(1, 3))):
        lines = text.split("\n")
        kind = draw(st.sampled_from(("truncate", "delete", "duplicate", "swap", "token", "insert")))
        if kind == "truncate" and text:
            text = text[:draw(st.integers(0, len(text) - 1))]
        elif kind == "delete" and lines:
            del lines[draw(st.integers(0, len(lines) - 1))]
            text = "\n".join(lines)
        elif kind == "duplicate" and lines:
            i = draw(st.integers(0, len(lines) - 1))
            lines.insert(i, lines[i])
            text = "\n".join(lines)
        elif kind == "swap" and len(lines) > 1:
            i, j = draw(st.integers(0, len(lines) - 1)), draw(st.integers(0, len(lines) - 1))
            lines[i], lines[j] = lines[j], lines[i]
            text = "\n".join(lines)
        elif kind == "token":
            words = text.split(" ")
            if words:
                i = draw(st.integers(0, len(words) - 1))
                words[i] = draw(st.sampled_from(tokens) | st.text(max_size=8))
                text = " ".join(words)
        else:
            at = draw(st.integers(0, len(text)))
            text = text[:at] + draw(st.text(max_size=12)) + text[at:]
    return text


@st.composite
def corrupted_bytes(draw, data: bytes) -> bytes:
    """``data`` truncated, or with bytes flipped, overwritten, inserted or deleted."""
    kind = draw(st.sampled_from(("truncate", "flip", "overwrite", "insert", "delete")))
    n = len(data)
    if kind == "truncate":
        return data[:draw(st.integers(0, max(0, n - 1)))]
    at = draw(st.integers(0, max(0, n - 1)))
    if kind == "flip":
        out = bytearray(data)
        for _ in range(draw(st.integers(1, 8))):
            i = draw(st.integers(0, max(0, n - 1)))
            if out:
                out[i] ^= 1 << draw(st.integers(0, 7))
        return bytes(out)
    if kind == "overwrite":
        chunk = draw(st.binary(min_size=1, max_size=64))
        return data[:at] + chunk + data[at + len(chunk):]
    if kind == "insert":
        return data[:at] + draw(st.binary(min_size=1, max_size=64)) + data[at:]
    return data[:at] + data[at + draw(st.integers(1, 64)):]
