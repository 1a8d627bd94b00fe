"""The "did you mean" of every error message that names something unknown (one helper for all).

``suggest("wiat", ["wait", "counter"])`` is ``"; did you mean 'wait'?"``: appended to an error
that says what was expected, as Gymnasium's and our kb errors do; empty when nothing is close.
"""

from __future__ import annotations

import difflib
from typing import Iterable


def suggest(name: object, choices: Iterable[object], cutoff: float = 0.6) -> str:
    """A ``; did you mean 'x'?`` suffix naming the closest of ``choices`` to ``name``, or ``""``."""
    close = difflib.get_close_matches(str(name), [str(c) for c in choices], n=1, cutoff=cutoff)
    return f"; did you mean '{close[0]}'?" if close else ""
