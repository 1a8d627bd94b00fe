"""Belief update (seed 000, eq. 2): hand-computed cases and the distribution property."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from tests.conftest import tiger_model
from layers.pomdp.belief import observation_probability, update, update_batch
from layers.pomdp.model import ImpossibleObservation, Pomdp


def test_tiger_listen_twice_by_hand():
    m = tiger_model()
    b = update(m, m.initial, 0, 0)
    np.testing.assert_allclose(b, [0.85, 0.15])
    # second 'hear left': 0.85*0.85 / (0.85*0.85 + 0.15*0.15) = 0.7225 / 0.745
    b = update(m, b, 0, 0)
    np.testing.assert_allclose(b, [0.7225 / 0.745, 0.0225 / 0.745])
    np.testing.assert_allclose(observation_probability(m, m.initial, 0), [0.5, 0.5])


def test_opening_resets_whatever_was_heard():
    m = tiger_model()
    np.testing.assert_allclose(update(m, np.array([0.97, 0.03]), 1, 1), [0.5, 0.5])


def test_batch_matches_single_and_sparse_matches_dense():
    m = tiger_model()
    s = m.to_sparse()
    B = np.array([[0.5, 0.5], [0.9, 0.1], [0.2, 0.8]])
    acts = np.array([0, 0, 2])
    obs = np.array([1, 0, 1])
    expected = np.array([update(m, b, a, o) for b, a, o in zip(B, acts, obs)])
    np.testing.assert_allclose(update_batch(m, B, acts, obs), expected)
    np.testing.assert_allclose(update_batch(s, B, acts, obs), expected)
    np.testing.assert_allclose(update(s, B[1], 0, 0), expected[1])


def _certain_listener() -> Pomdp:
    m = tiger_model()
    Z = m.Z.copy()
    Z[0] = np.eye(2)
    return m.replace(Z=Z)


def test_impossible_observation_raises_instead_of_nan():
    m = _certain_listener()
    with pytest.raises(ImpossibleObservation, match=r"observation 'tiger-right' has probability 0 after action 'listen'"):
        update(m, np.array([1.0, 0.0]), 0, 1)
    with pytest.raises(ImpossibleObservation, match="tiger-right"):
        update_batch(m, np.array([[0.5, 0.5], [1.0, 0.0]]), 0, np.array([0, 1]))


@st.composite
def model_and_step(draw):
    nS = draw(st.integers(1, 5))
    nA = draw(st.integers(1, 3))
    nO = draw(st.integers(1, 4))
    pos = st.floats(0.0, 1.0, allow_nan=False)

    def stochastic(shape):
        x = draw(arrays(float, shape, elements=pos)) + 1e-3
        return x / x.sum(axis=-1, keepdims=True)

    m = Pomdp(
        states=tuple(f"s{i}" for i in range(nS)), actions=tuple(f"a{i}" for i in range(nA)),
        observations=tuple(f"o{i}" for i in range(nO)), T=stochastic((nA, nS, nS)),
        Z=stochastic((nA, nS, nO)), R=np.zeros((nA, nS)), discount=0.9, initial=np.full(nS, 1.0 / nS),
    )
    b = stochastic((nS,))
    return m, b, draw(st.integers(0, nA - 1)), draw(st.integers(0, nO - 1))


@settings(max_examples=200, deadline=None)
@given(model_and_step())
def test_any_valid_update_keeps_a_distribution(case):
    m, b, a, o = case
    for model in (m, m.to_sparse()):
        b2 = update(model, b, a, o)
        assert np.all(np.isfinite(b2)) and np.all(b2 >= 0)
        assert b2.sum() == pytest.approx(1.0, abs=1e-12)
