"""Semantic checks of every message, run on construction and on decode."""

from __future__ import annotations

import math

import msgspec
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from layers.transport import foxglove as fx
from layers.transport import messages as m

COV = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))


def test_every_type_has_a_sample(samples):
    assert set(samples) == set(m.ALL_TYPES) | set(fx.SCHEMAS)


def test_messages_are_frozen(samples):
    with pytest.raises(AttributeError):
        samples[m.Belief].stamp_ns = 3


@pytest.mark.parametrize(
    "build, match",
    [
        (lambda: m.Belief(stamp_ns=0, states=("a", "b"), probs=(0.5, 0.6)), r"Belief\.probs: must sum to 1 \(sum is 1\.1"),
        (lambda: m.Belief(stamp_ns=0, states=("a", "b"), probs=(1.2, -0.2)), r"Belief\.probs: must be non-negative \('b': -0\.2"),
        (lambda: m.Belief(stamp_ns=0, states=("a",), probs=(math.nan,)), r"Belief\.probs: must be finite"),
        (lambda: m.Belief(stamp_ns=0, states=("a", "b"), probs=(1.0,)), r"Belief\.probs: must have one probability per entry of states"),
        (lambda: m.Belief(stamp_ns=0, states=(), probs=()), r"Belief\.states: must not be empty"),
        (lambda: m.Belief(stamp_ns=0, states=("a", "a"), probs=(0.5, 0.5)), r"Belief\.states: must not repeat a name \('a'"),
        (lambda: m.Belief(stamp_ns=-1, states=("a",), probs=(1.0,)), r"Belief\.stamp_ns: must be >= 0"),
        (lambda: m.Clock(stamp_ns=1.5), r"Clock\.stamp_ns: must be an integer number of nanoseconds"),
        (lambda: m.Speech(stamp_ns=0, utterances=("tea",), probs=(1.0,)), r"Speech\.utterances: must include 'silence'"),
        (lambda: m.Activity(stamp_ns=0, activities=("wave", "idle"), probs=(0.5, 0.4)), r"Activity\.probs: must sum to 1"),
        (lambda: m.Localization(stamp_ns=0, x_m=math.inf, y_m=0, yaw_rad=0, covariance=COV), r"Localization\.x_m: must be finite"),
        (lambda: m.Localization(stamp_ns=0, x_m=0, y_m=0, yaw_rad=0, covariance=((1, 0.5, 0), (0, 1, 0), (0, 0, 1))),
         r"Localization\.covariance: must be symmetric"),
        (lambda: m.Localization(stamp_ns=0, x_m=0, y_m=0, yaw_rad=0, covariance=((1, 2, 0), (2, 1, 0), (0, 0, 1))),
         r"Localization\.covariance: must be positive semi-definite \(smallest eigenvalue -1"),
        (lambda: m.Localization(stamp_ns=0, x_m=0, y_m=0, yaw_rad=0, covariance=((1, 0), (0, 1))),
         r"Localization\.covariance: must be 3x3 \(shape \(2, 2\)"),
        (lambda: m.ForceTorque(stamp_ns=0, force_n=(0, math.nan, 0), torque_nm=(0, 0, 0)), r"ForceTorque\.force_n: must be finite"),
        (lambda: m.SkillGoal(stamp_ns=0, goal_id="", skill="drive"), r"SkillGoal\.goal_id: must not be empty"),
        (lambda: m.SkillGoal(stamp_ns=0, goal_id="g", skill="drive", params={"x_m": math.nan}), r"SkillGoal\.params: must be finite \('x_m'"),
        (lambda: m.Features(stamp_ns=0, features={"loc": {"a": 0.3}}), r"Features\.features\['loc'\]: must sum to 1"),
        (lambda: m.Features(stamp_ns=0, features={"loc": {}}), r"Features\.features\['loc'\]: must not be empty"),
        (lambda: m.Decision(stamp_ns=0, action="a", value=math.nan, belief_stamp_ns=0), r"Decision\.value: must be finite"),
        (lambda: m.Executed(stamp_ns=0, action="a", start_ns=5, end_ns=4, outcome="failed"), r"Executed\.end_ns: must be >= start_ns \(4 < 5\)"),
        (lambda: m.Diagnostics(stamp_ns=0, process="p", received={"k": -1}), r"Diagnostics\.received: counts must be >= 0"),
        (lambda: m.Diagnostics(stamp_ns=0, process="p", latency_max_ns=-1), r"Diagnostics\.latency_max_ns: must be >= 0"),
        (lambda: m.SkillGoal(stamp_ns=0, goal_id="g", skill="s", timeout_ns=-5), r"SkillGoal\.timeout_ns: must be >= 0"),
        (lambda: m.Clock(stamp_ns=0, rate=-1.0), r"Clock\.rate: must be >= 0"),
    ],
)
def test_invalid_messages_name_type_field_and_problem(build, match):
    with pytest.raises(m.MessageError, match=match):
        build()


def test_covariance_psd_within_tolerance_is_accepted():
    # A rank-1 covariance (PSD, one zero eigenvalue) rounded to float is accepted.
    v = (0.6, 0.8, 0.0)
    cov = tuple(tuple(a * b for b in v) for a in v)
    loc = m.Localization(stamp_ns=0, x_m=0, y_m=0, yaw_rad=0, covariance=cov)
    assert loc.covariance[0][1] == pytest.approx(0.48)


def test_validate_rechecks_mutated_dicts():
    goal = m.SkillGoal(stamp_ns=0, goal_id="g", skill="drive", params={"x_m": 1.0})
    goal.params["x_m"] = math.inf
    with pytest.raises(m.MessageError, match=r"SkillGoal\.params: must be finite"):
        m.validate(goal)


def test_probability_sum_tolerance_is_1e_6():
    m.Belief(stamp_ns=0, states=("a", "b"), probs=(0.5, 0.5 + 0.9e-6))
    with pytest.raises(m.MessageError, match="must sum to 1"):
        m.Belief(stamp_ns=0, states=("a", "b"), probs=(0.5, 0.5 + 1.1e-6))


@given(st.lists(st.floats(min_value=0.0, max_value=1e6), min_size=1, max_size=20).filter(lambda w: sum(w) > 1e-9))
def test_normalised_weights_always_make_a_valid_belief(weights):
    total = math.fsum(weights)
    probs = tuple(w / total for w in weights)
    states = tuple(f"s{i}" for i in range(len(probs)))
    b = m.Belief(stamp_ns=0, states=states, probs=probs)
    assert msgspec.json.decode(msgspec.json.encode(b), type=m.Belief) == b


@settings(max_examples=300, deadline=None)
@given(st.lists(st.floats(-1.0, 1.0), min_size=9, max_size=9), st.floats(-12.0, 6.0), st.integers(1, 3),
       st.sampled_from((0.0, 1e-12, 1e-10, 1e-9, 2e-9)))
def test_the_fast_covariance_test_accepts_only_what_the_eigenvalue_test_accepts(entries, log_scale, rank, nudge):
    """Localization's pure-Python PSD test is a shortcut: what it accepts, numpy's must accept
    (rank-deficient, just outside the cone, tiny and huge scales)."""
    a = np.array(entries).reshape(3, 3)
    a[:, rank:] = 0.0
    c = a @ a.T * 10.0 ** log_scale - nudge * np.eye(3)
    rows = tuple(tuple(float(v) for v in r) for r in c)
    if m._clearly_psd(rows):
        m.Localization(stamp_ns=0, x_m=0.0, y_m=0.0, yaw_rad=0.0, covariance=rows)._check_covariance()
