"""Fast informed bound (upper) and blind policies (lower): hand-computed, published, properties."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tests.conftest import tiger_model
from layers.pomdp import cassandra
from layers.pomdp.anytime import Stop
from layers.pomdp.bounds import blind_policy, fast_informed_bound, fib_backup
from layers.pomdp.mdp import qmdp
from layers.pomdp.model import Pomdp
from tests.pomdp.test_mdp import chain, random_model

TIGER_OPTIMUM = 19.3711  # SARSOP, converged, at the uniform belief (pomdp-benchmarks/REFERENCE.md)
# FIB on tiger, worked out by hand. Listening keeps the state, so its FIB backup equals the MDP's:
# alpha_l(s) = -1 + 0.95 max_a' alpha_a'(s). Opening resets uniformly and hears uniformly, so
# sum_o max_a' sum_s' (1/2)(1/2) alpha_a'(s') = max_a' mean(alpha_a') =: m, and
# alpha_open(s) = R_open(s) + 0.95 m. Guessing (and then checking) that the best vector in each
# state is the correct door, alpha_l(left) = -1 + 0.95 (10 + 0.95 m) = 8.5 + 0.9025 m, and by
# symmetry m = mean(alpha_l) (since mean(alpha_open) = -45 + 0.95 m is smaller), so
# m = 8.5 / 0.0975 = 87.1795 = alpha_l(s) for both s; alpha_open-right = (10 + 0.95 m, -100 + 0.95 m)
# = (92.82, -17.18); check: in 'left', 92.82 > 87.18 > -17.18, as guessed.
FIB_M = 8.5 / 0.0975
FIB_TIGER = np.array([[FIB_M, FIB_M], [-100 + 0.95 * FIB_M, 10 + 0.95 * FIB_M], [10 + 0.95 * FIB_M, -100 + 0.95 * FIB_M]])
# Blind on tiger by hand: always listening earns -1 forever: -1 / 0.05 = -20 in both states.
# Always opening left: mean(alpha) = -45 + 0.95 mean(alpha) -> mean = -900, so
# alpha = (-100 + 0.95 (-900), 10 + 0.95 (-900)) = (-955, -845); opening right is its mirror image.
BLIND_TIGER = np.array([[-20.0, -20.0], [-955.0, -845.0], [-845.0, -955.0]])

GRID = np.stack([np.linspace(0, 1, 101), 1 - np.linspace(0, 1, 101)], axis=1)


def test_tiger_fib_by_hand():
    p = fast_informed_bound(tiger_model(), Stop(precision=1e-9))
    np.testing.assert_allclose(p.vectors, FIB_TIGER, atol=1e-6)
    assert np.all(p.vectors >= FIB_TIGER - 1e-12)  # started from QMDP above it, it stays above
    np.testing.assert_array_equal(p.actions, [0, 1, 2])
    assert p.meta["solver"] == "fib" and p.meta["bound"] == "upper" and p.meta["converged"]
    assert p.meta["iterations"] > 1 and p.meta["qmdp_iterations"] >= 1


def test_tiger_blind_by_hand():
    p = blind_policy(tiger_model(), Stop(precision=1e-9))
    np.testing.assert_allclose(p.vectors, BLIND_TIGER, atol=1e-6)
    assert np.all(p.vectors <= BLIND_TIGER + 1e-12)  # started below, it stays below
    assert p.meta["solver"] == "blind" and p.meta["bound"] == "lower" and p.meta["converged"]


def test_tiger_bounds_bracket_the_published_optimum():
    m = tiger_model()
    q, f, b = qmdp(m), fast_informed_bound(m), blind_policy(m)
    u = np.array([0.5, 0.5])
    assert q.value(u) >= f.value(u) >= TIGER_OPTIMUM >= b.value(u)
    assert np.all(f.values(GRID) <= q.values(GRID) + 1e-9)
    assert np.all(b.values(GRID) <= f.values(GRID))


def test_one_state_is_exact():
    # one state: every policy is blind and fully informed; V* = max_a R[a] / (1 - γ) = 3 / 0.2 = 15
    m = Pomdp(
        states=("only",), actions=("a", "b"), observations=("x", "y"), T=np.ones((2, 1, 1)),
        Z=np.full((2, 1, 2), 0.5), R=np.array([[3.0], [-1.0]]), discount=0.8, initial=np.ones(1),
    )
    for p in (qmdp(m, Stop(precision=1e-9)), fast_informed_bound(m, Stop(precision=1e-9)),
              blind_policy(m, Stop(precision=1e-9))):
        assert p.value(np.ones(1)) == pytest.approx(15.0, abs=1e-9)


def test_dense_and_sparse_agree():
    for m in (tiger_model(), random_model(11, 7, 3, 3, 0.9)):
        for solve in (fast_informed_bound, blind_policy):
            d, s = solve(m, Stop(precision=1e-9)), solve(m.to_sparse(), Stop(precision=1e-9))
            np.testing.assert_allclose(s.vectors, d.vectors, rtol=0, atol=1e-10)
            assert s.meta["iterations"] == d.meta["iterations"]


def test_fib_blocks_give_the_same_backup(monkeypatch):
    m = random_model(5, 6, 3, 5, 0.9)
    alpha = np.random.default_rng(0).normal(size=(3, 6))
    whole = fib_backup(m, alpha)
    monkeypatch.setattr("layers.pomdp.bounds.BLOCK_ELEMENTS", 6 * 3 * 2)  # two observations per block
    np.testing.assert_allclose(fib_backup(m, alpha), whole, rtol=0, atol=1e-12)


def test_early_stops_keep_the_bounds_valid():
    m = tiger_model()
    f = fast_informed_bound(m, Stop(time_limit_s=0.0))
    b = blind_policy(m, Stop(max_iterations=5))
    assert not f.meta["converged"] and not b.meta["converged"] and b.meta["iterations"] == 5
    assert np.all(f.vectors >= FIB_TIGER - 1e-9) and np.all(b.vectors <= BLIND_TIGER + 1e-9)
    assert f.value(m.initial) >= TIGER_OPTIMUM >= b.value(m.initial)


def test_fib_progress_continues_the_qmdp_count():
    seen: list[int] = []
    p = fast_informed_bound(tiger_model(), Stop(precision=1e-3, progress=lambda k, r, t: seen.append(k)))
    assert seen == list(range(1, p.meta["qmdp_iterations"] + p.meta["iterations"] + 1))


def test_undiscounted_needs_a_horizon_and_gives_k_step_bounds():
    m = tiger_model(1.0)
    with pytest.raises(ValueError, match=r"fast_informed_bound: model 'tiger' has discount 1.*expected max_iterations"):
        fast_informed_bound(m)
    with pytest.raises(ValueError, match=r"blind_policy: model 'tiger' has discount 1.*expected max_iterations"):
        blind_policy(m)
    # two steps from 0. FIB: listen -1 + max_a' R[a'](s) = 9; open R + max_a' mean R[a'] = R - 1.
    # Blind: listen -2; open-left R + mean R[open-left] = R - 45.
    f = fast_informed_bound(m, Stop(max_iterations=2))
    np.testing.assert_allclose(f.vectors, [[9, 9], [-101, 9], [9, -101]])
    b = blind_policy(m, Stop(max_iterations=2))
    np.testing.assert_allclose(b.vectors, [[-2, -2], [-145, -35], [-35, -145]])
    assert f.meta["bound"] == b.meta["bound"] == "none" and f.meta["horizon"] == b.meta["horizon"] == 2


def lookahead(m: Pomdp, B: np.ndarray, depth: int) -> np.ndarray:
    """Optimal `depth`-step value (terminal value 0) of each belief in B (N, S), by full tree search."""
    if depth == 0:
        return np.zeros(len(B))
    best = np.full(len(B), -np.inf)
    for a in range(m.n_actions):
        joint = (B @ m.trans(a))[:, :, None] * m.obs_dense(a)[None]  # (N, S', O)
        p = joint.sum(axis=1)  # (N, O)
        safe = np.where(p > 0, p, 1.0)
        children = np.moveaxis(joint / safe[:, None, :], 1, 2).reshape(-1, m.n_states)
        future = lookahead(m, children, depth - 1).reshape(p.shape)
        best = np.maximum(best, B @ m.R[a] + m.discount * (p * future).sum(axis=1))
    return best


@settings(max_examples=30, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1), nS=st.integers(1, 4), nA=st.integers(1, 3), nO=st.integers(1, 3),
    discount=st.sampled_from([0.0, 0.2, 0.4, 0.5]),
)
def test_bounds_bracket_the_optimum_on_random_models(seed, nS, nA, nO, discount):
    # V* lies within the depth-d lookahead value plus γ^d R_min / (1-γ) and plus γ^d R_max / (1-γ).
    m = random_model(seed, nS, nA, nO, discount)
    B = np.random.default_rng(seed).dirichlet(np.ones(nS), size=8)
    q, f, b = (solve(m, Stop(precision=1e-9)) for solve in (qmdp, fast_informed_bound, blind_policy))
    vq, vf, vb = q.values(B), f.values(B), b.values(B)
    assert np.all(vq >= vf - 1e-9) and np.all(vf >= vb - 1e-9)
    depth = 5
    tail = discount**depth / (1 - discount)
    V = lookahead(m, B, depth)
    assert np.all(vf >= V + tail * m.R.min() - 1e-8)
    assert np.all(vb <= V + tail * m.R.max() + 1e-8)


def test_on_shared_benchmarks(benchmarks):
    # best SARSOP lower bounds at the initial belief (REFERENCE.md); all but Hallway converged
    sarsop_lower = {
        "tiger.95.POMDP": 19.3711, "4x3.95.POMDP": 1.88988, "cheese.95.POMDP": 3.48525,
        "shuttle.95.POMDP": 32.889, "network.pomdp": 293.185, "Hallway.pomdp": 0.994172,
    }
    for name, lower in sarsop_lower.items():
        m = cassandra.read(benchmarks / name)
        q, f, b = qmdp(m), fast_informed_bound(m), blind_policy(m)
        b0 = m.initial
        assert f.value(b0) <= q.value(b0) + 1e-9, name
        assert b.value(b0) <= lower <= f.value(b0), name
        assert math.isfinite(f.value(b0))
