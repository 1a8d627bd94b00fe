"""The point-based Bellman backup, vectorised over beliefs, and the pruning of alpha vectors.

Indexing follows :mod:`layers.pomdp.model`: ``T[a, s, s']``, ``Z[a, s', o]``, ``R[a, s]``; a set
of alpha vectors is Γ (K, S) with one action per vector; beliefs are rows of B (N, S).

The backup of Γ at a belief b (Pineau, Gordon, Thrun 2003, eq. 5-7) is

    α_ao^k = T[a] (Z[a][:, o] ⊙ Γ_k)                 (S,)  the projection of vector k
    k*(b, a, o) = argmax_k b · α_ao^k
    α_a^b = R[a] + γ Σ_o α_ao^{k*(b, a, o)}
    backup(b) = α_{a*}^b with a* = argmax_a b · α_a^b.

The argmax never needs the projections themselves: b · T[a] (Z[a][:, o] ⊙ Γ_k) =
((b T[a]) ⊙ Z[a][:, o]) · Γ_k, so for a block of beliefs and one action the (N, O, S) array of
unnormalised successors J[n, o, s'] = (B T[a])[n, s'] Z[a, s', o] is multiplied by Γᵀ in one
product (N·O, S) @ (S, K), and the chosen vectors are gathered and summed over o
(g[n, s'] = Σ_o Z[a, s', o] Γ[k*(n, o), s']) before one product with T[a] (dense or sparse):
α_a = R[a] + γ (T[a] gᵀ)ᵀ. That costs N·O·S·K per action instead of the A·O·S·S·K of projecting
every vector, and only the columns in the successors' support take part (beliefs of large
models such as RockSample are sparse).

Every vector made this way is the value of a conditional plan, so if Γ holds values of plans
(a lower bound, e.g. the blind policies of :mod:`layers.pomdp.bounds`), so does every backup, and
max_k Γ_k · b ≤ V*(b) stays true whatever is backed up or pruned.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from layers.pomdp.anytime import Anytime
from layers.pomdp.model import ModelError, Pomdp
from layers.pomdp.policy import AlphaPolicy

log = logging.getLogger(__name__)

BLOCK_ELEMENTS = 1 << 21
"""Largest temporary array (in floats, 16 MB) a backup or prune builds at once."""

POINT_BYTES = 2e8
"""Memory for a store of beliefs or vectors (the trial solvers' points, pool, vectors, archive)."""


def store_size(n_states: int) -> int:
    """How many beliefs or vectors of this size a store holds: POINT_BYTES of them, 1,000 to 200,000."""
    return int(max(1000, min(200_000, POINT_BYTES // (8 * n_states))))


@dataclass(frozen=True)
class Solution:
    """What a point-based solver returns: its policy and honest bounds at the initial belief."""

    policy: AlphaPolicy
    lower: float
    upper: float | None


class Dynamics:
    """The model's matrices in the layout the backups use, built once per solve.

    ``T[a]`` (S, S') dense or csr, ``Z[a]`` (S', O) dense, ``ZT[a]`` = Z[a]ᵀ (O, S') contiguous.
    """

    def __init__(self, m: Pomdp) -> None:
        self.m = m
        self.T = [m.trans(a) for a in range(m.n_actions)]
        self.Z = [np.ascontiguousarray(m.obs_dense(a)) for a in range(m.n_actions)]
        self.ZT = [np.ascontiguousarray(z.T) for z in self.Z]
        self.R = m.R
        self.gamma = m.discount
        self.nS, self.nA, self.nO = m.n_states, m.n_actions, m.n_observations
        self.dense = None if m.sparse else np.asarray(m.T)  # (A, S, S'): one product for all actions
        # T[a]ᵀ as csr: b T[a] = (T[a]ᵀ bᵀ)ᵀ without scipy transposing T[a] at every call
        self.Tt = [sp.csr_array(t.T) for t in self.T] if m.sparse else None
        self.ZTs = np.stack(self.ZT)  # (A, O, S')
        self.all_columns = np.arange(self.nS)
        self.Tcat = None  # row s·A + a is T[a][s] (sparse models; see local_successors)
        if m.sparse:
            order = np.arange(self.nS * self.nA).reshape(self.nA, self.nS).T.ravel()  # s·A + a -> a·S + s
            self.Tcat = sp.csr_array(sp.vstack(self.T, format="csr")[order])
            self.Tcat.sort_indices()

    def predict(self, B: np.ndarray, a: int) -> np.ndarray:
        """(B T[a]) for beliefs B (N, S) -> (N, S')."""
        if self.Tt is not None:
            return np.asarray(self.Tt[a] @ B.T).T
        return np.asarray(B @ self.T[a])

    def successors(self, b: np.ndarray) -> np.ndarray:
        """J[a, o, s'] = Z[a, s', o] Σ_s T[a, s, s'] b(s) for one belief: (A, O, S), unnormalised.

        P(o | b, a) = J[a, o].sum(), and the successor belief is J[a, o] / P(o | b, a).
        """
        if self.dense is not None:
            return np.einsum("s,ast->at", b, self.dense)[:, None, :] * self.ZTs
        J = np.empty((self.nA, self.nO, self.nS))
        for a in range(self.nA):
            J[a] = self.predict(b[None, :], a) * self.ZT[a]
        return J

    def local_successors(self, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """J restricted to the states successors can reach: (J[:, :, cols], cols), cols sorted.

        For a sparse model the rows T[a][s] of the states s in b's support are gathered from one
        csr matrix whose row s·A + a is T[a][s], so the cost is that of the few non-zeros involved
        rather than A products over all S states (RockSample_7_8: 256 of 12,545 states in b).
        Dense models take every column.
        """
        if self.Tcat is None:
            return self.successors(b), self.all_columns
        sup = np.flatnonzero(b)
        rows = (sup[:, None] * self.nA + np.arange(self.nA)[None, :]).ravel()
        start = self.Tcat.indptr[rows]
        count = self.Tcat.indptr[rows + 1] - start
        total = int(count.sum())
        first = np.cumsum(count) - count
        at = np.repeat(start - first, count) + np.arange(total)
        col = self.Tcat.indices[at]
        weight = self.Tcat.data[at] * np.repeat(np.repeat(b[sup], self.nA), count)
        act = np.repeat(np.tile(np.arange(self.nA), sup.size), count)
        cols, pos = np.unique(col, return_inverse=True)
        nc = cols.size
        pred = np.bincount(act * nc + pos, weights=weight, minlength=self.nA * nc).reshape(self.nA, nc)
        return pred[:, None, :] * self.ZTs[:, :, cols], cols

    def back(self, a: int, g: np.ndarray) -> np.ndarray:
        """R[a] + γ (T[a] gᵀ)ᵀ for g (N, S')."""
        return self.R[a] + self.gamma * np.asarray(self.T[a] @ g.T).T


@dataclass(frozen=True)
class Backed:
    """The backups at N beliefs: one vector (N, S), its action (N,), its value at its belief (N,)
    and the rows of Γ it is made of, refs[n, o] = k*(b_n, a_n, o) (N, O)."""

    vectors: np.ndarray
    actions: np.ndarray
    values: np.ndarray
    refs: np.ndarray


def _support(X: np.ndarray, n: int) -> np.ndarray | slice:
    """The columns where some row of X (…, S) is non-zero, or all columns when that is most."""
    cols = np.flatnonzero(X.reshape(-1, n).any(axis=0))
    return slice(None) if cols.size > 0.6 * n else cols


def _best(dyn: Dynamics, P: np.ndarray, a: int, Gamma: np.ndarray) -> np.ndarray:
    """k*(n, o) = argmax_k (P[n] ⊙ Z[a][:, o]) · Γ_k for predicted beliefs P (N, S'): (N, O).

    Dense P: the successors J (N, O, S') times Γᵀ, over the columns in P's support. Sparse P
    (beliefs of large sparse models, in batches large enough to pay for M): P as csr times
    M[s', (o, k)] = Z[a, s', o] Γ_k(s'), built for a block of vectors at a time, which costs
    (S + nnz(P))·O·K instead of N·O·|support|·K.
    """
    N, S = P.shape
    O, K = dyn.nO, Gamma.shape[0]
    nnz = np.count_nonzero(P)
    cols = _support(P, S)
    width = S if isinstance(cols, slice) else cols.size
    # the csr product costs building M (S·O·K, elementwise: about 5 times a BLAS flop) and
    # nnz·O·K; the dense one N·O·width·K in BLAS
    if N > 1 and nnz <= 0.1 * P.size and 5 * S + nnz < N * width:
        Ps = sp.csr_array(P)
        kb = max(1, BLOCK_ELEMENTS // max(1, S * O, N * O))
        best = np.zeros((N, O), dtype=np.int64)
        top = np.full((N, O), -np.inf)
        for k0 in range(0, K, kb):
            G = Gamma[k0:k0 + kb]
            M = (dyn.Z[a][:, :, None] * G.T[:, None, :]).reshape(S, -1)  # (S', O·kb)
            V = np.asarray(Ps @ M).reshape(N, O, -1)
            arg = V.argmax(axis=2)
            val = np.take_along_axis(V, arg[:, :, None], axis=2)[:, :, 0]
            up = val > top
            best[up], top[up] = k0 + arg[up], val[up]
        return best
    J = P[:, None, :] * dyn.ZT[a][None, :, :]  # (N, O, S')
    vals = J[:, :, cols].reshape(N * O, -1) @ Gamma[:, cols].T  # (N·O, K)
    return np.argmax(vals, axis=1).reshape(N, O)


def _action_backup(dyn: Dynamics, B: np.ndarray, a: int, Gamma: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """α_a^b for every row b of B (N, S) and one action: (N, S), with k* (N, O); see the module doc."""
    best = _best(dyn, dyn.predict(B, a), a, Gamma)
    g = np.einsum("nos,os->ns", Gamma[best], dyn.ZT[a])  # Σ_o Z[a, s', o] Γ[k*(n, o), s']
    return dyn.back(a, g), best


def backup(dyn: Dynamics, B: np.ndarray, Gamma: np.ndarray) -> Backed:
    """The point-based backup of Γ (K, S) at every belief of B (N, S), in blocks of beliefs."""
    B = np.atleast_2d(B)
    N, S = B.shape
    K = Gamma.shape[0]
    step = max(1, BLOCK_ELEMENTS // max(1, dyn.nO * max(S, K)))
    vectors = np.empty((N, S))
    actions = np.empty(N, dtype=np.int64)
    values = np.full(N, -np.inf)
    refs = np.zeros((N, dyn.nO), dtype=np.int64)
    for lo in range(0, N, step):
        Bb = B[lo:lo + step]
        for a in range(dyn.nA):
            alpha, best = _action_backup(dyn, Bb, a, Gamma)
            v = np.einsum("ns,ns->n", alpha, Bb)
            better = v > values[lo:lo + step]
            idx = lo + np.flatnonzero(better)
            vectors[idx] = alpha[better]
            actions[idx] = a
            values[idx] = v[better]
            refs[idx] = best[better]
    return Backed(vectors, actions, values, refs)


def backup_one(
    dyn: Dynamics, b: np.ndarray, J: np.ndarray, Gamma: np.ndarray, cols: np.ndarray | None = None,
) -> tuple[np.ndarray, int, float, np.ndarray, np.ndarray]:
    """The backup at one belief b whose successors J (A, O, S) are already known (trial solvers);
    with ``cols``, J is (A, O, len(cols)) over those states only (:meth:`Dynamics.local_successors`).

    Returns (vector, action, its value at b, W, refs) with W[a, o] = max_k J[a, o] · Γ_k, which
    is P(o | b, a) · V_Γ(τ(b, a, o)), so that the lower-bound Q-value is b · R[a] + γ Σ_o W[a, o],
    and refs (O,) the rows of Γ the vector is made of. Only the best action's vector is built
    (its value is that Q-value, so the others need not be).
    """
    support: np.ndarray | slice | None = cols
    if support is None:
        support = _support(J, dyn.nS)
        J = J[:, :, support]
    G = Gamma if isinstance(support, slice) or support.size == dyn.nS else Gamma[:, support]
    vals = J.reshape(dyn.nA * dyn.nO, -1) @ G.T  # (A·O, K)
    best = np.argmax(vals, axis=1)
    W = vals[np.arange(best.size), best].reshape(dyn.nA, dyn.nO)
    best = best.reshape(dyn.nA, dyn.nO)
    top = int(np.argmax(dyn.R @ b + dyn.gamma * W.sum(axis=1)))
    g = np.einsum("os,os->s", Gamma[best[top]], dyn.ZT[top])  # Σ_o Z[a, s', o] Γ[k*(a, o), s']
    alpha = dyn.back(top, g[None, :])[0]
    return alpha, top, float(alpha @ b), W, best[top]


def values(B: np.ndarray, Gamma: np.ndarray) -> np.ndarray:
    """max_k Γ_k · b for every row of B (N, S), in blocks."""
    B = np.atleast_2d(B)
    out = np.empty(B.shape[0])
    step = max(1, BLOCK_ELEMENTS // max(1, Gamma.shape[0]))
    for lo in range(0, B.shape[0], step):
        out[lo:lo + step] = (B[lo:lo + step] @ Gamma.T).max(axis=1)
    return out


def used(Gamma: np.ndarray, B: np.ndarray) -> np.ndarray:
    """Mask (K,) of the vectors that are the maximum (the first one, on ties) at some row of B."""
    keep = np.zeros(Gamma.shape[0], dtype=bool)
    step = max(1, BLOCK_ELEMENTS // max(1, Gamma.shape[0]))
    for lo in range(0, B.shape[0], step):
        keep[np.argmax(B[lo:lo + step] @ Gamma.T, axis=1)] = True
    return keep


def dominated(Gamma: np.ndarray, *, max_work: float = 2e8) -> np.ndarray:
    """Mask (K,) of vectors pointwise dominated by another (β ≥ α in every state; of equal
    vectors all but the first). Removing them changes max_k Γ_k · b nowhere. When K²·S exceeds
    ``max_work`` only exact duplicates are found (the pairwise test would cost too much)."""
    K, S = Gamma.shape
    out = np.zeros(K, dtype=bool)
    _, first = np.unique(Gamma, axis=0, return_index=True)
    out[np.setdiff1d(np.arange(K), first)] = True
    if float(K) * K * S > max_work:
        return out
    step = max(1, BLOCK_ELEMENTS // max(1, K * S))
    live = ~out
    for lo in range(0, K, step):
        G = Gamma[lo:lo + step]
        ge = np.all(Gamma[None, :, :] >= G[:, None, :], axis=2)  # ge[i, j]: Γ_j ≥ G_i everywhere
        gt = np.any(Gamma[None, :, :] > G[:, None, :], axis=2)
        ge &= gt & live[None, :]
        out[lo:lo + step] |= ge.any(axis=1)
    return out


class Lower:
    """The lower bound: alpha vectors Γ (K, S) in a growing store, with their actions and what
    each is made of.

    A backed-up vector is α = R[a] + γ Σ_o T[a] (Z[a][:, o] ⊙ Γ_{k_o}); ``refs[k, o]`` holds the
    id of Γ_{k_o} (the blind vectors refer to themselves). The greedy policy of a set of vectors
    earns at least its value at b_0 if every part Γ_{k_o} of a vector in the set is in the set
    too (then V_Γ ≥ Γ_{k_o} everywhere, and the one-step look-ahead never falls below V_Γ).
    Pruning to the vectors maximal at stored beliefs alone breaks that (on TagAvoid such a policy
    earned a whole point less than its bound), so pruned vectors that some kept vector is made
    of, transitively, move to an archive: out of the backups (which stay fast), but in the policy.
    """

    def __init__(self, vectors: np.ndarray, actions: np.ndarray, capacity: int, n_obs: int) -> None:
        S = vectors.shape[1]
        capacity = max(capacity, 2 * len(vectors) + 16)
        self.capacity = capacity
        self.G = np.empty((capacity, S))
        self.a = np.empty(capacity, dtype=np.int64)
        self.ids = np.empty(capacity, dtype=np.int64)  # increasing along the store
        self.refs = np.empty((capacity, n_obs), dtype=np.int64)
        k = len(vectors)
        self.G[:k], self.a[:k] = vectors, actions
        self.ids[:k] = np.arange(k)
        self.refs[:k] = np.arange(k)[:, None]
        self.next_id = k
        self.n = k
        self.pruned_at = k
        self.archive = (np.empty((0, S)), np.empty(0, dtype=np.int64), np.empty(0, dtype=np.int64),
                        np.empty((0, n_obs), dtype=np.int64))  # vectors, actions, ids, refs
        self.archive_full = False

    @property
    def vectors(self) -> np.ndarray:
        return self.G[:self.n]

    @property
    def actions(self) -> np.ndarray:
        return self.a[:self.n]

    def policy(self) -> tuple[np.ndarray, np.ndarray]:
        """The policy's vectors and actions: the active ones and the archive."""
        return np.vstack([self.vectors, self.archive[0]]), np.concatenate([self.actions, self.archive[1]])

    def values(self, B: np.ndarray) -> np.ndarray:
        return (np.atleast_2d(B) @ self.vectors.T).max(axis=1)

    def add(self, alpha: np.ndarray, action: int, rows: np.ndarray) -> None:
        """Add a vector made of the active rows ``rows`` (O,); dropped when the store is full."""
        self.add_many(alpha[None, :], np.array([action]), rows[None, :])

    def add_many(self, vectors: np.ndarray, actions: np.ndarray, rows: np.ndarray) -> None:
        k = min(len(vectors), self.G.shape[0] - self.n)
        sl = slice(self.n, self.n + k)
        self.G[sl], self.a[sl], self.refs[sl] = vectors[:k], actions[:k], self.ids[rows[:k]]
        self.ids[sl] = self.next_id + np.arange(k)
        self.next_id += k
        self.n += k

    def prune(self, B: np.ndarray, delta: float = 0.0) -> None:
        """Keep active the vectors within δ of the maximum at some row of B (and not pointwise
        dominated); archive the others that a kept vector is made of, transitively; drop the rest."""
        G = self.vectors
        if delta > 0:
            V = B @ G.T
            keep = (V >= V.max(axis=1, keepdims=True) - delta).any(axis=0)
        else:
            keep = used(G, B)
        rows = np.flatnonzero(keep)
        keep[rows[dominated(G[rows])]] = False
        av, aa, ai, ar = self.archive
        ids = np.concatenate([self.ids[:self.n], ai])
        refs = np.vstack([self.refs[:self.n], ar])
        order = np.argsort(ids, kind="stable")
        live = np.concatenate([keep, np.zeros(len(ai), dtype=bool)])
        frontier = live.copy()
        while frontier.any():
            parts = order[np.searchsorted(ids[order], refs[frontier].ravel())]
            new = np.zeros(len(ids), dtype=bool)
            new[parts] = True
            frontier = new & ~live
            live |= new
        arch = np.flatnonzero(live[self.n:])
        held = np.flatnonzero(live[:self.n] & ~keep)
        nv = np.vstack([G[held], av[arch]])
        if nv.shape[0] * G.shape[1] * 8 > POINT_BYTES and not self.archive_full:
            self.archive_full = True
            log.warning("lower bound: the archive of vectors that others are made of exceeds %.0f MB; "
                        "the policy may now earn less than its lower bound", POINT_BYTES / 1e6)
        if not self.archive_full:
            self.archive = (nv, np.concatenate([self.a[held], aa[arch]]),
                            np.concatenate([self.ids[held], ai[arch]]), np.vstack([self.refs[held], ar[arch]]))
        rows = np.flatnonzero(keep)
        k = rows.size
        self.G[:k], self.a[:k], self.ids[:k], self.refs[:k] = self.G[rows], self.a[rows], self.ids[rows], self.refs[rows]
        self.n = k
        self.pruned_at = k

    def full(self) -> bool:
        return self.n >= self.G.shape[0] - 1 or self.n > 2 * self.pruned_at + 64


def check(who: str, m: Pomdp, rng: np.random.Generator) -> None:
    """Raise unless the solver can run: point-based solvers need a Generator and γ < 1."""
    if not isinstance(rng, np.random.Generator):
        raise ValueError(f"{who}: rng {rng!r}, expected a numpy.random.Generator")
    if m.discount >= 1.0:
        raise ModelError(
            f"{who}: model '{m.name}' has discount {m.discount:g}; point-based solvers need a discount < 1 "
            "(their bounds and stopping rule rely on it)"
        )


def solution(
    m: Pomdp, Gamma: np.ndarray, actions: np.ndarray, *, solver: str, upper: float | None, iterations: int,
    beliefs: int, clock: Anytime, interrupted: bool, **extra: object,
) -> Solution:
    """The AlphaPolicy and its Solution; ``lower`` is max_k Γ_k · b_0 of exactly these vectors."""
    lower = float(values(m.initial, Gamma)[0])
    if upper is not None and upper < lower:  # rounding only: both are valid bounds
        upper = max(upper, lower)
    meta = {
        "solver": solver, "bound": "lower", "model": m.name, "discount": m.discount,
        "precision": float(clock.precision), "lower": lower, "upper": upper,
        "iterations": int(iterations), "beliefs": int(beliefs), "vectors": int(Gamma.shape[0]),
        "time": float(clock.elapsed()), "interrupted": bool(interrupted), **extra,
    }
    return Solution(AlphaPolicy(Gamma.copy(), np.asarray(actions).copy(), meta), lower, upper)
