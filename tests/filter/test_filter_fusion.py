"""Feature state (eq. 1) and belief fusion (eq. 2): hand-computed cases and errors."""

from __future__ import annotations

import numpy as np
import pytest

from layers.filter.fusion import FeatureState, Fusion, FusionError, InconsistentFeatures, fuse

FEATURES = {"location": ["table", "bar"], "holding": ["held", "empty"]}


def test_two_features_by_hand():
    fu = Fusion.from_names(FEATURES, {
        "at_table_held": {"location": ["table"], "holding": ["held"]},
        "at_table_empty": {"location": ["table"], "holding": ["empty"]},
        "at_bar": {"location": ["bar"]},  # holding unspecified: any
    })
    p_loc, p_hold = np.array([0.7, 0.3]), np.array([0.8, 0.2])
    # [0.7*0.8, 0.7*0.2, 0.3*(0.8+0.2)]: the states partition the product, already normalised
    np.testing.assert_allclose(fuse(fu, [p_loc, p_hold]), [0.56, 0.14, 0.3])
    fs = FeatureState(fu.features, fu.categories, (p_loc, p_hold))
    np.testing.assert_allclose(fuse(fu, fs), [0.56, 0.14, 0.3])
    assert fs["holding"] == {"held": 0.8, "empty": 0.2}


def test_overlapping_states_are_normalised():
    fu = Fusion.from_names(FEATURES, {
        "serving": {"location": ["table"], "holding": ["held"]},
        "free": {"location": ["table", "bar"], "holding": ["empty"]},
    })
    # unnormalised [0.7*0.8, 1.0*0.2] = [0.56, 0.2]; the bar-and-held mass 0.24 belongs to no state
    np.testing.assert_allclose(fuse(fu, [np.array([0.7, 0.3]), np.array([0.8, 0.2])]), [0.56 / 0.76, 0.2 / 0.76])


def test_inconsistent_feature_state_names_the_features():
    fu = Fusion.from_names(FEATURES, {"at_bar_held": {"location": ["bar"], "holding": ["held"]},
                                      "at_bar_empty": {"location": ["bar"], "holding": ["empty"]}})
    with pytest.raises(InconsistentFeatures, match=r"'location' rules out 2 of 2 states"):
        fuse(fu, [np.array([1.0, 0.0]), np.array([0.5, 0.5])])
    try:
        fuse(fu, [np.array([1.0, 0.0]), np.array([1.0, 0.0])])
    except InconsistentFeatures as exc:
        assert exc.ruled_out == {"location": 2, "holding": 1}


def test_state_model_errors():
    with pytest.raises(FusionError, match=r"\[s\]: category 'tabel' is not a category of feature 'location'; "
                                          r"did you mean 'table'\?"):
        Fusion.from_names(FEATURES, {"s": {"location": ["tabel"]}})
    with pytest.raises(FusionError, match=r"\[s\]: unknown feature 'holdng'; did you mean 'holding'\?"):
        Fusion.from_names(FEATURES, {"s": {"holdng": ["held"]}})
    with pytest.raises(FusionError, match=r"\[b\]: includes no category of feature 'holding'"):
        Fusion(("location", "holding"), (("table", "bar"), ("held", "empty")), ("a", "b"),
               (np.ones((2, 2), dtype=bool), np.array([[True, False], [False, False]])))
    with pytest.raises(FusionError, match=r"\[location\]: membership has shape \(2, 3\)"):
        Fusion(("location",), (("table", "bar"),), ("a", "b"), (np.ones((2, 3), dtype=bool),))


def test_feature_state_errors():
    fu = Fusion.from_names(FEATURES, {"any": {}})
    with pytest.raises(FusionError, match=r"feature state \[holding\]: not a distribution .* sum 0.9"):
        FeatureState(fu.features, fu.categories, (np.array([0.5, 0.5]), np.array([0.5, 0.4])))
    with pytest.raises(FusionError, match=r"feature 'holding': 3 probabilities, expected 2"):
        fuse(fu, [np.array([0.5, 0.5]), np.array([0.5, 0.4, 0.1])])
    other = FeatureState(("location",), (("table", "bar"),), (np.array([0.5, 0.5]),))
    with pytest.raises(FusionError, match=r"differ from the state model's \['location', 'holding'\]"):
        fuse(fu, other)
    with pytest.raises(KeyError, match=r"no feature 'locaton'; did you mean 'location'\?"):
        FeatureState(fu.features, fu.categories, (np.array([0.5, 0.5]), np.array([1.0, 0.0])))["locaton"]
