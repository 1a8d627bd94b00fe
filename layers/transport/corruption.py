"""Malformed payloads for fault injection: every corruption of a valid message is invalid.

:func:`corrupt` takes the JSON bytes of a valid message and returns bytes that its receivers
must reject (:func:`layers.transport.codec.decode` raises :class:`~layers.transport.codec.DecodeError`),
in one of the ways a broken or hostile publisher produces them (:data:`CORRUPTIONS`):

- ``truncated``: the JSON cut off part-way (at least one byte is removed);
- ``wrong_type``: one field's value replaced by a value of another JSON type;
- ``nan``: a number replaced by ``NaN``, ``Infinity`` or ``1e999`` (not JSON, or out of range);
- ``unnormalised``: a probability distribution scaled so that it no longer sums to 1 (for a
  message without one, a negative ``stamp_ns``);
- ``huge``: the message with an extra field holding :data:`HUGE_BYTES` of text (unknown
  fields are refused, whatever their size);
- ``not_json``: random bytes that are not UTF-8 JSON at all.

Pure: bytes and a ``numpy.random.Generator`` in, bytes out.
"""

from __future__ import annotations

import json
from typing import Any

import numpy as np

CORRUPTIONS = ("truncated", "wrong_type", "nan", "unnormalised", "huge", "not_json")
HUGE_BYTES = 1 << 20
"""Size of the text a ``huge`` corruption adds (1 MiB)."""

_NUMBERS = ("NaN", "Infinity", "-Infinity", "1e999")


def corrupt(data: bytes, rng: np.random.Generator, how: str | None = None) -> tuple[str, bytes]:
    """``(how, bad bytes)``: ``data`` (a valid message's JSON object) corrupted by ``how``, one of
    :data:`CORRUPTIONS` (drawn with ``rng`` if None)."""
    if how is None:
        how = CORRUPTIONS[int(rng.integers(len(CORRUPTIONS)))]
    if how not in CORRUPTIONS:
        raise ValueError(f"corruption '{how}': expected one of {', '.join(CORRUPTIONS)}")
    try:
        obj = json.loads(data)
    except (ValueError, UnicodeDecodeError):
        obj = None
    if not isinstance(obj, dict) or not obj:
        how = "truncated" if len(data) > 1 else "not_json"
    if how == "truncated":
        cut = int(rng.integers(0, max(1, len(data) - 1)))
        return how, bytes(data[:cut])
    if how == "not_json":
        n = int(rng.integers(1, 64))
        return how, b"\xff" + rng.integers(0, 256, n, dtype=np.uint8).tobytes()
    if how == "huge":
        return how, _dump({**obj, "padding": "x" * HUGE_BYTES})
    if how == "wrong_type":
        field = _pick(rng, sorted(obj))
        return how, _dump({**obj, field: _other_type(obj[field], rng)})
    if how == "nan":
        return how, _with_bad_number(obj, rng)
    return how, _unnormalised(obj, rng)


def _dump(obj: Any) -> bytes:
    return json.dumps(obj, separators=(",", ":")).encode()


def _pick(rng: np.random.Generator, items: list) -> Any:
    return items[int(rng.integers(len(items)))]


def _other_type(value: Any, rng: np.random.Generator) -> Any:
    """A JSON value of a type other than ``value``'s (a bool is not a number here)."""
    choices: list[Any] = ["corrupt", [1, "x"], {"bad": None}, None]
    if isinstance(value, bool):
        choices = ["corrupt", 12345, [1], None]
    elif isinstance(value, str):
        choices = [12345, [1, "x"], {"bad": None}, None, True]
    elif isinstance(value, (list, dict)):
        choices = ["corrupt", 12345, None, True]
    elif value is None:
        choices = ["corrupt", 12345, [1], True]
    elif isinstance(value, (int, float)):
        choices = ["corrupt", [1, "x"], {"bad": None}, None]
    return _pick(rng, choices)


def _number_paths(obj: Any, path: tuple = ()) -> list[tuple]:
    """Paths (keys and indexes) to every number in ``obj`` (bools are not numbers)."""
    if isinstance(obj, bool):
        return []
    if isinstance(obj, (int, float)):
        return [path]
    if isinstance(obj, dict):
        return [p for k, v in obj.items() for p in _number_paths(v, path + (k,))]
    if isinstance(obj, list):
        return [p for i, v in enumerate(obj) for p in _number_paths(v, path + (i,))]
    return []


_MARK = "__layers_bad_number__"


def _with_bad_number(obj: dict, rng: np.random.Generator) -> bytes:
    """One number of ``obj`` written as NaN, Infinity or 1e999 (``stamp_ns`` exists in every message)."""
    paths = _number_paths(obj) or [("stamp_ns",)]
    path = _pick(rng, paths)
    target = obj = json.loads(json.dumps(obj))
    for step in path[:-1]:
        target = target[step]
    target[path[-1]] = _MARK
    return _dump(obj).replace(f'"{_MARK}"'.encode(), _pick(rng, list(_NUMBERS)).encode(), 1)


def _unnormalised(obj: dict, rng: np.random.Generator) -> bytes:
    """A distribution of ``obj`` (a ``probs`` list, or a dict of probabilities) scaled away from 1."""
    obj = json.loads(json.dumps(obj))
    factor = float(rng.choice([0.5, 1.5, 2.0, 10.0]))
    dists = _distributions(obj)
    if not dists:
        obj["stamp_ns"] = -1 - int(rng.integers(1_000_000))
        return _dump(obj)
    holder, key = _pick(rng, dists)
    values = holder[key]
    if isinstance(values, list):
        holder[key] = [v * factor for v in values] if sum(values) > 0 else [v + 0.5 for v in values]
    else:
        holder[key] = {k: v * factor for k, v in values.items()} if sum(values.values()) > 0 else \
            {k: v + 0.5 for k, v in values.items()}
    return _dump(obj)


def _distributions(obj: Any) -> list[tuple[Any, Any]]:
    """``(container, key)`` of every ``probs`` list and every feature's distribution (the dicts
    of a ``features`` object) in ``obj``."""
    out = []
    if isinstance(obj, dict):
        for k, v in obj.items():
            if k == "probs" and isinstance(v, list) and v and all(_is_prob(x) for x in v):
                out.append((obj, k))
            elif k == "features" and isinstance(v, dict):
                out += [(v, f) for f, d in v.items() if isinstance(d, dict) and d and all(_is_prob(x) for x in d.values())]
            else:
                out += _distributions(v)
    elif isinstance(obj, list):
        for v in obj:
            out += _distributions(v)
    return out


def _is_prob(x: Any) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and 0.0 <= x <= 1.0
