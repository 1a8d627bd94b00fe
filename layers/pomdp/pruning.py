"""Compact alpha-vector policies: the vectors a written policy needs, and no others.

Indexing follows :mod:`layers.pomdp.policy`: Γ (K, S) with one action per vector. A policy
acts at b with the action of its *first* maximising vector, k*(b) = min argmax_k Γ_k · b
(``np.argmax``), and V_Γ(b) = Γ_{k*(b)} · b.

Two prunings; neither changes V_Γ(b_0) or the action at b_0:

1. Pointwise dominance (:func:`never_first`), everywhere. Vector i is the first maximum at no
   belief if an earlier vector j < i has Γ_j ≥ Γ_i in every state (on a tie the earlier one is
   first), or any vector j has Γ_j > Γ_i in every state (then Γ_j · b > Γ_i · b for every b).
   All such vectors go at once: both relations are transitive into each other (j ≥ i with j
   earlier and k > j give k > i; k ≥ j ≥ i with k < j < i give k ≥ i, k earlier), so every
   chain of removals ends at a kept vector that is first wherever a removed one was a maximum.
   So V_Γ and k*'s action are unchanged at every belief.

2. Reachable use (:func:`compact`). The policy is run from b_0 (``runs`` simulated runs of
   ``horizon`` steps, :func:`layers.pomdp.simulate.walk`, acting with the *full* Γ) and the
   first maximiser k*(b) of every belief met is kept, in the original order; then rounds of
   fresh runs add the first maximisers they meet that are missing, until a whole round adds
   none (or ``rounds`` rounds). At every belief sampled, the compact policy's first maximiser
   is the full one's (a kept vector earlier than k*(b) tying with it would contradict k*(b)
   being first), so V and the action there are the full policy's; in particular at b_0.
   Between the sampled beliefs V can only fall, which is why a solver's reported lower bound
   is the compact policy's own V(b_0) (the same number). Every kept vector is still the value
   of a conditional plan, so V_compact(b) ≤ V*(b) everywhere.

Why the action at the beliefs the policy meets is what matters: the full policy of a
point-based solver earns at least V_Γ(b_0) when executed (:class:`layers.pomdp.backup.Lower`);
the compact one takes the same action on every belief sampled, so runs that meet only such
beliefs are the same runs. ``meta["compact"]`` says how many beliefs were checked and how many
of the last round's fresh beliefs needed a vector that had been left out (0 when the rounds
ended by themselves).
"""

from __future__ import annotations

import hashlib
import logging
import math
import time

import numpy as np
import scipy.sparse as sp

from layers.pomdp.backup import BLOCK_ELEMENTS
from layers.pomdp.model import Pomdp
from layers.pomdp.policy import AlphaPolicy
from layers.pomdp.simulate import walk

log = logging.getLogger(__name__)

DOMINANCE_PAIRS = 1e8
"""Largest K² for which the pairwise dominance test runs (about a second for K = 5,000)."""


def never_first(Gamma: np.ndarray, *, max_pairs: float = DOMINANCE_PAIRS) -> np.ndarray:
    """Mask (K,) of the vectors that are the first maximum at no belief (module doc, 1).

    Pairs are ruled out state by state (the states where the vectors differ most first) while
    many are left, then checked pair by pair. When K² exceeds ``max_pairs`` only exact
    duplicates (all but the first copy) are found.
    """
    K, S = Gamma.shape
    out = np.zeros(K, dtype=bool)
    if float(K) * K > max_pairs:
        _, first = np.unique(Gamma, axis=0, return_index=True)
        out[np.setdiff1d(np.arange(K), first)] = True
        return out
    step = max(1, BLOCK_ELEMENTS // max(1, K))
    order = np.argsort(-Gamma.std(axis=0), kind="stable")  # the states that separate vectors most first
    for lo in range(0, K, step):
        rows = np.arange(lo, min(K, lo + step))
        cand = np.ones((rows.size, K), dtype=bool)  # cand[i, j]: Γ_j ≥ Γ_i in the states seen so far
        for s in order:  # dense while many pairs are left, then pair by pair
            cand &= Gamma[None, :, s] >= Gamma[rows, s][:, None]
            if np.count_nonzero(cand) < 0.01 * cand.size:
                break
        i, j = np.nonzero(cand)
        pair = max(1, BLOCK_ELEMENTS // max(1, S))
        for p0 in range(0, i.size, pair):  # the pairs left, checked in every state
            a, b = rows[i[p0:p0 + pair]], j[p0:p0 + pair]
            d = Gamma[b] - Gamma[a]
            weak = (d >= 0).all(axis=1) & (b < a)
            strict = (d > 0).all(axis=1)
            out[a[weak | strict]] = True
    return out


def default_horizon(discount: float) -> int:
    """Steps after which γ^t < 10⁻³ (135 at γ = 0.95), at most 1,000."""
    if discount <= 0.0:
        return 1
    if discount >= 1.0:
        return 1000
    return int(min(1000, max(1, math.ceil(math.log(1e-3) / math.log(discount)))))


def first_max(B: np.ndarray | sp.csr_array, Gamma: np.ndarray) -> np.ndarray:
    """k*(b) for every row of B (dense or csr), in blocks of beliefs."""
    N = B.shape[0]
    out = np.empty(N, dtype=np.int64)
    step = max(1, BLOCK_ELEMENTS // max(1, Gamma.shape[0]))
    for lo in range(0, N, step):
        out[lo:lo + step] = np.argmax(np.asarray(B[lo:lo + step] @ Gamma.T), axis=1)
    return out


def compact(
    m: Pomdp, policy: AlphaPolicy, rng: np.random.Generator, *, runs: int = 100, horizon: int | None = None,
    rounds: int = 10, reachable: bool = True,
) -> AlphaPolicy:
    """``policy`` with the vectors it needs (module doc); with ``reachable=False`` only the
    pointwise dominance pruning (which changes V and the action nowhere).

    The result keeps the original order and meta, with ``meta["compact"]``: the vector counts
    before and after, the runs and steps simulated, the beliefs checked, and ``missing_last``,
    the beliefs of the last round whose first maximiser had been left out.
    """
    start = time.perf_counter()
    policy.check(m.n_states, m.n_actions)
    G, A = policy.vectors, policy.actions
    keep = np.flatnonzero(~never_first(G))
    info: dict = {"from": len(policy), "dominance": int(keep.size)}
    if reachable:
        keep, seen = _reachable(m, G[keep], A[keep], keep, rng, runs=runs,
                                horizon=horizon or default_horizon(m.discount), rounds=rounds)
        info.update(seen)
    info["vectors"] = int(keep.size)
    info["time_s"] = time.perf_counter() - start
    log.info("compacted the policy from %d to %d vectors in %.2f s", len(policy), keep.size, info["time_s"])
    return AlphaPolicy(G[keep], A[keep], {**policy.meta, "compact": info})


def _reachable(
    m: Pomdp, G: np.ndarray, A: np.ndarray, index: np.ndarray, rng: np.random.Generator, *, runs: int,
    horizon: int, rounds: int,
) -> tuple[np.ndarray, dict]:
    """The rows of ``index`` (G = Γ[index]) that are the first maximum at some belief met by the
    policy, and what was simulated (module doc, 2)."""
    kept = np.zeros(len(G), dtype=bool)
    kept[first_max(m.initial[None, :], G)] = True
    known: dict[bytes, int] = {}  # first maximiser of each belief met before, by digest (runs revisit many)
    beliefs, missing, done = 0, 0, 0
    for done in range(1, rounds + 1):
        before = kept.copy()  # a round counts the beliefs whose first maximiser it had to add
        missing = 0

        def choose(t: int, B) -> np.ndarray:
            nonlocal beliefs, missing
            if not isinstance(B, np.ndarray):  # a csr batch (large sparse model): products are cheap
                k = first_max(B, G)
                keys = None
            else:
                keys = [hashlib.blake2b(row.tobytes(), digest_size=16).digest() for row in B]
                k = np.array([known.get(key, -1) for key in keys], dtype=np.int64)
            new = np.flatnonzero(k < 0)
            if new.size and keys is not None:
                k[new] = first_max(B[new], G)
                known.update(zip((keys[i] for i in new), k[new].tolist()))
            beliefs += len(k)
            missing += int(np.count_nonzero(~before[k]))
            kept[k] = True
            return A[k]

        for _ in walk(m, choose, runs=runs, horizon=horizon, rng=rng):
            pass
        if missing == 0 and done > 1:
            break
    return index[np.flatnonzero(kept)], {"runs": runs, "horizon": horizon, "rounds": done, "beliefs": beliefs,
                                          "missing_last": missing}
