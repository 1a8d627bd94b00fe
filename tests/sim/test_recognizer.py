"""Calibrated recognisers: distributions, calibration (ECE < 0.05), confidence following the conditions."""

import numpy as np
import pytest

from sim.recognizer import (Accuracy, CalibratedRecognizer, RecognizerError, activity_recognizer,
                            expected_calibration_error, speech_recognizer)


def _run(rec, features, rng):
    n = len(features)
    true = rng.choice(len(rec.labels), n, p=rec.prior)
    post = rec.recognize_many(true, features, rng)
    hits = np.zeros_like(post)
    hits[np.arange(n), true] = 1.0
    return true, post, hits


@pytest.mark.parametrize("make, lo, hi", [(speech_recognizer, (0.3, 0.0), (6.0, 1.0)),
                                          (activity_recognizer, (0.0, 0.0), (2.5, 1.0))])
def test_calibrated_over_all_hypotheses_and_top_one(make, lo, hi):
    rng = np.random.default_rng(7)
    rec = make()
    features = rng.uniform(lo, hi, size=(40000, 2))
    true, post, hits = _run(rec, features, rng)
    assert np.allclose(post.sum(axis=1), 1.0)
    assert expected_calibration_error(post, hits) < 0.05
    top = post.argmax(axis=1)
    assert expected_calibration_error(post.max(axis=1), top == true) < 0.05
    # the confidences spread over the range, so the calibration test means something
    counts = np.histogram(post.max(axis=1), bins=10, range=(0, 1))[0]
    assert (counts[3:] > 500).all()


def test_confidence_drops_with_distance_and_noise():
    rng = np.random.default_rng(1)
    rec = speech_recognizer()
    near = rec.recognize_many(np.full(5000, 1), np.tile([0.8, 0.1], (5000, 1)), rng)
    far = rec.recognize_many(np.full(5000, 1), np.tile([4.0, 0.8], (5000, 1)), rng)
    assert near.max(axis=1).mean() > far.max(axis=1).mean() + 0.3
    assert near[:, 1].mean() > 0.8


def test_miscalibrated_reports_are_detected():
    rng = np.random.default_rng(2)
    rec = speech_recognizer()
    true, post, hits = _run(rec, rng.uniform((0.3, 0.0), (6.0, 1.0), size=(20000, 2)), rng)
    sharp = post ** 3 / (post ** 3).sum(axis=1, keepdims=True)     # over-confident
    assert expected_calibration_error(sharp.max(axis=1), sharp.argmax(axis=1) == true) > 0.05


def test_ece_hand_computed():
    # bin 0.8-0.9: probs 0.8, 0.8 with one hit -> |0.5 - 0.8| * 2/4; bin 0.2-0.3: 0.2, 0.2, no hit -> 0.2 * 2/4
    assert np.isclose(expected_calibration_error([0.8, 0.8, 0.2, 0.2], [1, 0, 0, 0]), 0.15 + 0.1)


def test_nbest_dict_sums_to_one_and_is_sorted():
    rng = np.random.default_rng(0)
    rec = speech_recognizer(n_best=3)
    out = rec.recognize("a", [1.0, 0.3], rng)
    assert len(out) == 3 and np.isclose(sum(out.values()), 1.0)
    assert list(out.values()) == sorted(out.values(), reverse=True)
    assert "silence" in speech_recognizer().labels


def test_errors_name_the_problem():
    with pytest.raises(RecognizerError, match="unknown label 'wnat'; did you mean 'want'"):
        speech_recognizer().recognize("wnat", [1.0, 0.0], np.random.default_rng(0))
    with pytest.raises(RecognizerError, match="label 'y' is confusable with nothing"):
        CalibratedRecognizer(("x", "y"), np.array([[0.0, 1.0], [0.0, 0.0]]), Accuracy(0.0, ()))
    with pytest.raises(RecognizerError, match="features have 1 columns, expected 2"):
        Accuracy(0.0, (1.0, 1.0)).draw(np.zeros((3, 1)), np.random.default_rng(0))


from hypothesis import given, settings, strategies as st  # noqa: E402


@settings(max_examples=100, deadline=None)
@given(st.integers(0, 5), st.floats(0.0, 1.0), st.integers(0, 2 ** 31))
def test_posterior_is_a_distribution_and_favours_the_heard_label_when_accurate(h, q, seed):
    rec = speech_recognizer()
    post = rec.posterior(np.array([h]), np.array([q]))[0]
    assert np.all(post >= 0) and np.isclose(post.sum(), 1.0)
    if q > 0.5:
        assert post.argmax() == h
    out = rec.nbest(post)
    assert np.isclose(sum(out.values()), 1.0) and set(out) <= set(rec.labels)
