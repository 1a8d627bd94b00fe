"""Exact value iteration by incremental pruning (Cassandra, Littman, Zhang 1997), for small POMDPs.

Indexing follows :mod:`layers.pomdp.model`: ``T[a, s, s']``, ``Z[a, s', o]``, ``R[a, s]``; a value
function is a set of alpha vectors Γ (K, S) with V(b) = max_{α ∈ Γ} α · b.

Backup. The exact dynamic-programming step V_{t+1} = H V_t is built from the sets

    Γ_{a,o} = { R[a] / |O| + γ T[a] (Z[a][:, o] ⊙ α) : α ∈ V_t }         (one einsum for all a, o)
    Γ_a     = PRUNE( ... PRUNE( PRUNE(Γ_{a,1}) ⊕ PRUNE(Γ_{a,2}) ) ⊕ ... ⊕ PRUNE(Γ_{a,|O|}) )
    V_{t+1} = PRUNE( ∪_a Γ_a )

where A ⊕ B = {α + β} is the cross sum; each vector of Γ_a keeps a as its action.

Pruning (:func:`prune`): exact duplicates and pointwise-dominated vectors are removed first
(vectorised comparisons), then Lark's filter (White 1991) keeps the useful ones. It first keeps
the best vector at each simplex vertex, at the witness beliefs of the previous V_t and at a fixed
sample of beliefs (no LP needed: a vector that is best somewhere is useful), then takes each other
candidate φ and solves with HiGHS (``scipy.optimize.linprog(method="highs")``)

    max δ   s.t.   b · (φ − w) ≥ δ  for every kept w,   Σ_s b(s) = 1,   b ≥ 0.

If δ > ε (checked again at the witness b itself) the best candidate at b (lexicographic tie-break)
is kept and φ is tried again later; otherwise φ is dropped. Up to ``BATCH`` candidates are tested
against the same kept set as independent blocks of one sparse LP, one HiGHS call per batch,
because linprog's fixed overhead (milliseconds) is far above the cost of these small LPs. Dropping φ changes the value at any belief by at most ε, since it
was at most ε better than vectors that stay. ε = ``EPSILON`` × the range of values, (max R − min R)
times 1/(1 − γ) or the horizon's Σ_t γ^t; the LPs are solved on vectors divided by that range.
One backup chains 2|O| prunes along any belief's best action, so it loses at most e = 2|O|·ε.
(All of this holds up to HiGHS's own tolerances, 1e-9 here, relative to the range.)

Infinite horizon (``horizon=None``, γ < 1). V_0 is the blind-policy lower bound
(:func:`layers.pomdp.bounds.blind_policy`). Every vector is then the value of a real policy (a
conditional plan of t steps, then one action forever), so every V_t(b) ≤ V*(b): ``lower`` =
V_t(b0) is guaranteed, whatever pruning removed. Three upper bounds hold, and the least is
``upper``:

- the residual bound: with r = sup_b |V_t(b) − V_{t−1}(b)|, computed exactly by LPs
  (:func:`sup_difference`, the same LP as in pruning), V* ≤ V_t + e + γ (r + e) / (1 − γ);
- the geometric bound: V* ≤ V_t + γ^t D + e / (1 − γ), with D = sup_b (U(b) − V_0(b)) and U the
  fast informed bound (:func:`layers.pomdp.bounds.fast_informed_bound`), since V_0 ≤ V* ≤ U;
- U(b0) itself.

The first two are sup-norm bounds on V* − V_t; iteration stops when the smaller is below
``precision`` (``converged``; default 1e-6), at the time limit, after ``max_iterations``
backups (:class:`~layers.pomdp.anytime.Stop`), or on KeyboardInterrupt.

Finite horizon (``horizon=H``, any γ). V_0 = {0} (labelled action 0) and V_H = H^H 0 is the optimal
H-step value Σ_{t<H} γ^t r_t; its vectors' actions are the first action with H steps to go. After
k ≤ H completed steps, V_H(b0) lies in [V_k(b0) + γ^k L, V_k(b0) + γ^k U + e Σ_{i<k} γ^i], with
L = Σ_{t<H−k} γ^t max_a min_s R[a, s] and U = Σ_{t<H−k} γ^t max R; these are ``lower`` and
``upper`` (equal, up to e, when k = H). They bound the H-step problem, not the discounted one.

Anytime: a time limit or KeyboardInterrupt abandons the iteration in progress and returns the
last completed value function, with ``meta["timed_out"]`` or ``meta["interrupted"]`` set.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.optimize import linprog

from layers.pomdp.anytime import BOUND_PRECISION, Anytime, Stop
from layers.pomdp.bounds import blind_policy, fast_informed_bound
from layers.pomdp.model import Pomdp, dense_stack
from layers.pomdp.policy import AlphaPolicy

log = logging.getLogger(__name__)

EPSILON = 1e-9
"""A vector is kept when it beats the others somewhere by more than EPSILON × the value range."""

HIGHS_OPTIONS = {"presolve": False, "primal_feasibility_tolerance": 1e-9, "dual_feasibility_tolerance": 1e-9}

BLOCK_ELEMENTS = 1 << 22
"""Largest (rows, K, S) block of the pointwise-dominance comparison held at once."""

BATCH = 256
"""Candidates tested in one HiGHS call by :func:`prune`."""

SEEDS_PER_STATE = 32
"""Fixed sample beliefs per state used as prune seeds (:func:`sample_beliefs`), besides witnesses."""

class _Deadline(Exception):
    """The time limit passed in the middle of an iteration."""


@dataclass(frozen=True)
class ExactSolution:
    """The policy (its vectors are V_t) and the bounds at the initial belief described above."""

    policy: AlphaPolicy
    lower: float
    upper: float | None


# -- the LP ----------------------------------------------------------------------------------
def advantage(phi: np.ndarray, W: np.ndarray) -> tuple[float, np.ndarray | None]:
    """max_b min_w b · (phi − w) over the simplex, and the maximising b (None if HiGHS failed).

    ``phi`` (S,), ``W`` (k, S) with k ≥ 1. Variables x = (b, δ); minimise −δ subject to
    δ − b · (phi − w) ≤ 0 for each row w, Σ b = 1, b ≥ 0.
    """
    delta, B, ok = advantages(phi[None, :], W)
    return float(delta[0]), (B[0] if ok[0] else None)


def advantages(P: np.ndarray, W: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`advantage` for each row of P (n, S) against the same W (k, S), in one HiGHS call.

    The n LPs are independent blocks of one sparse LP (variables (b_i, δ_i), objective −Σ δ_i),
    so one call replaces n calls of linprog's fixed overhead. Returns δ (n,), the witnesses
    (n, S) and a mask of the rows HiGHS solved; where it failed, δ is the conservative
    min_w max_s (phi − w)(s) ≥ the true advantage, and the witness is uniform.
    """
    n, S = P.shape
    k = W.shape[0]
    D = P[:, None, :] - W[None, :, :]  # (n, k, S)
    N = S + 1
    rows = np.arange(n * k)
    cols = np.arange(n)[:, None, None] * N + np.arange(S)[None, None, :]
    A_ub = sp.csr_array(
        (
            np.concatenate([-D.ravel(), np.ones(n * k)]),
            (
                np.concatenate([np.repeat(rows, S), rows]),
                np.concatenate([np.broadcast_to(cols, D.shape).ravel(), np.repeat(np.arange(n) * N + S, k)]),
            ),
        ),
        shape=(n * k, n * N),
    )
    A_eq = sp.csr_array(
        (np.ones(n * S), (np.repeat(np.arange(n), S), cols.reshape(n, S).ravel())), shape=(n, n * N)
    )
    c = np.zeros(n * N)
    c[S::N] = -1.0
    lower = np.zeros(n * N)
    lower[S::N] = -np.inf
    res = linprog(
        c, A_ub=A_ub, b_ub=np.zeros(n * k), A_eq=A_eq, b_eq=np.ones(n),
        bounds=np.stack([lower, np.full(n * N, np.inf)], axis=1), method="highs", options=HIGHS_OPTIONS,
    )
    fallback = np.min(np.max(D, axis=2), axis=1)
    if res.status != 0 or res.x is None:
        if n > 1:  # solve them one by one, so that one hard LP does not spoil the others
            deltas, witnesses, solved = zip(*(advantages(P[i:i + 1], W) for i in range(n)))
            return np.concatenate(deltas), np.concatenate(witnesses), np.concatenate(solved)
        return fallback, np.full((n, S), 1.0 / S), np.zeros(n, dtype=bool)
    x = res.x.reshape(n, N)
    B = np.clip(x[:, :S], 0.0, None)
    return x[:, S], B / B.sum(axis=1, keepdims=True), np.ones(n, dtype=bool)


# -- pruning ---------------------------------------------------------------------------------
def dominated(V: np.ndarray) -> np.ndarray:
    """Mask of rows of V (distinct rows) that another row is ≥ at every state (K, K, S in blocks)."""
    K, S = V.shape
    out = np.zeros(K, dtype=bool)
    block = max(1, BLOCK_ELEMENTS // max(1, K * S))
    for lo in range(0, K, block):
        rows = V[lo:lo + block]
        ge = np.all(V[None, :, :] >= rows[:, None, :], axis=2)  # ge[i, j]: V[j] ≥ V[lo + i]
        ge[np.arange(rows.shape[0]), np.arange(lo, lo + rows.shape[0])] = False
        out[lo:lo + block] = ge.any(axis=1)
    return out


def dominated_by(V: np.ndarray, C: np.ndarray) -> np.ndarray:
    """Mask of rows of V that some row of C is ≥ at every state (a row of C equal to it counts)."""
    K, S = V.shape
    out = np.zeros(K, dtype=bool)
    block = max(1, BLOCK_ELEMENTS // max(1, C.shape[0] * S))
    for lo in range(0, K, block):
        out[lo:lo + block] = np.any(np.all(C[None, :, :] >= V[lo:lo + block, None, :], axis=2), axis=1)
    return out


def _best(V: np.ndarray, idx: np.ndarray, B: np.ndarray, tie: float) -> np.ndarray:
    """For each belief (row of B), the index (into V) of the best of V[idx]; near-ties go to the
    lexicographically largest row, so that the choice is a vector of the minimal set."""
    vals = V[idx] @ B.T  # (len(idx), P)
    near = vals >= vals.max(axis=0) - tie
    rank = np.empty(idx.size, dtype=np.int64)
    rank[np.lexsort(V[idx].T[::-1])] = np.arange(idx.size)  # rank of each row in lexicographic order
    return idx[np.argmax(np.where(near, rank[:, None], -1), axis=0)]


def sample_beliefs(n_states: int, count: int) -> np.ndarray:
    """A fixed, reproducible set of beliefs (Dirichlet(1) draws from seed 0) used as prune seeds."""
    return np.random.default_rng(0).dirichlet(np.ones(n_states), count)


def prune(
    V: np.ndarray,
    *,
    epsilon: float,
    scale: float = 1.0,
    points: np.ndarray | None = None,
    deadline: float | None = None,
    batch: int = BATCH,
) -> tuple[np.ndarray, np.ndarray]:
    """Lark's filter: indices of the useful rows of V (K, S), and a witness belief (k, S) for each.

    A row is kept when some belief sees it beat all kept rows by more than ``epsilon`` (the LPs
    are solved on rows divided by ``scale``). The best rows at the simplex vertices and at
    ``points`` (P, S) are kept first without an LP. The others are tested ``batch`` at a time
    against the kept rows (:func:`advantages`): a row whose advantage is at most ``epsilon`` is
    dropped for good (the kept set only grows); for each witness that shows an advantage, the
    best remaining row there is kept. Raises ``_Deadline`` once ``time.perf_counter()`` passes
    ``deadline``.
    """
    K, S = V.shape
    _, first = np.unique(V, axis=0, return_index=True)
    idx = np.sort(first)
    X = V / scale
    eps, tie = epsilon / scale, 1e-12
    seeds = np.eye(S) if points is None else np.vstack([np.eye(S), points])
    chosen = _best(X, idx, seeds, tie)
    # the best rows at the seeds stay; first drop what they dominate (K x C), then the rest (K' x K')
    champions = np.unique(chosen)
    idx = np.union1d(idx[~dominated_by(V[idx], V[champions])], champions)
    idx = idx[~dominated(V[idx])]
    if idx.size == 1:
        return idx, np.eye(S)[[int(np.argmax(V[idx[0]]))]]
    chosen = _best(X, idx, seeds, tie)
    kept: dict[int, np.ndarray] = {}
    for j, b in zip(chosen.tolist(), seeds):
        kept.setdefault(j, b)
    left = np.array([i for i in idx.tolist() if i not in kept], dtype=np.int64)
    while left.size:
        if deadline is not None and time.perf_counter() > deadline:
            raise _Deadline
        K_idx = np.fromiter(kept, dtype=np.int64)
        test, rest = left[:batch], left[batch:]
        delta, B, ok = advantages(X[test], X[K_idx])
        gain = np.einsum("is,is->i", X[test], B) - np.max(X[K_idx] @ B.T, axis=0)  # phi_i at its witness
        useful = (delta > eps) | ~ok
        found = useful & ok & (gain > eps)  # the witness shows the advantage: keep the best there
        unshown = useful & ~found  # HiGHS failed or its witness does not show it: keep the row itself
        for j, b in zip(test[unshown].tolist(), B[unshown]):
            kept[j] = b
        if found.any():
            pool = np.concatenate([test[found], rest])
            for j, b in zip(_best(X, pool, B[found], tie).tolist(), B[found]):
                kept.setdefault(j, b)
        left = np.concatenate([test[found], rest])
        left = left[np.fromiter((i not in kept for i in left.tolist()), dtype=bool, count=left.size)]
    order = sorted(kept)
    return np.asarray(order, dtype=np.int64), np.asarray([kept[j] for j in order])


def sup_difference(
    F: np.ndarray, G: np.ndarray, *, scale: float = 1.0, deadline: float | None = None, batch: int = BATCH
) -> float:
    """max(0, sup_b (max_{α∈F} α·b − max_{β∈G} β·b)): LPs for the rows of F no row of G dominates.

    Where HiGHS fails the conservative value of :func:`advantages` is used, so the result never
    understates the difference (up to HiGHS's tolerance).
    """
    X, Y = F / scale, G / scale
    todo = X[~dominated_by(X, Y)]
    worst = 0.0
    for lo in range(0, todo.shape[0], batch):
        if deadline is not None and time.perf_counter() > deadline:
            raise _Deadline
        worst = max(worst, float(np.max(advantages(todo[lo:lo + batch], Y)[0])))
    return worst * scale


def sup_norm(F: np.ndarray, G: np.ndarray, *, scale: float = 1.0, deadline: float | None = None) -> float:
    """sup_b |F(b) − G(b)| for two sets of alpha vectors (exact up to the LP tolerance)."""
    return max(sup_difference(F, G, scale=scale, deadline=deadline), sup_difference(G, F, scale=scale, deadline=deadline))


# -- the backup ------------------------------------------------------------------------------
def projections(m: Pomdp, V: np.ndarray) -> np.ndarray:
    """Γ[a, o, k] = R[a]/|O| + γ T[a] (Z[a][:, o] ⊙ V[k]), shape (A, O, K, S), for a dense model."""
    T, Z = dense_stack(m, "T"), dense_stack(m, "Z")
    M = m.discount * T[:, None, :, :] * np.transpose(Z, (0, 2, 1))[:, :, None, :]  # (A, O, S, S')
    return np.einsum("aosp,kp->aoks", M, V) + m.R[:, None, None, :] / m.n_observations


def backup(
    m: Pomdp,
    V: np.ndarray,
    *,
    epsilon: float,
    scale: float = 1.0,
    points: np.ndarray | None = None,
    deadline: float | None = None,
    pruned: bool = True,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """H V by incremental pruning: (vectors (K', S), actions (K',), witnesses (k, S)).

    ``m`` must be dense. With ``pruned=False`` nothing is pruned (the full |A|·K^|O| cross sum,
    for tests); the witnesses are then empty.
    """
    G = projections(m, V)
    S = m.n_states
    samples = sample_beliefs(S, SEEDS_PER_STATE * S)
    points = samples if points is None else np.vstack([points, samples])

    def keep(X: np.ndarray) -> np.ndarray:
        if not pruned:
            return X
        return X[prune(X, epsilon=epsilon, scale=scale, points=points, deadline=deadline)[0]]

    parts, acts = [], []
    for a in range(m.n_actions):
        acc = keep(G[a, 0])
        for o in range(1, m.n_observations):
            nxt = keep(G[a, o])
            acc = keep((acc[:, None, :] + nxt[None, :, :]).reshape(-1, S))
        parts.append(acc)
        acts.append(np.full(acc.shape[0], a))
    allV, allA = np.vstack(parts), np.concatenate(acts)
    if not pruned:
        return allV, allA, np.empty((0, S))
    idx, wit = prune(allV, epsilon=epsilon, scale=scale, points=points, deadline=deadline)
    return allV[idx], allA[idx], wit


# -- the solver ------------------------------------------------------------------------------
def _check(m: Pomdp, horizon: int | None) -> None:
    if horizon is not None and (isinstance(horizon, bool) or not isinstance(horizon, int) or horizon < 1):
        raise ValueError(f"exact: horizon {horizon!r}, expected an integer >= 1 or None")
    if horizon is None and m.discount >= 1.0:
        raise ValueError(
            f"exact: model '{m.name}' has discount 1, so there is no infinite-horizon value to converge to; "
            "expected horizon (a finite horizon)"
        )


def _discounted_sum(gamma: float, n: int) -> float:
    """Σ_{t<n} γ^t."""
    return float(n) if gamma == 1.0 else (1.0 - gamma**n) / (1.0 - gamma)


def solve(m: Pomdp, stop: Stop = Stop(), *, horizon: int | None = None) -> ExactSolution:
    """Exact value iteration (module doc): to ``stop``'s precision (γ < 1) or for ``horizon`` steps.

    Sparse models are made dense first. ``meta`` records solver "exact", bound ("lower"; "none"
    for a finite horizon), iterations, residual, error_bound (a sup-norm bound on the error of
    V_t), converged, horizon, epsilon, vectors, lower, upper, timed_out, interrupted, elapsed_s.
    """
    _check(m, horizon)
    clock = Anytime("exact", stop, precision=BOUND_PRECISION)
    precision, deadline = clock.precision, clock.deadline()
    if m.sparse:
        log.info("exact: making the sparse model '%s' (%d states) dense", m.name, m.n_states)
    md = m.to_dense()
    gamma, nO, b0 = md.discount, md.n_observations, md.initial
    span = float(md.R.max() - md.R.min())
    if horizon is None:
        scale = span / (1.0 - gamma)
        tight = Stop(precision=max(1e-12, 1e-9 * scale))
        V0 = blind_policy(md, tight).vectors
        A0 = np.arange(md.n_actions)
        U = fast_informed_bound(md, tight).vectors
    else:
        scale = span * _discounted_sum(gamma, horizon)
        V0, A0, U = np.zeros((1, md.n_states)), np.zeros(1, dtype=int), None
    scale = max(scale, 1e-300)
    eps = EPSILON * scale
    loss = 2 * nO * eps  # what one backup's pruning can lose at any belief
    D = None if U is None else sup_difference(U, V0, scale=scale)
    best_floor = float(np.max(np.min(md.R, axis=1)))

    def bounds(V: np.ndarray, t: int, r: float) -> tuple[float, float, float]:
        low = float(np.max(V @ b0))
        if horizon is not None:
            n = horizon - t
            lo = low + gamma**t * _discounted_sum(gamma, n) * best_floor
            hi = low + gamma**t * _discounted_sum(gamma, n) * float(md.R.max()) + loss * _discounted_sum(gamma, t)
            return lo, hi, hi - lo
        assert U is not None and D is not None, "no upper bound"  # invariant: both are set without a horizon
        err = gamma**t * D + loss / (1.0 - gamma)
        if t >= 1:
            err = min(err, loss + gamma * (r + loss) / (1.0 - gamma))
        return low, min(low + err, float(np.max(U @ b0))), err

    lo, hi, err = bounds(V0, 0, math.inf)
    state = (V0, A0, np.eye(md.n_states), 0, math.inf, lo, hi, err)
    timed_out = interrupted = converged = False
    try:
        while horizon is None or state[3] < horizon:
            V, A, W, t, *_ = state
            nV, nA, nW = backup(md, V, epsilon=eps, scale=scale, points=W, deadline=deadline)
            r = sup_norm(nV, V, scale=scale, deadline=deadline)
            lo, hi, err = bounds(nV, t + 1, r)
            state = (nV, nA, nW, t + 1, r, lo, hi, err)
            clock.report(t + 1, r, vectors=nV.shape[0])
            if horizon is None and err < precision:
                converged = True
                break
            if clock.expired():
                timed_out = True
                break
            if clock.spent(t + 1):
                break
    except _Deadline:
        timed_out = True
    except KeyboardInterrupt:
        interrupted = True
        log.warning("exact: interrupted; returning the value function of iteration %d", state[3])
    V, A, _, t, r, lo, hi, err = state
    if horizon is not None:
        converged = t == horizon
    meta = {
        "solver": "exact",
        "bound": "lower" if horizon is None else "none",
        "model": md.name,
        "discount": gamma,
        "precision": float(precision),
        "iterations": int(t),
        "residual": float(r),
        "error_bound": float(err),
        "converged": bool(converged),
        "horizon": horizon,
        "epsilon": float(eps),
        "vectors": int(V.shape[0]),
        "lower": float(lo),
        "upper": float(hi),
        "timed_out": bool(timed_out),
        "interrupted": bool(interrupted),
        "elapsed_s": float(clock.elapsed()),
    }
    if not converged:
        log.info("exact: '%s' stopped after %d iterations, bound gap %.3g", md.name, t, err)
    return ExactSolution(AlphaPolicy(V, A, meta), float(lo), float(hi))
