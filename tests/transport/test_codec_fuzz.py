"""Fuzzing every message type's decoder (tests/fuzzing.py): a payload is a message or a
:class:`DecodeError` whose reason names the type and the field; what is accepted encodes again.

Seeds: one recorded payload of each type in recordings/reference-waiter.mcap (and a built one
for the types a run does not record), mutated as JSON (a field replaced by any JSON value,
removed, or added) and as bytes (truncated, flipped, inserted)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from hypothesis import given
from hypothesis import strategies as st

from layers.transport import codec, registry
from layers.transport.codec import DecodeError
from layers.transport.messages import ALL_TYPES, Belief, Control, ControlState, DecideRequest, FaultEvent
from layers.transport.recording import read_recording
from tests.fuzzing import FUZZ, clear_error, corrupted_bytes

REFERENCE = Path(__file__).resolve().parents[2] / "recordings" / "reference-waiter.mcap"


def _seeds() -> dict[type, bytes]:
    seeds: dict[type, bytes] = {}
    for _, key, data in read_recording(REFERENCE)[1]:
        seeds.setdefault(registry.type_for(key), data)
    belief = Belief(stamp_ns=5, states=("a", "b"), probs=(0.25, 0.75))
    seeds.setdefault(DecideRequest, codec.encode(DecideRequest(stamp_ns=5, belief=belief)))
    seeds.setdefault(FaultEvent, codec.encode(FaultEvent(stamp_ns=3, kind="drop", target="control/speech",
                                                         params={"id": "f1", "p": 0.5}, active=True)))
    seeds.setdefault(Control, codec.encode(Control(stamp_ns=0, command="step", count=3)))
    seeds.setdefault(ControlState, codec.encode(ControlState(stamp_ns=0, process="replay", state="paused",
                                                             detail={"position_ns": 5, "file": "x.mcap"})))
    return seeds


SEEDS = _seeds()
TYPES = sorted(set(ALL_TYPES) | {s.kind for s in registry.STREAMS} | {s.reply for s in registry.STREAMS if s.reply},
               key=lambda t: t.__name__)

JSON = st.recursive(
    st.none() | st.booleans() | st.integers(-2**70, 2**70) | st.floats(allow_nan=False, allow_infinity=False)
    | st.text(max_size=10),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=8), inner, max_size=4),
    max_leaves=12,
)


def _check(data: bytes, kind: type) -> None:
    def decode_and_encode():
        msg = codec.decode(data, kind)
        codec.encode(msg)        # what is accepted is a valid message: it encodes again
    e = clear_error(decode_and_encode, DecodeError, kind.__name__)
    if e is not None:
        assert e.reason.startswith(f"{kind.__name__}."), e.reason


def test_every_type_has_a_seed():
    assert [t.__name__ for t in TYPES if t not in SEEDS] == []


@pytest.mark.parametrize("kind", TYPES, ids=lambda t: t.__name__)
@FUZZ
@given(data=st.data())
def test_mutated_fields_give_a_message_or_a_clear_error(kind, data):
    obj = json.loads(SEEDS[kind])
    how = data.draw(st.sampled_from(("replace", "remove", "add", "nested")))
    field = data.draw(st.sampled_from(sorted(obj)))
    if how == "replace":
        obj[field] = data.draw(JSON)
    elif how == "remove":
        del obj[field]
    elif how == "add":
        obj[data.draw(st.text(max_size=8))] = data.draw(JSON)
    elif isinstance(obj[field], (list, dict)) and obj[field]:
        inner = obj[field]
        index = data.draw(st.sampled_from(sorted(inner) if isinstance(inner, dict) else range(len(inner))))
        inner[index] = data.draw(JSON | st.sampled_from((-1.0, 0.0, 1e308, -1e308, 5e-324, 1.0000001)))
    _check(json.dumps(obj).encode(), kind)


@pytest.mark.parametrize("kind", TYPES, ids=lambda t: t.__name__)
@FUZZ
@given(data=st.data())
def test_corrupted_bytes_give_a_clear_error(kind, data):
    _check(data.draw(corrupted_bytes(SEEDS[kind]) | st.binary(max_size=64) | JSON.map(lambda v: json.dumps(v).encode())),
           kind)


@pytest.mark.parametrize("text", ["NaN", "Infinity", "1e999", '{"stamp_ns": 1e999}', '{"stamp_ns": NaN}',
                                  "[" * 10000, '{"a":' * 10000, "\ufeff{}", '"\\ud800"'])
def test_hostile_json_gives_a_clear_error(text):
    for kind in TYPES:
        _check(text.encode(), kind)
