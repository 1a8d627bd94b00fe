"""Zenoh-style key expressions in pure Python (for :class:`MemoryBus` and the registry).

A key is ``/``-separated non-empty chunks. In a key expression ``*`` matches exactly one chunk
and ``**`` matches any number of chunks, including none (Zenoh's key-expression language, minus
the sub-chunk ``$*`` wildcard, which the project does not use).

- ``includes(a, b)``: every key matched by ``b`` is matched by ``a``;
- ``intersects(a, b)``: some key is matched by both (for a concrete ``b``: ``a`` matches ``b``).
"""

from __future__ import annotations

import functools

_FORBIDDEN = set("#?$ ")


class KeyExprError(ValueError):
    """A malformed key expression; the message names it and the problem."""


def check(key: str) -> str:
    """Return ``key`` if it is a well-formed key expression, else raise :class:`KeyExprError`."""
    if not isinstance(key, str) or not key:
        raise KeyExprError(f"key expression must be a non-empty string, got {key!r}")
    if key.startswith("/") or key.endswith("/"):
        raise KeyExprError(f"key expression '{key}' must not start or end with '/'")
    bad = sorted(_FORBIDDEN & set(key))
    if bad:
        raise KeyExprError(f"key expression '{key}' contains forbidden characters {bad}")
    chunks = key.split("/")
    for i, chunk in enumerate(chunks):
        if not chunk:
            raise KeyExprError(f"key expression '{key}' has an empty chunk ('//')")
        if "*" in chunk and chunk not in ("*", "**"):
            raise KeyExprError(f"key expression '{key}': chunk '{chunk}' mixes '*' with text")
        if chunk == "**" and i + 1 < len(chunks) and chunks[i + 1] == "**":
            raise KeyExprError(f"key expression '{key}': '**/**' is not canonical; write '**'")
    return key


def check_chunk(chunk: str, what: str) -> str:
    """Return ``chunk`` if it can stand as one chunk of a concrete key (a process name, a fault
    id), else raise :class:`KeyExprError` naming ``what``: no ``/``, no ``*``, none of ``#?$``
    or spaces, and not starting with ``@`` (Zenoh's verbatim chunks, which no wildcard matches:
    a subscriber on ``faults/effect/*/*`` would never see ``faults/effect/sim/@x``)."""
    if (not isinstance(chunk, str) or not chunk or "/" in chunk or "*" in chunk or chunk.startswith("@")
            or _FORBIDDEN & set(chunk)):
        raise KeyExprError(f"{what} {chunk!r} must be one key chunk: no '/', '*', '#', '?', '$' or spaces, "
                           "not starting with '@'")
    return chunk


def is_concrete(key: str) -> bool:
    """True if ``key`` has no wildcard (it names one resource)."""
    return "*" not in key


def includes(a: str, b: str) -> bool:
    """Every key matched by ``b`` is matched by ``a``."""
    return _includes(tuple(a.split("/")), tuple(b.split("/")))


def intersects(a: str, b: str) -> bool:
    """Some key is matched by both ``a`` and ``b``."""
    return _intersects(tuple(a.split("/")), tuple(b.split("/")))


@functools.lru_cache(maxsize=4096)
def _includes(a: tuple[str, ...], b: tuple[str, ...]) -> bool:
    if not a:
        return not b
    head, rest = a[0], a[1:]
    if head == "**":
        return _includes(rest, b) or (bool(b) and _includes(a, b[1:]))
    if not b or b[0] == "**":
        return False
    if head == "*":
        return _includes(rest, b[1:])
    return b[0] == head and _includes(rest, b[1:])


@functools.lru_cache(maxsize=4096)
def _intersects(a: tuple[str, ...], b: tuple[str, ...]) -> bool:
    if not a or not b:
        return all(c == "**" for c in a + b)
    if a[0] == "**":
        return _intersects(a[1:], b) or _intersects(a, b[1:])
    if b[0] == "**":
        return _intersects(a, b[1:]) or _intersects(a[1:], b)
    if a[0] == "*" or b[0] == "*" or a[0] == b[0]:
        return _intersects(a[1:], b[1:])
    return False
