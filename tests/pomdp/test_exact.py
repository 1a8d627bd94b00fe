"""Exact value iteration by incremental pruning: hand-computed, published, properties."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tests.conftest import tiger_model
from layers.pomdp import cassandra, exact, policy_file
from layers.pomdp.anytime import Stop
from layers.pomdp.bounds import blind_policy, fast_informed_bound
from tests.pomdp.test_mdp import random_model

UNIFORM = np.array([0.5, 0.5])
TIGER_LB, TIGER_UB = 19.3711, 19.3721  # SARSOP's converged bounds at the uniform belief (REFERENCE.md)


def expectimax(m, b: np.ndarray, depth: int) -> float:
    """The optimal depth-step value by brute force over the whole tree, on unnormalised beliefs:
    W_t(b) = max_a [R[a]·b + γ Σ_o W_{t−1}((b T[a]) ⊙ Z[a][:, o])], W_0 = 0 (homogeneous in b)."""
    if depth == 0:
        return 0.0
    return max(
        float(m.R[a] @ b) + m.discount * sum(
            expectimax(m, (b @ m.T[a]) * m.Z[a][:, o], depth - 1) for o in range(m.n_observations)
        )
        for a in range(m.n_actions)
    )


def test_tiger_horizon_one_is_the_three_rewards():
    # One step from V_0 = {0}: Γ_a = {R[a]}, and each is best somewhere: open-right (10, -100) in
    # 'tiger-left', open-left (-100, 10) in 'tiger-right', listen (-1, -1) at the uniform belief,
    # where V_1 = max(-1, -45, -45) = -1.
    sol = exact.solve(tiger_model(), horizon=1)
    p = sol.policy
    order = np.argsort(p.actions)
    np.testing.assert_array_equal(p.actions[order], [0, 1, 2])
    np.testing.assert_allclose(p.vectors[order], tiger_model().R, atol=1e-12)
    assert sol.lower == pytest.approx(-1.0, abs=1e-12)
    assert -1.0 <= sol.upper <= -1.0 + 4 * 1e-9 * 110  # + what 2|O| prunes may lose: 2|O| ε, ε = 1e-9 * range
    assert p.meta["solver"] == "exact" and p.meta["bound"] == "none" and p.meta["horizon"] == 1
    assert p.meta["converged"] and p.meta["iterations"] == 1 and p.meta["vectors"] == 3


def test_tiger_horizon_two_by_hand():
    # Uniform belief: listening hears either roar with probability 1/2 and leaves (0.85, 0.15) or
    # its mirror image, where one step is worth max(-1, -83.5, -6.5) = -1; so listen is worth
    # -1 + 0.95 (-1) = -1.95, and opening -45 + 0.95 V_1(uniform) = -45.95. In 'tiger-left':
    # open-right then one step from uniform: 10 + 0.95 (-1) = 9.05 > listen, open-right: -1 + 9.5.
    p = exact.solve(tiger_model(), horizon=2).policy
    assert p.value(UNIFORM) == pytest.approx(-1.95, abs=1e-9)
    assert p.action(UNIFORM) == 0
    assert p.value(np.array([1.0, 0.0])) == pytest.approx(9.05, abs=1e-9)
    assert p.action(np.array([1.0, 0.0])) == 2


def test_tiger_95_converges_to_the_published_value():
    steps = []
    sol = exact.solve(tiger_model(), Stop(precision=1e-2, progress=lambda i, r, t, vectors: steps.append((i, vectors))))
    assert sol.policy.meta["converged"] and not sol.policy.meta["timed_out"]
    assert abs(sol.lower - TIGER_LB) < 1e-2
    assert sol.lower <= TIGER_UB + 1e-9 and sol.upper >= TIGER_LB - 1e-9
    assert sol.upper - sol.lower < 1e-2
    assert sol.policy.action(UNIFORM) == 0  # listen first
    assert [i for i, _ in steps] == list(range(1, sol.policy.meta["iterations"] + 1))
    assert steps[-1][1] == len(sol.policy)
    # where it stopped before the limits became a Stop (1396b43, precision=1e-2 as a keyword)
    assert sol.policy.meta["iterations"] == 163
    assert (sol.lower, sol.upper) == pytest.approx((19.361793237966324, 19.371544374891396), abs=1e-12)


def test_prune_keeps_the_useful_vectors_with_witnesses():
    V = np.array([[1.0, 0.0], [0.0, 1.0], [0.4, 0.4], [0.6, 0.6], [1.0, 0.0], [0.9, -0.1]])
    # (0.4, 0.4) is below max(b0, b1) >= 0.5 everywhere; (0.6, 0.6) beats it on 0.4 < b0 < 0.6;
    # the second (1, 0) is a duplicate; (0.9, -0.1) is dominated by (1, 0).
    idx, W = exact.prune(V, epsilon=1e-9)
    np.testing.assert_array_equal(idx, [0, 1, 3])
    np.testing.assert_allclose(W.sum(axis=1), 1.0)
    assert np.all(W >= 0)
    np.testing.assert_array_equal(np.argmax(W @ V[idx].T, axis=1), [0, 1, 2])  # each is best at its witness


def test_prune_epsilon():
    # (0.501, 0.501) is at most 0.001 better than max(b0, b1) (at the uniform belief)
    V = np.array([[1.0, 0.0], [0.0, 1.0], [0.501, 0.501]])
    assert exact.prune(V, epsilon=1e-2)[0].tolist() == [0, 1]
    assert exact.prune(V, epsilon=1e-4)[0].tolist() == [0, 1, 2]


def test_sup_norm_by_hand():
    F = np.array([[1.0, 0.0], [0.0, 1.0]])  # max(b0, b1), which is 0.5 at the uniform belief
    assert exact.sup_norm(F, np.array([[0.5, 0.5]])) == pytest.approx(0.5, abs=1e-9)  # at a vertex
    assert exact.sup_norm(F, np.array([[0.8, 0.8]])) == pytest.approx(0.3, abs=1e-9)  # at the middle
    assert exact.sup_difference(F, np.array([[2.0, 2.0]])) == 0.0
    assert exact.sup_norm(F, F) == 0.0


def test_a_batch_highs_fails_is_solved_one_row_at_a_time(monkeypatch):
    # against W = {0}, max_b b · phi is phi's largest entry, at its vertex: 2 at 'left', 3 at 'right'
    real = exact.linprog
    batches = []

    def fails_on_batches(c, **kw):
        batches.append(kw["A_eq"].shape[0])
        if kw["A_eq"].shape[0] > 1:
            return type("Failed", (), {"status": 4, "x": None})()
        return real(c, **kw)

    monkeypatch.setattr(exact, "linprog", fails_on_batches)
    delta, witnesses, solved = exact.advantages(np.array([[2.0, 0.0], [0.0, 3.0]]), np.zeros((1, 2)))
    assert batches == [2, 1, 1]
    np.testing.assert_allclose(delta, [2.0, 3.0], atol=1e-9)
    np.testing.assert_allclose(witnesses, np.eye(2), atol=1e-9)
    assert solved.tolist() == [True, True]


@settings(max_examples=12, deadline=None)
@given(seed=st.integers(0, 10_000), nS=st.integers(2, 3), depth=st.integers(1, 3), gamma=st.floats(0.5, 1.0))
def test_exact_equals_expectimax(seed, nS, depth, gamma):
    m = random_model(seed, nS, 2, 2, gamma)
    p = exact.solve(m, horizon=depth).policy
    B = np.vstack([np.eye(nS), np.random.default_rng(seed).dirichlet(np.ones(nS), 6)])
    want = np.array([expectimax(m, b, depth) for b in B])
    np.testing.assert_allclose(p.values(B), want, rtol=0, atol=1e-8)


@settings(max_examples=12, deadline=None)
@given(seed=st.integers(0, 10_000), nS=st.integers(2, 4))
def test_pruning_never_changes_the_value(seed, nS):
    m = random_model(seed, nS, 2, 2, 0.9)
    scale = float(m.R.max() - m.R.min()) * 10
    V_full = V = np.zeros((1, nS))
    for _ in range(3):  # 2, 8, 128 vectors unpruned
        V_full = exact.backup(m, V_full, epsilon=0.0, pruned=False)[0]
        V = exact.backup(m, V, epsilon=1e-9 * scale, scale=scale)[0]
    B = np.vstack([np.eye(nS), np.random.default_rng(seed).dirichlet(np.ones(nS), 200)])
    np.testing.assert_allclose((B @ V.T).max(axis=1), (B @ V_full.T).max(axis=1), rtol=0, atol=1e-9)
    # every kept vector is one of the full set's (same sums in the same order)
    assert np.all(np.min(np.abs(V[:, None, :] - V_full[None, :, :]).max(axis=2), axis=1) < 1e-12)
    assert len(V) <= len(V_full)


def horizon_bracket(m, H: int) -> tuple[float, float]:
    """V*(b0) lies in V_H(b0) + γ^H [min R, max R] / (1 − γ): H optimal steps, then any tail."""
    v = exact.solve(m, horizon=H).lower
    tail = m.discount**H / (1.0 - m.discount)
    return v + tail * m.R.min(), v + tail * m.R.max()


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_infinite_horizon_bounds_hold_on_random_models(seed):
    m = random_model(seed, 3, 2, 2, 0.5)
    sol = exact.solve(m, Stop(precision=1e-4))
    assert sol.policy.meta["converged"] and 0 <= sol.upper - sol.lower < 1e-4
    # above the blind policies, below the fast informed bound, and inside the finite-horizon bracket
    assert sol.lower >= blind_policy(m).value(m.initial) - 1e-6
    assert sol.upper <= fast_informed_bound(m).value(m.initial) + 1e-9
    lo, hi = horizon_bracket(m, 6)
    assert lo - 1e-9 <= sol.upper and sol.lower <= hi + 1e-9


def test_interrupt_returns_the_last_completed_iteration(monkeypatch):
    def stop(i, r, t, vectors):
        if i == 5:
            raise KeyboardInterrupt

    sol = exact.solve(tiger_model(), Stop(precision=1e-6, progress=stop))
    assert sol.policy.meta["interrupted"] and sol.policy.meta["iterations"] == 5
    assert not sol.policy.meta["converged"]
    assert sol.lower <= TIGER_UB and sol.upper >= TIGER_LB

    calls = {"n": 0}
    real = exact.advantages

    def flaky(P, W):
        calls["n"] += 1
        if calls["n"] == 30:
            raise KeyboardInterrupt
        return real(P, W)

    monkeypatch.setattr(exact, "advantages", flaky)
    sol = exact.solve(tiger_model(), Stop(precision=1e-6))
    assert sol.policy.meta["interrupted"] and sol.policy.meta["iterations"] >= 1
    assert sol.lower == pytest.approx(sol.policy.value(UNIFORM))
    assert sol.lower <= TIGER_UB and sol.upper >= TIGER_LB


def test_time_limit_zero_returns_the_blind_start():
    sol = exact.solve(tiger_model(), Stop(time_limit_s=0.0))
    assert sol.policy.meta["timed_out"] and sol.policy.meta["iterations"] == 0
    assert sol.lower == pytest.approx(-20.0, abs=1e-5)  # always listen: -1 / (1 - 0.95)
    assert TIGER_UB <= sol.upper <= fast_informed_bound(tiger_model()).value(UNIFORM) + 1e-5


def test_dense_and_sparse_agree(tmp_path):
    m = tiger_model()
    d, s = exact.solve(m, horizon=4), exact.solve(m.to_sparse(), horizon=4)
    np.testing.assert_allclose(s.policy.values(np.eye(2)), d.policy.values(np.eye(2)), atol=1e-12)
    assert s.lower == pytest.approx(d.lower, abs=1e-12)
    policy_file.save(d.policy, tmp_path / "p.npz", model=m)  # meta is saveable
    assert policy_file.load(tmp_path / "p.npz").meta["solver"] == "exact"


def test_a_bad_horizon_is_refused():  # (a bad precision or time limit: test_anytime, where a Stop is made)
    with pytest.raises(ValueError, match=r"exact: horizon 0, expected an integer >= 1 or None"):
        exact.solve(tiger_model(), horizon=0)


def test_undiscounted_needs_a_horizon():
    with pytest.raises(ValueError, match=r"model 'tiger' has discount 1.*expected horizon"):
        exact.solve(tiger_model(1.0))
    assert exact.solve(tiger_model(1.0), horizon=2).lower == pytest.approx(-2.0)  # listen twice


# -- the shared benchmark files (pomdp-benchmarks/REFERENCE.md: SARSOP's converged bounds) ---------
def test_cheese_95_converges(benchmarks):
    m = cassandra.read(benchmarks / "cheese.95.POMDP")
    sol = exact.solve(m, Stop(precision=1e-2))
    assert sol.policy.meta["converged"]
    assert abs(sol.lower - 3.48525) < 1e-2
    assert sol.lower <= 3.48624 + 1e-9 and sol.upper >= 3.48525 - 1e-9


@pytest.mark.parametrize(
    ("name", "depth", "sarsop_lb", "sarsop_ub"),
    [("shuttle.95.POMDP", 3, 32.889, 32.8897), ("network.pomdp", 3, 293.185, 293.283), ("4x3.95.POMDP", 2, 1.88988, 1.89085)],
)
def test_benchmarks_to_a_horizon(benchmarks, name, depth, sarsop_lb, sarsop_ub):
    # These do not converge in a test's time (hundreds of vectors by iteration 5-10; see the
    # report), so: the exact depth-step value equals brute-force expectimax at b0, and the bracket
    # it implies contains SARSOP's value.
    m = cassandra.read(benchmarks / name)
    sol = exact.solve(m, horizon=depth)
    assert sol.lower == pytest.approx(expectimax(m, m.initial, depth), abs=1e-8)
    lo, hi = horizon_bracket(m, depth)
    assert lo <= sarsop_lb and sarsop_ub <= hi


@pytest.mark.parametrize("name", ["shuttle.95.POMDP", "4x3.95.POMDP"])
def test_benchmarks_stopped_early_keep_honest_bounds(benchmarks, name):
    # whatever the machine's speed, a stopped run's bounds bracket SARSOP's converged value
    m = cassandra.read(benchmarks / name)
    sol = exact.solve(m, Stop(precision=1e-3, time_limit_s=1.0))
    ref = {"shuttle.95.POMDP": (32.889, 32.8897), "4x3.95.POMDP": (1.88988, 1.89085)}[name]
    assert sol.lower <= ref[1] and sol.upper >= ref[0]
    assert sol.lower == pytest.approx(sol.policy.value(m.initial))


def test_tiger_horizon_three_by_hand_from_the_kb_file():
    # After one roar the belief is (0.85, 0.15). Listening again hears the same side with
    # probability 0.745 (posterior (0.9698, 0.0302), where opening the other door is worth
    # 0.7225*10/0.745 - 0.0225*100/0.745) and the other side with 0.255 (back to uniform: -1):
    # Σ_o = 0.7225*10 - 0.0225*100 - 0.255 = 4.72, so V_2(0.85, 0.15) = -1 + 0.95 * 4.72 = 3.484
    # (opening now: -6.5 - 0.95 = -7.45). Then V_3(uniform) = -1 + 0.95 * 3.484 = 2.3098.
    m = cassandra.read(Path(__file__).resolve().parents[2] / "kb" / "models" / "tiger.pomdp")
    p = exact.solve(m, horizon=3).policy
    assert p.value(UNIFORM) == pytest.approx(-1 + 0.95 * (-1 + 0.95 * 4.72), abs=1e-9)
    assert exact.solve(m.replace(initial=np.array([0.85, 0.15])), horizon=2).lower == pytest.approx(3.484, abs=1e-9)
