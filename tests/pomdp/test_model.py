"""The model validates once, with messages naming the array, the index and the names."""

from __future__ import annotations

import numpy as np
import pytest

from tests.conftest import tiger_model
from layers.pomdp.model import ModelError, Pomdp, dense_stack


def _tiger_arrays():
    m = tiger_model()
    return dict(states=m.states, actions=m.actions, observations=m.observations,
                T=m.T.copy(), Z=m.Z.copy(), R=m.R.copy(), discount=0.95, initial=m.initial.copy())


def test_dense_and_sparse_hold_the_same_numbers():
    m = tiger_model()
    s = m.to_sparse()
    assert s.sparse and not m.sparse
    np.testing.assert_array_equal(dense_stack(s, "T"), m.T)
    np.testing.assert_array_equal(dense_stack(s, "Z"), m.Z)
    np.testing.assert_array_equal(s.to_dense().T, m.T)
    assert s.nnz() == m.nnz() == {"T": 10, "O": 12, "R": 6}


def test_row_that_does_not_sum_to_one_is_named():
    kw = _tiger_arrays()
    kw["T"][0, 1] = [0.1, 0.8]
    with pytest.raises(ModelError, match=r"T: row for action 'listen', state 'tiger-right' sums to 0.9, expected 1"):
        Pomdp(**kw)


def test_negative_probability_is_named():
    kw = _tiger_arrays()
    kw["Z"][2, 0] = [1.5, -0.5]
    with pytest.raises(ModelError, match=r"O\[open-right, tiger-left, 1\]: negative probability -0.5"):
        Pomdp(**kw)


def test_shape_and_discount_and_reward_checks():
    kw = _tiger_arrays()
    with pytest.raises(ModelError, match=r"T: shape \(2, 2, 2\), expected \(3, 2, 2\)"):
        Pomdp(**{**kw, "T": kw["T"][:2]})
    with pytest.raises(ModelError, match=r"discount: 1.5, expected a number in \[0, 1\]"):
        Pomdp(**{**kw, "discount": 1.5})
    R = kw["R"].copy()
    R[1, 0] = np.nan
    with pytest.raises(ModelError, match=r"R\[open-left, tiger-left\]: nan is not finite"):
        Pomdp(**{**kw, "R": R})
    with pytest.raises(ModelError, match=r"initial belief: must be finite, non-negative and sum to 1 \(sums to 0.9\)"):
        Pomdp(**{**kw, "initial": np.array([0.5, 0.4])})
    with pytest.raises(ModelError, match=r"states: name 'a' appears twice"):
        Pomdp(**{**kw, "states": ("a", "a")})


def test_sparse_stack_is_checked_per_action():
    kw = _tiger_arrays()
    import scipy.sparse as sp

    T = [sp.csr_array(t) for t in kw["T"]]
    Z = [sp.csr_array(z) for z in kw["Z"]]
    T[2] = sp.csr_array(np.array([[0.5, 0.5], [0.5, 0.6]]))
    with pytest.raises(ModelError, match=r"row for action 'open-right', state 'tiger-right' sums to 1.1"):
        Pomdp(**{**kw, "T": tuple(T), "Z": tuple(Z)})


def test_unknown_name_suggests_the_closest():
    m = tiger_model()
    assert m.index("action", "open-left") == 1
    with pytest.raises(ModelError, match=r"unknown action 'opn-left'; did you mean 'open-left'\?"):
        m.index("action", "opn-left")


def test_fingerprint_ignores_storage_and_sees_every_number():
    from layers.pomdp.model import fingerprint

    m = tiger_model()
    assert fingerprint(m) == fingerprint(m.to_sparse())
    assert fingerprint(m) != fingerprint(tiger_model(discount=0.9))
    R = m.R.copy()
    R[0, 0] = -1.0000001
    assert fingerprint(m) != fingerprint(m.replace(R=R))
