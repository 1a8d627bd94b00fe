"""JSON codec: round trips, one DecodeError naming type/field/problem, and JSON Schemas."""

from __future__ import annotations

import json
import math

import jsonschema
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

from layers.transport import foxglove as fx
from layers.transport import messages as m
from layers.transport.codec import DecodeError, EncodeError, decode, encode, json_schema

BELIEF = b'{"stamp_ns":1,"states":["a","b"],"probs":[0.5,0.5]}'


def test_round_trip_every_type(samples):
    for kind, msg in samples.items():
        data = encode(msg)
        assert isinstance(data, bytes)
        assert decode(data, kind) == msg


def test_encoding_is_plain_json_with_units_in_names(samples):
    loc = json.loads(encode(samples[m.Localization]))
    assert loc["stamp_ns"] == 50_000_000 and loc["yaw_rad"] == 0.3
    assert loc["covariance"][0] == [0.04, 0.01, 0.0]


@pytest.mark.parametrize(
    "data, kind, match",
    [
        (b"not json", m.Belief, r"^Belief\.\$: invalid JSON \(JSON is malformed"),
        (b"", m.Clock, r"^Clock\.\$: invalid JSON"),
        (b'{"stamp_ns":1,"states":["a"],"probs":[NaN]}', m.Belief, r"^Belief\.\$: invalid JSON"),
        (b'{"stamp_ns":1,"states":["a"],"probs":[1e999]}', m.Belief, r"^Belief\.probs\[0\]: Number out of range"),
        (b'{"stamp_ns":1,"states":["a"],"probs":["NaN"]}', m.Belief, r"^Belief\.probs\[0\]: Expected `float`, got `str`"),
        (b'{"stamp_ns":1,"states":["a"],"probs":[1],"extra":2}', m.Belief, r"^Belief\.extra: unknown field"),
        (b'{"stamp_ns":1,"states":["a"]}', m.Belief, r"^Belief\.probs: missing required field"),
        (b'[1, 2]', m.Belief, r"^Belief\.\$: Expected `object`, got `array`"),
        (b'{"stamp_ns":1,"states":["a","b"],"probs":[0.7,0.7]}', m.Belief, r"^Belief\.probs: must sum to 1 \(sum is 1\.4"),
        (b'{"stamp_ns":1,"states":["a","b"],"probs":[1.5,-0.5]}', m.Belief, r"^Belief\.probs: must be non-negative"),
        (b'{"stamp_ns":0,"x_m":0,"y_m":0,"yaw_rad":0,"covariance":[[1,0],[0,1]]}', m.Localization,
         r"^Localization\.covariance\[0\]: Expected `array` of length 3"),
        (b'{"stamp_ns":0,"x_m":0,"y_m":0,"yaw_rad":0,"covariance":[[1,0,0],[0,1,0],[0,0,-1]]}', m.Localization,
         r"^Localization\.covariance: must be positive semi-definite"),
        (b'{"stamp_ns":0,"goal_id":"g","skill":"s","state":"done"}', m.SkillStatus,
         r"^SkillStatus\.state: invalid enum value \(got 'done'\)"),
        (b'{"stamp_ns":1,"belief":{"stamp_ns":1,"states":["a"],"probs":[0.2]}}', m.DecideRequest,
         r"^DecideRequest\.belief\.probs: must sum to 1"),
        (b'{"stamp_ns":1.5}', m.Clock, r"^Clock\.stamp_ns: Expected `int`, got `float`"),
    ],
)
def test_decode_errors_name_type_field_and_problem(data, kind, match):
    with pytest.raises(DecodeError, match=match) as info:
        decode(data, kind)
    assert isinstance(info.value, ValueError)
    assert info.value.kind == kind.__name__
    assert info.value.reason.startswith(kind.__name__ + ".")
    assert "(" not in info.value.reason  # the counter key carries no values


def test_decode_accepts_memoryview_and_bytearray():
    assert decode(memoryview(BELIEF), m.Belief) == decode(bytearray(BELIEF), m.Belief)


def test_encode_refuses_what_receivers_would_reject():
    goal = m.SkillGoal(stamp_ns=0, goal_id="g", skill="drive", params={"x_m": 1.0})
    goal.params["x_m"] = math.nan  # mutated after construction: msgspec would write null
    with pytest.raises(EncodeError, match=r"cannot encode: SkillGoal\.params\[\.\.\.\]"):
        encode(goal)
    bad_state = m.SkillStatus(stamp_ns=0, goal_id="g", skill="drive", state="done")  # Literal not checked in Python
    with pytest.raises(EncodeError, match=r"SkillStatus\.state: invalid enum value"):
        encode(bad_state)


def test_encode_rejects_non_messages():
    with pytest.raises(TypeError, match="expected a message type"):
        encode({"stamp_ns": 1})
    with pytest.raises(TypeError, match="expected a message type"):
        decode(BELIEF, dict)


def test_schema_has_the_type_at_top_level(samples):
    schema = json_schema(m.Localization)
    assert schema["title"] == "Localization" and schema["type"] == "object"
    assert schema["additionalProperties"] is False
    assert set(schema["required"]) == {"stamp_ns", "x_m", "y_m", "yaw_rad", "covariance"}
    cov = schema["properties"]["covariance"]
    assert cov["minItems"] == cov["maxItems"] == 3
    assert json_schema(m.DecideRequest)["$defs"]["Belief"]["title"] == "Belief"


def test_every_encoded_sample_validates_against_its_schema(samples):
    for kind, msg in samples.items():
        schema = json_schema(kind)
        jsonschema.Draft202012Validator.check_schema(schema)
        jsonschema.validate(json.loads(encode(msg)), schema, cls=jsonschema.Draft202012Validator)


def test_schema_rejects_wrong_field_types():
    schema = json_schema(m.Belief)
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate({"stamp_ns": 1, "states": ["a"], "probs": ["x"]}, schema)
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate({"stamp_ns": 1, "states": ["a"], "probs": [1.0], "extra": 1}, schema)


json_values = st.recursive(
    st.none() | st.booleans() | st.integers(-10**20, 10**20) | st.floats(allow_nan=False, allow_infinity=False)
    | st.text(max_size=5),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=8), inner, max_size=4),
    max_leaves=12,
)


@settings(max_examples=60, deadline=None)
@given(st.sampled_from(m.ALL_TYPES + tuple(fx.SCHEMAS)), st.binary(max_size=64))
def test_random_bytes_only_ever_raise_decode_error(kind, data):
    try:
        decode(data, kind)
    except DecodeError:
        pass


@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.sampled_from(m.ALL_TYPES + tuple(fx.SCHEMAS)), st.data())
def test_random_json_decodes_to_a_valid_message_or_a_decode_error(samples, kind, data):
    # Start from a valid sample's fields and perturb one of them with arbitrary JSON.
    obj = json.loads(encode(samples[kind]))
    field = data.draw(st.sampled_from(sorted(obj) + ["unexpected"]))
    obj[field] = data.draw(json_values)
    try:
        msg = decode(json.dumps(obj).encode(), kind)
    except DecodeError as e:
        assert e.kind == kind.__name__
    else:
        assert decode(encode(msg), kind) == msg  # whatever is accepted is valid and re-encodable
