"""MDP value iteration, QMDP and the most-likely-state rule: hand-computed values and properties."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tests.conftest import tiger_model
from layers.pomdp.anytime import Stop
from layers.pomdp.mdp import MostLikelyState, bellman, qmdp, value_iteration
from layers.pomdp.model import ModelError, Pomdp

LISTEN, OPEN_LEFT, OPEN_RIGHT = 0, 1, 2
CHAIN_V = np.array([0.9 / 0.145, 1.0 / 0.145])  # chain(0.9), worked out below


def chain(discount: float) -> Pomdp:
    """Two states, one action: 'start' -> 'goal' (reward 0); 'goal' earns 1, then stays or falls
    back to 'start' with probability 1/2 each."""
    T = np.array([[[0.0, 1.0], [0.5, 0.5]]])
    return Pomdp(
        states=("start", "goal"), actions=("go",), observations=("nothing",),
        T=T, Z=np.ones((1, 2, 1)), R=np.array([[0.0, 1.0]]), discount=discount,
        initial=np.array([1.0, 0.0]), name="chain",
    )


def random_model(seed: int, nS: int, nA: int, nO: int, discount: float) -> Pomdp:
    """A random POMDP whose rows keep about half of their entries (at least one)."""
    rng = np.random.default_rng(seed)

    def stochastic(shape: tuple[int, ...]) -> np.ndarray:
        x = rng.random(shape) * (rng.random(shape) < 0.5)
        x[..., 0] += (x.sum(axis=-1) == 0)  # never an empty row
        return x / x.sum(axis=-1, keepdims=True)

    return Pomdp(
        states=tuple(f"s{i}" for i in range(nS)), actions=tuple(f"a{i}" for i in range(nA)),
        observations=tuple(f"o{i}" for i in range(nO)),
        T=stochastic((nA, nS, nS)), Z=stochastic((nA, nS, nO)), R=rng.uniform(-10, 10, (nA, nS)),
        discount=discount, initial=np.full(nS, 1.0 / nS), name=f"random-{seed}",
    )


def exact_mdp_value(m: Pomdp) -> np.ndarray:
    """V* by policy iteration with exact linear solves (an independent reference for small models)."""
    T = np.stack([np.asarray(m.trans(a).todense() if m.sparse else m.trans(a)) for a in range(m.n_actions)])
    S = np.arange(m.n_states)
    pi = np.zeros(m.n_states, dtype=int)
    while True:
        V = np.linalg.solve(np.eye(m.n_states) - m.discount * T[pi, S], m.R[pi, S])
        Q = m.R + m.discount * T @ V
        better = np.argmax(Q, axis=0)
        if np.all(Q[better, S] <= Q[pi, S] + 1e-12):
            return V
        pi = better


def test_tiger_mdp_values_by_hand():
    # Fully observed, the tiger is always known: open the other door every step for +10, after
    # which the state resets uniformly but is still known. So V(s) = 10 / (1 - 0.95) = 200 in both
    # states, and
    #   Q[listen, s]      = -1   + 0.95 * 200 = 189
    #   Q[open-correct]   = 10   + 0.95 * 200 = 200   (open-right when the tiger is left)
    #   Q[open-wrong]     = -100 + 0.95 * 200 = 90
    sol = value_iteration(tiger_model(), Stop(precision=1e-9))
    np.testing.assert_allclose(sol.V, [200.0, 200.0], atol=1e-6)
    np.testing.assert_allclose(sol.Q, [[189.0, 189.0], [90.0, 200.0], [200.0, 90.0]], atol=1e-6)
    assert sol.converged and sol.error_bound < 1e-9


def test_tiger_qmdp_at_uniform_belief_by_hand():
    # max_a sum_s b(s) Q[a, s] at b = (1/2, 1/2): max(189, (90 + 200)/2, (200 + 90)/2) = max(189, 145, 145)
    p = qmdp(tiger_model(), Stop(precision=1e-9))
    assert p.value(np.array([0.5, 0.5])) == pytest.approx(189.0, abs=1e-6)
    assert p.action(np.array([0.5, 0.5])) == LISTEN
    np.testing.assert_array_equal(p.actions, [0, 1, 2])
    assert p.meta["solver"] == "qmdp" and p.meta["bound"] == "upper" and p.meta["converged"]
    assert p.meta["model"] == "tiger" and p.meta["iterations"] >= 1 and p.meta["horizon"] is None


def test_chain_values_by_hand_within_precision():
    # V(start) = 0.9 V(goal);  V(goal) = 1 + 0.9 (V(goal) + V(start)) / 2 = 1 + 0.855 V(goal)
    # so V(goal) = 1 / 0.145 = 6.8966 and V(start) = 0.9 / 0.145 = 6.2069. The start
    # 1 / (1 - 0.9) = 10 is far off, so this takes many iterations; the error must be below precision.
    sol = value_iteration(chain(0.9), Stop(precision=1e-7))
    assert sol.iterations > 10 and sol.converged
    assert np.max(np.abs(sol.V - CHAIN_V)) < 1e-7
    assert np.all(sol.V >= CHAIN_V)  # started above V*, it stays above


def test_early_stop_is_still_an_upper_bound():
    sol = value_iteration(chain(0.9), Stop(max_iterations=3))
    assert sol.iterations == 3 and not sol.converged
    assert np.all(sol.V >= CHAIN_V) and sol.V[0] > CHAIN_V[0] + 1e-3
    # the Bellman image of an iterate is below it (monotone decrease from the start)
    assert np.all(bellman(chain(0.9), sol.Q) <= sol.Q + 1e-12)


def test_time_limit_zero_stops_after_one_iteration():
    sol = value_iteration(chain(0.9), Stop(time_limit_s=0.0))
    assert sol.iterations == 1 and not sol.converged


def test_progress_reports_every_iteration():
    seen: list[tuple[int, float, float]] = []
    sol = value_iteration(chain(0.9), Stop(precision=1e-3, progress=lambda k, r, t: seen.append((k, r, t))))
    assert [k for k, _, _ in seen] == list(range(1, sol.iterations + 1))
    assert seen[-1][1] == pytest.approx(sol.residual)
    assert all(t >= 0 for _, _, t in seen)
    assert all(a[1] >= b[1] for a, b in zip(seen[1:], seen[2:]))  # residual shrinks by γ each step


def test_undiscounted_needs_a_horizon_and_gives_k_step_values():
    with pytest.raises(ValueError, match=r"value_iteration: model 'chain' has discount 1.*expected max_iterations"):
        value_iteration(chain(1.0))
    with pytest.raises(ValueError, match=r"qmdp: model 'chain' has discount 1.*expected max_iterations"):
        qmdp(chain(1.0))
    # k-step values from 0: V1 = (0, 1); V2 = (V1(goal), 1 + (1 + 0)/2) = (1, 1.5);
    # V3 = (1.5, 1 + (1.5 + 1)/2) = (1.5, 2.25)
    sol = value_iteration(chain(1.0), Stop(max_iterations=3))
    np.testing.assert_allclose(sol.V, [1.5, 2.25])
    assert sol.iterations == 3 and sol.error_bound == np.inf and not sol.converged
    p = qmdp(chain(1.0), Stop(max_iterations=3))
    assert p.meta["bound"] == "none" and p.meta["horizon"] == 3


def test_discount_zero_is_immediate_reward():
    sol = value_iteration(tiger_model(0.0))
    np.testing.assert_array_equal(sol.Q, tiger_model().R)
    assert sol.iterations == 1 and sol.converged


def test_dense_and_sparse_agree():
    for m in (tiger_model(), random_model(3, 6, 3, 2, 0.9)):
        d = value_iteration(m, Stop(precision=1e-9))
        s = value_iteration(m.to_sparse(), Stop(precision=1e-9))
        np.testing.assert_allclose(s.Q, d.Q, rtol=0, atol=1e-10)
        assert s.iterations == d.iterations


@settings(max_examples=40, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1), nS=st.integers(1, 6), nA=st.integers(1, 3),
    discount=st.sampled_from([0.0, 0.3, 0.7, 0.9, 0.95]),
)
def test_value_iteration_matches_policy_iteration(seed, nS, nA, discount):
    m = random_model(seed, nS, nA, 2, discount)
    sol = value_iteration(m, Stop(precision=1e-7))
    V = exact_mdp_value(m)
    assert sol.converged
    assert np.max(np.abs(sol.V - V)) < 1e-7
    assert np.all(sol.V >= V - 1e-9)  # an upper bound, as QMDP needs


def test_most_likely_state_by_hand():
    Q = value_iteration(tiger_model(), Stop(precision=1e-9)).Q
    p = MostLikelyState(Q)
    # most likely 'tiger-left' -> Q[:, left] = (189, 90, 200) -> open-right; and the mirror image
    assert p.action(np.array([0.9, 0.1])) == OPEN_RIGHT
    assert p.action(np.array([0.2, 0.8])) == OPEN_LEFT
    # a tie between states goes to the first state
    assert p.action(np.array([0.5, 0.5])) == OPEN_RIGHT
    B = np.array([[0.9, 0.1], [0.2, 0.8], [0.6, 0.4]])
    np.testing.assert_array_equal(p.act(B), [OPEN_RIGHT, OPEN_LEFT, OPEN_RIGHT])
    p.check(2, 3)


def test_most_likely_state_errors():
    with pytest.raises(ModelError, match=r"Q must be a non-empty \(actions, states\) array, got shape \(3,\)"):
        MostLikelyState(np.zeros(3))
    with pytest.raises(ModelError, match="Q contains a value that is not finite"):
        MostLikelyState(np.array([[0.0, np.inf]]))
    with pytest.raises(ModelError, match=r"Q has shape \(3, 2\), the model has \(actions, states\) = \(3, 4\)"):
        MostLikelyState(np.zeros((3, 2))).check(4, 3)


def test_near_one_discount_switches_to_policy_iteration_and_stays_a_bound():
    """At γ = 0.99999 value iteration would need millions of steps; the solve is exact instead.

    The optimum is found by enumerating all 2^3 deterministic policies and solving each."""
    import itertools

    from layers.pomdp import bounds

    rng = np.random.default_rng(7)
    T = rng.random((2, 3, 3)) + 0.05
    T /= T.sum(axis=2, keepdims=True)
    m = Pomdp(("a", "b", "c"), ("x", "y"), ("o",), T, np.ones((2, 3, 1)), rng.normal(size=(2, 3)),
              0.99999, np.full(3, 1 / 3))
    states = np.arange(3)

    def value(pi):
        return np.linalg.solve(np.eye(3) - m.discount * T[pi, states], m.R[pi, states])

    best = np.max([value(np.array(pi)) for pi in itertools.product(range(2), repeat=3)], axis=0)
    for model in (m, m.to_sparse()):
        q = qmdp(model)
        V = q.vectors.max(axis=0)
        assert q.meta["converged"] and q.meta["iterations"] < 2000
        assert np.all(V >= best) and np.allclose(V, best, rtol=1e-9, atol=0)
        blind = bounds.blind_policy(model)
        exact_blind = np.stack([value(np.full(3, a)) for a in range(2)])
        assert np.all(blind.vectors <= exact_blind) and np.allclose(blind.vectors, exact_blind, rtol=1e-9, atol=0)
