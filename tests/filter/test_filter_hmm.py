"""Dialogue and activity HMMs (seed 001, eq. 5): a hand-computed case, predict and errors."""

from __future__ import annotations

import numpy as np
import pytest

from layers.filter.hmm import Hmm, HmmError, ImpossibleMeasurement, likelihood, predict, update

# T[u, s, s']: after 'ask' the human tends to 'wants'; 'idle' changes little
T = np.array([
    [[0.9, 0.1], [0.2, 0.8]],   # idle
    [[0.5, 0.5], [0.6, 0.4]],   # ask
])
# O[m, s] = P(m | s): 'yes' is likely when the human wants something
O = np.array([[0.7, 0.1], [0.3, 0.9]])


def _dialogue(**changes) -> Hmm:
    kw = dict(name="dialogue", states=("wants", "no_need"), robot_acts=("idle", "ask"),
              human_acts=("yes", "silence"), T=T, O=O)
    kw.update(changes)
    return Hmm(**kw)


def test_two_state_update_by_hand():
    h = _dialogue()
    f = np.array([0.5, 0.5])
    # prediction after idle: [0.5*0.9 + 0.5*0.2, 0.5*0.1 + 0.5*0.8] = [0.55, 0.45]
    np.testing.assert_allclose(predict(h, f, 0), [0.55, 0.45])
    # P(m) = (0.6 yes, 0.4 silence): likelihood [0.6*0.7 + 0.4*0.3, 0.6*0.1 + 0.4*0.9] = [0.54, 0.42]
    np.testing.assert_allclose(likelihood(h, np.array([0.6, 0.4])), [0.54, 0.42])
    # f' ∝ [0.55*0.54, 0.45*0.42] = [0.297, 0.189], / 0.486
    np.testing.assert_allclose(update(h, f, 0, np.array([0.6, 0.4])), [0.297 / 0.486, 0.189 / 0.486])
    # after 'ask' from [0.2, 0.8]: prediction [0.1 + 0.48, 0.1 + 0.32] = [0.58, 0.42]; a sure 'yes'
    # gives [0.58*0.7, 0.42*0.1] / 0.448
    np.testing.assert_allclose(update(h, np.array([0.2, 0.8]), 1, np.array([1.0, 0.0])),
                               [0.406 / 0.448, 0.042 / 0.448])


def test_the_activity_filter_is_the_same_class():
    a = Hmm(name="activity", states=("sitting", "waving", "leaving"), robot_acts=("idle", "approach"),
            human_acts=("sitting", "waving", "leaving"),
            T=np.stack([np.eye(3) * 0.8 + 0.2 / 3, np.eye(3)]), O=np.eye(3) * 0.7 + 0.1,
            initial=np.array([1.0, 0.0, 0.0]))
    assert a.idle_index == 0 and a.index("human_acts", "waving") == 1
    f = update(a, a.initial, a.idle_index, np.array([0.0, 1.0, 0.0]))
    # prediction [0.8 + 0.2/3, 0.2/3, 0.2/3]; likelihood of 'waving' [0.1, 0.8, 0.1]
    pred = np.array([0.8 + 0.2 / 3, 0.2 / 3, 0.2 / 3])
    np.testing.assert_allclose(f, pred * [0.1, 0.8, 0.1] / (pred @ [0.1, 0.8, 0.1]))


def test_impossible_measurement_is_raised_not_nan():
    h = _dialogue(O=np.array([[1.0, 0.0], [0.0, 1.0]]),
                  T=np.stack([np.eye(2), np.eye(2)]))
    with pytest.raises(ImpossibleMeasurement, match=r"dialogue: measurement has likelihood 0 for every state "
                                                     r"reachable after robot act 'ask'; the measurement is rejected"):
        update(h, np.array([1.0, 0.0]), 1, np.array([0.0, 1.0]))


def test_model_errors_name_the_array_and_the_names():
    with pytest.raises(HmmError, match=r"dialogue HMM: T row for robot act 'ask', state 'no_need' sums to 0.9"):
        _dialogue(T=np.array([[[0.9, 0.1], [0.2, 0.8]], [[0.5, 0.5], [0.5, 0.4]]]))
    with pytest.raises(HmmError, match=r"O column \(over human acts\) for state 'wants' sums to 1.1"):
        _dialogue(O=np.array([[0.8, 0.1], [0.3, 0.9]]))
    with pytest.raises(HmmError, match=r"T has shape \(2, 2\), expected \(U, S, S'\) = \(2, 2, 2\)"):
        _dialogue(T=np.eye(2))
    with pytest.raises(HmmError, match=r"lack the idle act 'idle'; did you mean 'idel'\?"):
        _dialogue(robot_acts=("idel", "ask"))
    with pytest.raises(HmmError, match=r"negative or non-finite"):
        _dialogue(O=np.array([[1.2, 0.1], [-0.2, 0.9]]))
    with pytest.raises(HmmError, match=r"human act 'yes' appears twice"):
        _dialogue(human_acts=("yes", "yes"))
    with pytest.raises(HmmError, match=r"initial must be a distribution over the 2 states"):
        _dialogue(initial=np.array([0.5, 0.6]))


def test_input_errors():
    h = _dialogue()
    with pytest.raises(HmmError, match=r"measurement has shape \(3,\), expected \(2,\)"):
        update(h, h.initial, 0, np.array([0.2, 0.3, 0.5]))
    with pytest.raises(HmmError, match=r"robot act index 2, expected 0..1"):
        predict(h, h.initial, 2)
    with pytest.raises(HmmError, match=r"unknown robot act 'aks'; did you mean 'ask'\?"):
        h.index("robot_acts", "aks")
