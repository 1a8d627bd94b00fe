"""Holding filter: Gaussian load likelihoods, skill outcomes, slip, and its errors."""

from __future__ import annotations

import math

import numpy as np
import pytest

from layers.filter.hmm import ImpossibleMeasurement
from layers.filter.holding import HoldingError, HoldingModel, predict, update_skill, update_wrench


def test_wrench_update_by_hand():
    m = HoldingModel(cup_mass_kg=0.3, force_sigma_n=0.5)
    weight = 0.3 * 9.81
    # load exactly m g: held log-likelihood 0, empty -(m g)^2 / (2 σ^2)
    f = update_wrench(m, np.array([0.5, 0.5]), np.array([0.0, 0.0, -weight, 0.0, 0.0, 0.0]))
    held = 1.0 / (1.0 + math.exp(-weight**2 / (2 * 0.25)))
    np.testing.assert_allclose(f, [held, 1 - held])
    # half the weight: both equally likely, the prior is kept
    np.testing.assert_allclose(update_wrench(m, np.array([0.3, 0.7]), [0, 0, -weight / 2]), [0.3, 0.7])
    # a tare is subtracted from the load
    tared = HoldingModel(0.3, tare_n=1.0)
    np.testing.assert_allclose(update_wrench(tared, np.array([0.5, 0.5]), [0, 0, -1.0 - weight / 2, 0, 0, 0]),
                               [0.5, 0.5])


def test_far_off_load_still_gives_a_distribution():
    m = HoldingModel(0.3)
    for fz in (1e4, -1e4):
        f = update_wrench(m, np.array([1e-9, 1 - 1e-9]), [0.0, 0.0, fz])
        assert np.isfinite(f).all() and abs(f.sum() - 1) < 1e-15
    assert update_wrench(m, np.array([1e-9, 1 - 1e-9]), [0.0, 0.0, -1e4])[0] == 1.0


def test_slip_and_skill_outcomes_by_hand():
    m = HoldingModel(0.3, slip=0.01, pickup=0.001, attempt_success=0.5, reliability=0.9)
    np.testing.assert_allclose(predict(m, np.array([1.0, 0.0])), [0.99, 0.01])
    np.testing.assert_allclose(predict(m, np.array([0.0, 1.0])), [0.001, 0.999])
    # grasp from empty: held 0.5 after the attempt; 'succeeded' weighs 0.9 vs 0.1
    np.testing.assert_allclose(update_skill(m, np.array([0.0, 1.0]), "grasp", True), [0.9, 0.1])
    np.testing.assert_allclose(update_skill(m, np.array([0.0, 1.0]), "grasp", False), [0.1, 0.9])
    # place from held: empty 0.5 after the attempt; 'succeeded' is evidence for empty
    np.testing.assert_allclose(update_skill(m, np.array([1.0, 0.0]), "place", True), [0.1, 0.9])
    np.testing.assert_allclose(update_skill(m, np.array([1.0, 0.0]), "place", False), [0.9, 0.1])


def test_a_certain_contradiction_is_impossible():
    m = HoldingModel(0.3, slip=0.0, pickup=0.0, reliability=1.0)
    with pytest.raises(ImpossibleMeasurement, match=r"holding: the measurement has likelihood 0"):
        update_skill(m, np.array([1.0, 0.0]), "grasp", False)


def test_errors_name_the_field():
    with pytest.raises(HoldingError, match=r"force_sigma_n = 0.0, expected a finite number > 0"):
        HoldingModel(0.3, force_sigma_n=0.0)
    with pytest.raises(HoldingError, match=r"slip = 1.5, expected a probability"):
        HoldingModel(0.3, slip=1.5)
    with pytest.raises(HoldingError, match=r"reliability = 0.5, expected \(0.5, 1\]"):
        HoldingModel(0.3, reliability=0.5)
    m = HoldingModel(0.3)
    with pytest.raises(HoldingError, match=r"wrench has shape \(2,\)"):
        update_wrench(m, m.initial, [0.0, 1.0])
    with pytest.raises(HoldingError, match=r"skill 'grab', expected one of \('grasp', 'place'\)"):
        update_skill(m, m.initial, "grab", True)
