"""Every corruption of every valid message is rejected by the codec, with a DecodeError."""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from layers.transport import codec
from layers.transport.corruption import CORRUPTIONS, HUGE_BYTES, corrupt
from layers.transport.registry import STREAMS
from tests.transport.conftest import sample_messages

SAMPLES = list(sample_messages().values())


@settings(max_examples=300, deadline=None)
@given(index=st.integers(0, len(SAMPLES) - 1), seed=st.integers(0, 2**32 - 1),
       how=st.sampled_from((None,) + CORRUPTIONS))
def test_every_corruption_is_rejected(index, seed, how):
    msg = SAMPLES[index]
    kind, bad = corrupt(codec.encode(msg), np.random.default_rng(seed), how)
    assert kind in CORRUPTIONS
    with pytest.raises(codec.DecodeError):
        codec.decode(bad, type(msg))


def test_each_kind_does_what_it_says():
    rng = np.random.default_rng(1)
    speech = sample_messages()[next(t for t in sample_messages() if t.__name__ == "Speech")]
    data = codec.encode(speech)
    _, cut = corrupt(data, rng, "truncated")
    assert len(cut) < len(data) and data.startswith(cut)
    _, huge = corrupt(data, rng, "huge")
    assert len(huge) > HUGE_BYTES
    with pytest.raises(codec.DecodeError, match="unknown field"):
        codec.decode(huge, type(speech))
    _, scaled = corrupt(data, rng, "unnormalised")
    assert abs(sum(json.loads(scaled)["probs"]) - 1.0) > 0.1
    with pytest.raises(codec.DecodeError, match="must sum to 1"):
        codec.decode(scaled, type(speech))
    _, nan = corrupt(data, rng, "nan")
    assert any(t in nan for t in (b"NaN", b"Infinity", b"1e999"))


def test_a_huge_corruption_is_refused_by_the_size_bound_of_every_stream():
    """Its 1 MiB of padding exceeds every stream's bound: a receiver refuses it unread."""
    rng = np.random.default_rng(2)
    for stream in STREAMS:
        _, huge = corrupt(codec.encode(sample_messages()[stream.kind]), rng, "huge")
        assert len(huge) > HUGE_BYTES > stream.max_bytes
        with pytest.raises(codec.DecodeError, match=r"\$: payload too large \(\d+ bytes > \d+, the bound of its stream\)"):
            codec.decode(huge, stream.kind, stream.max_bytes)


def test_an_unknown_corruption_is_named():
    with pytest.raises(ValueError, match="corruption 'garble': expected one of truncated"):
        corrupt(b"{}", np.random.default_rng(0), "garble")
