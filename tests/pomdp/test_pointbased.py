"""Point-based solvers (PBVI, Perseus, HSVI2, SARSOP) and their shared backup: hand cases,
published optima, bounds that bracket them, simulation, dense = sparse, Ctrl-C."""

from __future__ import annotations

from dataclasses import fields

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tests.conftest import tiger_model
from layers.pomdp import bounds, cassandra, hsvi, hybrid, pbvi, perseus, sarsop
from layers.pomdp.anytime import Anytime, Stop
from layers.pomdp.backup import Dynamics, backup, backup_one, dominated, used
from layers.pomdp.model import ModelError
from layers.pomdp.simulate import evaluate
from tests.pomdp.test_mdp import random_model

TIGER = 19.3711  # SARSOP, converged, uniform belief, γ = 0.95 (pomdp-benchmarks/REFERENCE.md)
SOLVERS = {"pbvi": pbvi, "perseus": perseus, "hsvi": hsvi, "sarsop": sarsop, "hybrid": hybrid}
TRIAL = ("hsvi", "sarsop", "hybrid")  # the solvers with a sawtooth upper bound


def solve(name: str, m, **kw):
    """``name`` on ``m`` at precision 5e-3 (the trial solvers) or 1e-3 for at most 60 s; the
    fields of a Stop in ``kw`` override those, the rest are the solver's options."""
    stop = {"precision": 5e-3 if name in TRIAL else 1e-3, "time_limit_s": 60.0}
    stop.update({f.name: kw.pop(f.name) for f in fields(Stop) if f.name in kw})
    return SOLVERS[name].solve(m, Stop(**stop), rng=np.random.default_rng(0), **kw)


def brute_backup(m, B, Gamma):
    """The textbook backup: project every vector, Γ_ao = T[a] (Z[a][:, o] ⊙ Γᵀ) (S, K), then argmax."""
    T = np.stack([np.asarray(m.trans(a).todense()) if m.sparse else m.trans(a) for a in range(m.n_actions)])
    Z = np.stack([m.obs_dense(a) for a in range(m.n_actions)])
    out_v, out_a = [], []
    for b in B:
        best, best_a, best_v = None, -1, -np.inf
        for a in range(m.n_actions):
            alpha = m.R[a].copy()
            for o in range(m.n_observations):
                G_ao = T[a] @ (Z[a][:, o][:, None] * Gamma.T)
                alpha += m.discount * G_ao[:, np.argmax(b @ G_ao)]
            if alpha @ b > best_v:
                best, best_a, best_v = alpha, a, alpha @ b
        out_v.append(best_v)
        out_a.append(best_a)
    return np.array(out_v), np.array(out_a)


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 10_000), sparse=st.booleans())
def test_vectorised_backup_matches_the_textbook_projection(seed, sparse):
    m = random_model(seed, 5, 3, 4, 0.9)
    m = m.to_sparse() if sparse else m
    rng = np.random.default_rng(seed)
    Gamma = rng.uniform(-5, 5, (6, 5))
    B = rng.dirichlet(np.ones(5) * 0.5, size=7)
    got = backup(Dynamics(m), B, Gamma)
    want_v, _ = brute_backup(m, B, Gamma)
    np.testing.assert_allclose(got.values, want_v, atol=1e-9)
    np.testing.assert_allclose(np.einsum("ns,ns->n", got.vectors, B), got.values, atol=1e-9)
    dyn = Dynamics(m)
    alpha, a, v, W, parts = backup_one(dyn, B[0], dyn.successors(B[0]), Gamma)
    assert v == pytest.approx(want_v[0], abs=1e-9) and alpha @ B[0] == pytest.approx(v, abs=1e-9)
    np.testing.assert_array_equal(parts, got.refs[0])  # the same rows of Γ, each way
    rebuilt = m.R[a] + m.discount * sum(np.asarray(m.trans(a) @ (m.obs_dense(a)[:, o] * Gamma[parts[o]]))
                                        for o in range(m.n_observations))
    np.testing.assert_allclose(rebuilt, alpha, atol=1e-9)
    # W[a, o] = P(o | b, a) · max_k Γ_k · τ(b, a, o), so Q_L(b, a) = R[a]·b + γ Σ_o W[a, o] <= v
    assert (m.R @ B[0] + m.discount * W.sum(axis=1)).max() == pytest.approx(v, abs=1e-9)


def test_one_backup_of_the_blind_tiger_vectors_by_hand():
    # Blind tiger vectors (test_bounds): listen (-20, -20), open-left (-955, -845), open-right
    # (-845, -955). At b = (1, 0) listening hears 'left' w.p. 0.85, and either way the best
    # vector is listen: alpha_listen = -1 + 0.95 (-20) = -20. Opening right there earns 10, then
    # the state is reset to uniform, where listen (-20) is best: 10 + 0.95 (-20) = -9 > -20.
    m = tiger_model()
    G = bounds.blind_policy(m, Stop(precision=1e-10)).vectors
    got = backup(Dynamics(m), np.array([[1.0, 0.0], [0.5, 0.5]]), G)
    np.testing.assert_allclose(got.values, [-9.0, -20.0], atol=1e-6)
    np.testing.assert_array_equal(got.actions, [2, 0])
    np.testing.assert_allclose(got.vectors[0], [10 - 19, -100 - 19], atol=1e-6)


def test_pruning_keeps_what_matters():
    G = np.array([[1.0, 0.0], [0.0, 1.0], [0.4, 0.4], [1.0, 0.0], [0.5, 0.6], [-1.0, -1.0]])
    np.testing.assert_array_equal(dominated(G), [False, False, True, True, False, True])
    B = np.array([[1.0, 0.0], [0.5, 0.5]])
    np.testing.assert_array_equal(used(G, B), [True, False, False, False, True, False])


def test_sawtooth_by_hand():
    # corners c = (10, 0) (FIB (10, 0) and (0, 0): cap = 10 b_1); one point b_1 = (0.5, 0.5), v = 2:
    # d = 2 - 5 = -3. At b = (0.75, 0.25): λ = min(0.75/0.5, 0.25/0.5) = 0.5, U = 7.5 - 1.5 = 6.
    # At (1, 0) the point's support is not inside b's: U = 10. At (0.5, 0.5): U = 2.
    up = hsvi.Upper(np.array([[10.0, 0.0], [0.0, 0.0]]), capacity=4)
    assert up.add(np.array([0.5, 0.5]), 2.0)
    np.testing.assert_allclose(up.values(np.array([[0.75, 0.25], [1.0, 0.0], [0.5, 0.5]])), [6.0, 10.0, 2.0])
    assert not up.add(np.array([0.75, 0.25]), 7.0)  # no lower than U there: not stored


@pytest.fixture(scope="module")
def tiger_solutions():
    return {name: solve(name, tiger_model()) for name in SOLVERS}


@pytest.mark.parametrize("name", list(SOLVERS))
def test_tiger_reaches_the_published_optimum_between_honest_bounds(name, tiger_solutions):
    s = tiger_solutions[name]
    assert TIGER - 1e-2 < s.lower <= TIGER + 1e-3
    assert s.upper is not None and s.upper >= TIGER - 1e-3
    if name in TRIAL:
        assert s.upper - s.lower < 5e-3  # stopped by precision, not time
    meta = s.policy.meta
    assert meta["solver"] == name and meta["bound"] == "lower" and not meta["interrupted"]
    assert meta["lower"] == s.lower == pytest.approx(s.policy.value(tiger_model().initial))
    assert meta["upper"] == s.upper and meta["iterations"] >= 1 and meta["beliefs"] >= 1 and meta["time"] > 0
    ev = evaluate(tiger_model(), s.policy, runs=2000, horizon=300, rng=np.random.default_rng(1))
    # truncation after 300 steps changes the return by at most 0.95^300 · 100 / 0.05 < 1e-3
    assert abs(ev.mean - s.lower) < ev.ci95 + 1e-3


def test_every_lower_bound_is_below_every_upper_bound(tiger_solutions):
    lows = [s.lower for s in tiger_solutions.values()]
    ups = [s.upper for s in tiger_solutions.values()]
    assert max(lows) <= min(ups)
    grid = np.stack([np.linspace(0, 1, 41), 1 - np.linspace(0, 1, 41)], axis=1)
    search = hsvi.Search(tiger_model(), Anytime("t", Stop(), precision=1e-3), rng=np.random.default_rng(0))
    for _ in range(5):
        search.trial(1e-3)
    U = search.upper.values(grid)
    for s in tiger_solutions.values():  # each policy's value function lies under the sawtooth
        assert np.all(s.policy.values(grid) <= U + 1e-9)


@pytest.mark.parametrize("name", list(SOLVERS))
def test_dense_and_sparse_give_the_same_bounds(name):
    m = random_model(7, 6, 3, 3, 0.9)
    # an iteration cap, not a time limit; the trial solvers' sweeps are shared out by time, so
    # they are off here to make both runs do the same work
    kw = {"max_iterations": 15} if name not in TRIAL else {"max_iterations": 8, "sweep_share": 0, "upper_share": 0}
    d = solve(name, m, time_limit_s=None, **kw)
    s = solve(name, m.to_sparse(), time_limit_s=None, **kw)
    # hybrid's Perseus walks update beliefs by dense and by csr products, whose sums round apart
    # (59.48474793 against 59.48474795 here); the others agree to 1e-8
    tol = {"rel": 1e-9} if name == "hybrid" else {"abs": 1e-8}
    assert d.lower == pytest.approx(s.lower, **tol)
    assert d.upper == pytest.approx(s.upper, **tol)
    if name != "hybrid":  # a last-bit difference can keep or drop a vector
        assert len(d.policy) == len(s.policy)


@pytest.mark.parametrize("name", list(SOLVERS))
def test_ctrl_c_returns_the_policy_so_far(name):
    seen = []

    def progress(iteration, gap, elapsed, **kw):
        seen.append((kw["lower"], kw["upper"]))
        assert set(kw) == {"lower", "upper", "vectors", "beliefs"} and gap >= 0 and elapsed >= 0
        if iteration == 3:
            raise KeyboardInterrupt

    s = solve(name, tiger_model(), precision=1e-9, progress=progress)
    assert s.policy.meta["interrupted"] and s.policy.meta["iterations"] == 3
    assert len(seen) == 3 and s.lower >= seen[1][0] - 1e-12 and s.lower <= TIGER + 1e-3
    lows = [lo for lo, _ in seen]
    assert lows == sorted(lows)  # the lower bound at b_0 never goes down


@pytest.mark.parametrize("name", list(SOLVERS))
def test_an_undiscounted_model_and_a_missing_generator_are_refused(name):
    m = tiger_model()
    with pytest.raises(ModelError, match=f"{name}: model 'tiger' has discount 1; point-based solvers need"):
        SOLVERS[name].solve(m.replace(discount=1.0), Stop(1.0), rng=np.random.default_rng(0))
    with pytest.raises(ValueError, match=f"{name}: rng 0, expected a numpy.random.Generator"):
        SOLVERS[name].solve(m, Stop(1.0), rng=0)


@pytest.mark.parametrize("name", TRIAL)
def test_unknown_options_are_named_with_a_suggestion(name):
    with pytest.raises(ValueError, match=f"{name}: unknown option 'sweep_shar'; did you mean 'sweep_share'"):
        SOLVERS[name].solve(tiger_model(), rng=np.random.default_rng(0), sweep_shar=0.1)


def test_plain_hsvi2_without_sweeps_still_converges_on_tiger():
    s = hsvi.solve(tiger_model(), Stop(precision=0.1), rng=np.random.default_rng(0), sweep_share=0, upper_share=0)
    assert s.upper - s.lower < 0.1 and TIGER - 0.1 < s.lower <= TIGER + 1e-3 <= s.upper + 1e-3
    assert s.policy.meta["sweeps"] == 0


def lookahead_gap(m, policy, rng, runs=50, steps=25) -> float:
    """max over beliefs met by the greedy policy of V_Γ(b) − [R(b, a) + γ Σ_o P(o|b,a) V_Γ(τ(b,a,o))],
    a = the greedy action. At most 0 means the greedy policy earns at least V_Γ (by induction)."""
    from layers.pomdp.belief import update_batch
    from layers.pomdp.simulate import Sampler

    sm = Sampler(m)
    s, B = sm.start(runs, rng), np.tile(m.initial, (runs, 1))
    worst = -np.inf
    for _ in range(steps):
        a = policy.act(B)
        for act in np.unique(a):
            rows = np.flatnonzero(a == act)
            J = (B[rows] @ m.trans(act))[:, None, :] * m.obs_dense(act).T[None]  # (n, O, S)
            p = J.sum(axis=2)
            W = (J @ policy.vectors.T).max(axis=2)  # P(o) · V_Γ(τ(b, a, o))
            q = B[rows] @ m.R[act] + m.discount * W.sum(axis=1)
            worst = max(worst, float(np.max(policy.values(B[rows]) - q)))
            assert np.all(p.sum(axis=1) > 0.999)
        s, o = sm.step(s, a, rng)
        B = update_batch(m, B, a, o)
    return worst


# published values (REFERENCE.md), how close each solver must come, and a time limit that is a
# safety net, not the test: cheese and shuttle converge to the precision in well under a second
# (4.5 s for pbvi on shuttle) on a quiet machine, so their limit is generous enough for a loaded
# 2-core one; 4x3 and network run to their limit, whose bound is a few times what a quiet
# machine needs to come within the tolerance
CASES = [
    ("cheese.95.POMDP", 3.48525, 1e-2, list(SOLVERS), 30.0),
    ("shuttle.95.POMDP", 32.889, 1e-2, list(SOLVERS), 30.0),
    ("4x3.95.POMDP", 1.88988, 2e-2, ["perseus", "sarsop", "hybrid"], 6.0),
    ("network.pomdp", 293.185, 3.0, ["perseus", "hybrid"], 6.0),
]


@pytest.mark.parametrize(
    "file,value,tol,name,limit", [(f, v, t, n, lim) for f, v, t, names, lim in CASES for n in names],
)
def test_benchmarks_are_bracketed_and_approached(benchmarks, file, value, tol, name, limit):
    m = cassandra.read(benchmarks / file)
    s = solve(name, m, time_limit_s=limit)
    assert value - tol < s.lower <= value + 2e-3
    assert s.upper >= value - 2e-3
    assert s.lower <= s.upper
    # pruning kept what the vectors are made of, so greedy execution earns the bound
    assert lookahead_gap(m, s.policy, np.random.default_rng(5)) <= 1e-9
    if file == "cheese.95.POMDP" and name == "hsvi":  # small variance: a sharp check of `lower`
        ev = evaluate(m, s.policy, runs=4000, horizon=200, rng=np.random.default_rng(0))
        # the policy earns at least its lower bound and at most the upper one (truncation: 0.95^200 / 0.05 < 1e-3)
        assert s.lower - ev.ci95 - 1e-3 < ev.mean < s.upper + ev.ci95 + 1e-3
