"""JSON encoding of messages, and the JSON Schema each MCAP channel carries.

The same bytes go over Zenoh and into MCAP (DESIGN.md, "Messages"). Decoding is where a
payload enters a process, so every failure there (bad JSON, unknown or missing field, wrong
type, NaN or infinity, a semantic check of :mod:`layers.transport.messages`) becomes one
:class:`DecodeError` naming the message type, the field and the problem.

JSON has no NaN: msgspec rejects the bare tokens ``NaN``/``Infinity`` as malformed JSON and
``1e999`` as out of range, and would *encode* a Python NaN as ``null``. :func:`encode` therefore
decodes what it has just encoded (unless ``check=False``), so a message that would be rejected
by its receivers is refused by its sender, with the same error.
"""

from __future__ import annotations

import functools
import json
import re
from typing import TypeVar

import msgspec

from layers.transport.messages import Message, MessageError

M = TypeVar("M", bound=Message)

_encoder = msgspec.json.Encoder()
_AT = re.compile(r"^(?P<problem>.*?)(?: - at `\$(?P<path>[^`]*)`)?$", re.DOTALL)
_NAMED = re.compile(r"^Object (?:contains )?(?P<problem>unknown field|missing required field) `(?P<field>[^`]*)`$")
_ENUM = re.compile(r"^Invalid enum value (?P<value>.*)$")


class DecodeError(ValueError):
    """A payload is not a valid message of type ``kind``.

    ``reason`` (``"{Type}.{field}: {problem}"``) is short and stable, for diagnostics counters;
    the message adds the offending values.
    """

    def __init__(self, kind: str, field: str, problem: str, detail: str = "") -> None:
        self.kind = kind
        self.field = field
        self.problem = problem
        self.detail = detail
        self.reason = f"{kind}.{field}: {problem}"
        super().__init__(self.reason + (f" ({detail})" if detail else ""))


class EncodeError(ValueError):
    """A message built in Python would not decode (wrong field type, NaN in a dict ...)."""

    def __init__(self, error: DecodeError) -> None:
        self.error = error
        super().__init__(f"cannot encode: {error}")


@functools.cache
def _decoder(kind: type[Message]) -> msgspec.json.Decoder:
    return msgspec.json.Decoder(kind)


def _check_kind(kind: type) -> None:
    if not (isinstance(kind, type) and issubclass(kind, Message)):
        raise TypeError(f"expected a message type (a subclass of Message), got {kind!r}")


def encode(msg: Message, *, check: bool = True) -> bytes:
    """The JSON bytes of ``msg``; with ``check``, refuse a message its receivers would reject."""
    _check_kind(type(msg))
    data = _encoder.encode(msg)
    if check:
        try:
            decode(data, type(msg))
        except DecodeError as e:
            raise EncodeError(e) from None
    return data


def decode(data: bytes | bytearray | memoryview, kind: type[M], max_bytes: int | None = None) -> M:
    """Decode and validate JSON ``data`` as a ``kind``; raise :class:`DecodeError` if invalid.

    With ``max_bytes`` (the bound of the payload's stream, :attr:`layers.transport.registry.Stream.max_bytes`),
    a payload longer than that is refused before it is parsed (reason ``{Type}.$: payload too
    large``; the message gives the size and the bound), so that an oversized payload costs its
    receiver nothing beyond its bytes."""
    _check_kind(kind)
    if max_bytes is not None and len(data) > max_bytes:
        raise too_large(kind, len(data), max_bytes)
    try:
        return _decoder(kind).decode(data)
    except msgspec.ValidationError as e:
        raise _validation_error(kind.__name__, e) from None
    except msgspec.DecodeError as e:
        raise DecodeError(kind.__name__, "$", "invalid JSON", str(e)) from None


def too_large(kind: type[Message], size: int, max_bytes: int) -> DecodeError:
    """The error of a ``kind`` payload of ``size`` bytes, over its stream's bound ``max_bytes``."""
    return DecodeError(kind.__name__, "$", "payload too large", f"{size} bytes > {max_bytes}, the bound of its stream")


def _validation_error(kind: str, e: msgspec.ValidationError) -> DecodeError:
    m = _AT.match(str(e))
    problem = m.group("problem") if m else str(e)
    path = (m.group("path") or "") if m else ""
    prefix = path.lstrip(".")
    cause = e.__cause__ or e.__context__
    if isinstance(cause, MessageError):
        field = f"{prefix}.{cause.field}" if prefix else cause.field
        return DecodeError(kind, field, cause.problem, cause.detail)
    named = _NAMED.match(problem)
    if named:
        field = f"{prefix}.{named.group('field')}" if prefix else named.group("field")
        return DecodeError(kind, field, named.group("problem"))
    enum = _ENUM.match(problem)
    if enum:
        return DecodeError(kind, prefix or "$", "invalid enum value", f"got {enum.group('value')}")
    return DecodeError(kind, prefix or "$", problem)


@functools.cache
def _schema_text(kind: type[Message]) -> str:
    raw = msgspec.json.schema(kind)
    defs = dict(raw.get("$defs", {}))
    top = defs.pop(kind.__name__)
    schema = {"$schema": "https://json-schema.org/draft/2020-12/schema", **top}
    if defs:
        schema["$defs"] = defs
    return json.dumps(schema, sort_keys=True)


def schema_name(kind: type[Message]) -> str:
    """The name of ``kind``'s schema in a recording: ``layers.NAME`` for ours, Foxglove's own
    name (``foxglove.SceneUpdate`` ...) for the types of :mod:`layers.transport.foxglove`, so that
    Foxglove shows those without setup."""
    _check_kind(kind)
    return getattr(kind, "SCHEMA", None) or f"layers.{kind.__name__}"


def json_schema(kind: type[Message]) -> dict:
    """The JSON Schema (draft 2020-12) of ``kind``, with the type itself at the top level.

    It states field names, types, enums and tuple lengths; the semantic checks (sums to 1,
    positive semi-definite ...) are beyond JSON Schema and live in the decoder.
    """
    _check_kind(kind)
    return json.loads(_schema_text(kind))
