"""Compact policies: pointwise dominance changes nothing anywhere; reachable-use pruning keeps the
value at b_0 and the actions at every sampled belief; solvers.solve writes compact policies."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from tests.conftest import tiger_model
from layers.pomdp import cassandra, pruning, sarsop, solvers
from layers.pomdp.anytime import Stop
from layers.pomdp.policy import AlphaPolicy
from layers.pomdp.simulate import evaluate, walk


def test_never_first_by_hand():
    G = np.array([
        [1.0, 0.0],   # 0 kept
        [0.2, 0.6],   # 1 kept: the later (0.5, 0.6) ties it at (0, 1), where 1 is first
        [0.4, 0.4],   # 2 gone: (0.5, 0.6) is above it in every state
        [1.0, 0.0],   # 3 gone: a copy of the earlier 0
        [0.5, 0.6],   # 4 kept
        [0.5, 0.5],   # 5 gone: the earlier 4 is at least as good everywhere
        [0.0, 1.0],   # 6 kept
    ])
    np.testing.assert_array_equal(pruning.never_first(G), [False, False, True, True, False, True, False])
    # the same relations when the pairwise test is too costly: only the copy is found
    np.testing.assert_array_equal(pruning.never_first(G, max_pairs=1), [False, False, False, True, False, False, False])


def corner_and_edge_beliefs(S: int, rng: np.random.Generator) -> np.ndarray:
    """Corners, edge midpoints, the centre and random points: where ties between vectors live."""
    eye = np.eye(S)
    edges = [(eye[i] + eye[j]) / 2 for i in range(S) for j in range(i + 1, S)]
    return np.vstack([eye, *edges, np.full((1, S), 1.0 / S), rng.dirichlet(np.ones(S), size=200)])


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 100_000), K=st.integers(1, 30), S=st.integers(1, 5))
def test_dominance_pruning_changes_no_value_and_no_action_anywhere(seed, K, S):
    rng = np.random.default_rng(seed)
    G = rng.integers(-2, 3, size=(K, S)).astype(float)  # small integers: many ties and copies
    A = rng.integers(0, 4, size=K)
    full = AlphaPolicy(G, A)
    drop = pruning.never_first(G)
    small = AlphaPolicy(G[~drop], A[~drop])
    B = corner_and_edge_beliefs(S, rng)
    np.testing.assert_array_equal(small.act(B), full.act(B))
    # equal up to the last bit of a float: a matrix product over fewer rows may sum in another order
    np.testing.assert_allclose(small.values(B), full.values(B), rtol=0, atol=1e-12)


def test_compact_keeps_b0_and_the_actions_on_the_sampled_beliefs():
    m = tiger_model()
    full = sarsop.solve(m, Stop(precision=1e-3), rng=np.random.default_rng(0)).policy
    small = pruning.compact(m, full, np.random.default_rng(4), runs=50, horizon=60)
    info = small.meta["compact"]
    assert info["from"] == len(full) > 100 and info["vectors"] == len(small) <= 10
    assert small.value(m.initial) == full.value(m.initial)
    assert small.action(m.initial) == full.action(m.initial)
    # the first round walks the full policy with the same draws: its beliefs are the sampled ones
    seen = []
    choose = lambda t, B: (seen.append(B.copy()), full.act(B))[1]  # noqa: E731
    for _ in walk(m, choose, runs=50, horizon=60, rng=np.random.default_rng(4)):
        pass
    B = np.vstack(seen)
    np.testing.assert_array_equal(small.act(B), full.act(B))
    np.testing.assert_array_equal(small.values(B), full.values(B))
    assert small.meta["solver"] == "sarsop" and info["missing_last"] == 0


def test_a_compact_policy_runs_as_the_full_one(benchmarks):
    m = cassandra.read(benchmarks / "4x3.95.POMDP")
    full = sarsop.solve(m, Stop(2.0, 1e-3), rng=np.random.default_rng(0)).policy
    small = pruning.compact(m, full, np.random.default_rng(1))
    assert len(small) < len(full) / 5 and small.value(m.initial) == full.value(m.initial)
    # fresh runs (another seed): where the compact policy meets only beliefs on which it acts as
    # the full one, the runs and their returns are the same, draw for draw
    a = evaluate(m, full, runs=300, horizon=100, rng=np.random.default_rng(9))
    b = evaluate(m, small, runs=300, horizon=100, rng=np.random.default_rng(9))
    assert small.meta["compact"]["missing_last"] == 0
    assert abs(a.mean - b.mean) <= 0.02 * abs(a.mean)


def test_solvers_write_compact_policies_with_their_own_value_as_the_lower_bound():
    m = tiger_model()
    s = solvers.solve(m, "sarsop", solvers.Limits(Stop(precision=1e-3)))
    whole = solvers.solve(m, "sarsop", solvers.Limits(Stop(precision=1e-3), compact=False))
    assert len(s.policy) <= 10 < 100 < len(whole.policy)
    assert s.lower == s.policy.value(m.initial) == s.policy.meta["lower"] and s.upper >= s.lower
    assert s.policy.meta["compact"]["from"] > 100 and "compact" not in whole.policy.meta
    q = solvers.solve(m, "qmdp", solvers.Limits())  # an upper bound: its vectors are left as they are
    assert "compact" not in q.policy.meta
