"""Monte-Carlo evaluation: closed-form returns on tiger, seeding, dense = sparse, traces, errors."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from tests.conftest import tiger_model
from layers.pomdp import cassandra
from layers.pomdp.belief import update
from layers.pomdp.model import ModelError, Pomdp
from layers.pomdp.policy import AlphaPolicy
from layers.pomdp.simulate import Evaluation, RowSampler, SimulationError, _start, _update, evaluate, trace

LISTEN, OPEN_LEFT, OPEN_RIGHT = 0, 1, 2


class Constant:
    """Always the same action, whatever the belief."""

    def __init__(self, a: int) -> None:
        self.a = a

    def act(self, B: np.ndarray) -> np.ndarray:
        return np.full(B.shape[0], self.a, dtype=np.int64)


def threshold_policy() -> AlphaPolicy:
    """Listen unless fairly sure: V = max(listen 0, open-right 30 b_L - 20, open-left 30 b_R - 20)."""
    return AlphaPolicy([[0.0, 0.0], [-20.0, 10.0], [10.0, -20.0]], [LISTEN, OPEN_LEFT, OPEN_RIGHT])


def discounted(value: float, horizon: int, discount: float = 0.95) -> float:
    return value * (1 - discount**horizon) / (1 - discount)


def test_always_open_left_matches_its_closed_form_within_the_ci():
    # every step: the tiger is left or right with probability 1/2 -> 0.5 * -100 + 0.5 * 10 = -45
    m = tiger_model()
    exact = discounted(-45.0, 20)
    small = evaluate(m, Constant(OPEN_LEFT), runs=1000, horizon=20, rng=np.random.default_rng(3))
    big = evaluate(m, Constant(OPEN_LEFT), runs=16000, horizon=20, rng=np.random.default_rng(4))
    for e in (small, big):
        assert abs(e.mean - exact) <= e.ci95
        assert (e.runs, e.horizon, e.discount) in {(1000, 20, 0.95), (16000, 20, 0.95)}
    assert big.ci95 < small.ci95
    assert big.ci95 == pytest.approx(small.ci95 / 4, rel=0.1)  # 1/sqrt(N): 16x runs, 1/4 the width
    assert big.ci95 == pytest.approx(1.96 * big.std / np.sqrt(16000), rel=1e-3)  # Student's t at n = 16000


def test_the_interval_uses_student_s_t():
    """At 5 runs the normal 1.96 is 29 % too narrow: t(0.975, 4) = 2.776 (published tables)."""
    from layers.pomdp.simulate import ci95
    x = np.array([1.0, 2.0, 3.0, 4.0, 5.0])
    assert ci95(x) == pytest.approx(2.7764451 * x.std(ddof=1) / np.sqrt(5), rel=1e-6)
    assert ci95([3.0]) == 0.0


def test_always_listen_returns_exactly_the_discounted_cost():
    m = tiger_model()
    e = evaluate(m, Constant(LISTEN), runs=50, horizon=30, rng=np.random.default_rng(0))
    assert e.mean == pytest.approx(-sum(0.95**t for t in range(30)), abs=1e-12)
    assert e.std == pytest.approx(0.0, abs=1e-12) and e.ci95 == pytest.approx(0.0, abs=1e-12)


def test_one_step_return_is_the_sample_mean_of_the_first_reward():
    # horizon 1: G = R[open-left, s0] with s0 uniform, so the mean is -100 p + 10 (1 - p)
    m = tiger_model()
    e = evaluate(m, Constant(OPEN_LEFT), runs=2000, horizon=1, rng=np.random.default_rng(5))
    p_left = (10.0 - e.mean) / 110.0
    assert p_left * 2000 == pytest.approx(round(p_left * 2000), abs=1e-6)  # a whole number of runs
    assert abs(e.mean - -45.0) <= e.ci95


def test_same_seed_same_result_and_another_seed_differs():
    m = tiger_model()
    first = evaluate(m, threshold_policy(), runs=500, horizon=40, rng=np.random.default_rng(11))
    again = evaluate(m, threshold_policy(), runs=500, horizon=40, rng=np.random.default_rng(11))
    other = evaluate(m, threshold_policy(), runs=500, horizon=40, rng=np.random.default_rng(12))
    assert first == again
    assert first.mean != other.mean
    assert isinstance(first, Evaluation) and "500 runs × 40 steps" in str(first)


def test_dense_and_sparse_models_give_identical_results():
    m = tiger_model()
    s = m.to_sparse()
    for policy in (threshold_policy(), Constant(OPEN_RIGHT)):
        a = evaluate(m, policy, runs=400, horizon=30, rng=np.random.default_rng(7))
        b = evaluate(s, policy, runs=400, horizon=30, rng=np.random.default_rng(7))
        assert a == b
    ta = trace(m, threshold_policy(), horizon=25, rng=np.random.default_rng(8))
    tb = trace(s, threshold_policy(), horizon=25, rng=np.random.default_rng(8))
    assert [(x.state, x.action, x.observation) for x in ta] == [(x.state, x.action, x.observation) for x in tb]


def test_a_listening_policy_beats_opening_blindly():
    m = tiger_model()
    smart = evaluate(m, threshold_policy(), runs=2000, horizon=50, rng=np.random.default_rng(1))
    blind = evaluate(m, Constant(OPEN_LEFT), runs=2000, horizon=50, rng=np.random.default_rng(1))
    assert smart.mean - smart.ci95 > blind.mean + blind.ci95


def random_model(n_s: int, n_a: int, n_o: int, rng: np.random.Generator) -> Pomdp:
    """A random model with some zero transitions and observations."""
    T = rng.random((n_a, n_s, n_s)) * (rng.random((n_a, n_s, n_s)) < 0.4)
    T[:, np.arange(n_s), np.arange(n_s)] += 0.1
    Z = rng.random((n_a, n_s, n_o)) * (rng.random((n_a, n_s, n_o)) < 0.6)
    Z[:, :, 0] += 0.05
    return Pomdp(
        states=[f"s{i}" for i in range(n_s)], actions=[f"a{i}" for i in range(n_a)],
        observations=[f"o{i}" for i in range(n_o)], T=T / T.sum(2, keepdims=True),
        Z=Z / Z.sum(2, keepdims=True), R=rng.normal(size=(n_a, n_s)), discount=0.9,
        initial=rng.dirichlet(np.ones(n_s)), name="random",
    )


@pytest.mark.parametrize("support", [1, 12])  # 1 of 12 states: the sparse model keeps csr beliefs
def test_dense_and_sparse_agree_on_a_random_model(support):
    rng = np.random.default_rng(2)
    m = random_model(12, 3, 4, rng)
    m = m.replace(initial=np.r_[rng.dirichlet(np.ones(support)), np.zeros(12 - support)])
    assert isinstance(_start(m.to_sparse(), 2), sp.csr_array) == (support == 1)
    policy = AlphaPolicy(rng.normal(size=(6, 12)), rng.integers(0, 3, 6))
    a = evaluate(m, policy, runs=300, horizon=25, rng=np.random.default_rng(9))
    b = evaluate(m.to_sparse(), policy, runs=300, horizon=25, rng=np.random.default_rng(9))
    assert a.mean == pytest.approx(b.mean, abs=1e-9) and a.std == pytest.approx(b.std, abs=1e-9)
    ta = trace(m, policy, horizon=25, rng=np.random.default_rng(10))
    tb = trace(m.to_sparse(), policy, horizon=25, rng=np.random.default_rng(10))
    assert [(x.state, x.action, x.observation) for x in ta] == [(x.state, x.action, x.observation) for x in tb]
    for x, y in zip(ta, tb):
        np.testing.assert_allclose(x.belief, y.belief, atol=1e-12)
        np.testing.assert_allclose(x.belief.sum(), 1.0)
    for prev, x in zip(tb, tb[1:]):  # the sparse path is Bayes' rule too
        np.testing.assert_allclose(x.belief, update(m, prev.belief, prev.action, prev.observation), atol=1e-12)


def test_trace_follows_the_model_and_bayes_rule():
    m = tiger_model()
    steps = trace(m, threshold_policy(), horizon=30, rng=np.random.default_rng(6))
    assert len(steps) == 30 and [x.t for x in steps] == list(range(30))
    np.testing.assert_array_equal(steps[0].belief, m.initial)
    for here, nxt in zip(steps, steps[1:]):
        assert nxt.state == here.next_state
        assert here.reward == m.R[here.action, here.state]
        assert here.action == threshold_policy().action(here.belief)
        np.testing.assert_allclose(nxt.belief, update(m, here.belief, here.action, here.observation))
        if here.action == LISTEN:
            assert here.next_state == here.state  # listening does not move the tiger
    assert {x.action for x in steps} >= {LISTEN}


# -- the row sampler ------------------------------------------------------------------------
@settings(max_examples=60, deadline=None)
@given(
    arrays(np.float64, (4, 7), elements=st.sampled_from([0.0, 0.0, 0.1, 0.25, 1.0, 3.0, 1e-9])),
    arrays(np.float64, (30,), elements=st.floats(0.0, 1.0, exclude_max=True) | st.just(0.0) | st.just(1 - 2**-53)),
)
def test_dense_and_sparse_row_samplers_agree_and_never_pick_a_zero(weights, u):
    weights[:, 3] += 0.5  # every row has some mass
    P = weights / weights.sum(axis=1, keepdims=True)
    rows = np.arange(30) % 4
    dense = RowSampler(P).sample(rows, u)
    sparse = RowSampler(sp.csr_array(P)).sample(rows, u)
    np.testing.assert_array_equal(dense, sparse)
    assert np.all(P[rows, dense] > 0)


def test_row_sampler_frequencies_follow_the_row():
    P = np.array([[0.0, 0.2, 0.0, 0.5, 0.3], [1.0, 0.0, 0.0, 0.0, 0.0]])
    u = np.random.default_rng(0).random(40000)
    for sampler in (RowSampler(P), RowSampler(sp.csr_array(P))):
        counts = np.bincount(sampler.sample(np.zeros(40000, dtype=np.int64), u), minlength=5) / 40000
        np.testing.assert_allclose(counts, P[0], atol=0.01)
        assert np.all(sampler.sample(np.ones(10, dtype=np.int64), u[:10]) == 0)


# -- errors ---------------------------------------------------------------------------------
def test_bad_arguments_and_bad_policies_are_named():
    m, rng = tiger_model(), np.random.default_rng(0)
    with pytest.raises(ValueError, match=r"runs: 1, expected at least 2"):
        evaluate(m, Constant(0), runs=1, horizon=5, rng=rng)
    with pytest.raises(ValueError, match=r"horizon: 0, expected a whole number of steps >= 1"):
        evaluate(m, Constant(0), runs=5, horizon=0, rng=rng)
    with pytest.raises(SimulationError, match=r"step 0: policy returned action 3 for run 0; model 'tiger' has 3 actions"):
        evaluate(m, Constant(3), runs=5, horizon=5, rng=rng)

    class Scalar:
        def act(self, B):
            return np.int64(0)

    with pytest.raises(SimulationError, match=r"step 0: policy returned int64 of shape \(\), expected \(5,\) action indices"):
        evaluate(m, Scalar(), runs=5, horizon=5, rng=rng)
    with pytest.raises(ModelError, match=r"policy: vectors have 3 entries, the model has 2 states"):
        trace(m, AlphaPolicy([[0.0, 1.0, 2.0]], [0]), horizon=3, rng=rng)


def test_a_belief_that_lost_the_true_state_is_a_clear_error():
    m = tiger_model()
    revealing = m.replace(Z=np.stack([np.eye(2), np.full((2, 2), 0.5), np.full((2, 2), 0.5)]))
    B = np.array([[0.5, 0.5], [1.0, 0.0]])
    for model, beliefs in ((revealing, B), (revealing.to_sparse(), sp.csr_array(B))):
        with pytest.raises(SimulationError, match=r"step 3: observation 'tiger-right' has probability 0 .* zero belief"):
            _update(model, beliefs, np.array([LISTEN, LISTEN]), np.array([0, 1]), 3)


def test_hallway2_dense_and_sparse_agree(benchmarks):
    path = benchmarks / "Hallway2.pomdp"
    if not path.is_file():
        pytest.skip(f"shared benchmark {path} not found")
    m = cassandra.read(path)
    rng = np.random.default_rng(0)
    policy = AlphaPolicy(rng.normal(size=(20, m.n_states)), rng.integers(0, m.n_actions, 20))
    dense, sparse = m.to_dense(), m.to_sparse()
    a = evaluate(dense, policy, runs=200, horizon=30, rng=np.random.default_rng(1))
    b = evaluate(sparse, policy, runs=200, horizon=30, rng=np.random.default_rng(1))
    assert a.mean == pytest.approx(b.mean, abs=1e-9)
