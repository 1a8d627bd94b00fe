"""Point-Based Value Iteration (Pineau, Gordon, Thrun 2003), anytime.

Indexing follows :mod:`layers.pomdp.model`. PBVI keeps a set B of reachable beliefs, starting
with {b_0}, and a set Γ of alpha vectors, starting with the blind policies (a lower bound):

1. Value update: Γ ← {backup(Γ, b) : b ∈ B} (:func:`layers.pomdp.backup.backup`, all beliefs in
   one vectorised call). Where a backup is worth less at its belief than the old Γ, the old
   maximising vector is kept instead, so max_k Γ_k · b never decreases on B (in particular at
   b_0, so the reported lower bound only grows). Old vectors that the new ones are made of stay
   in the policy (:class:`layers.pomdp.backup.Lower`), so that its greedy execution earns at
   least its value. Rounds repeat until no value on B changes by
   more than precision·(1 − γ)/γ, or ``sweeps`` rounds.
2. Belief expansion by stochastic simulation with explorative actions (SSEA): for each b ∈ B and
   each action a, one successor b_a = τ(b, a, o) with s ~ b, s' ~ T[a, s, ·], o ~ Z[a, s', ·]; of
   the A successors of b, the one farthest from B (L1 distance, or Euclidean when the L1
   comparison would cost more than ``distance_work`` operations) is added. B at most doubles.

Bounds: lower = max_k Γ_k · b_0 (true, as every vector is the value of a conditional plan);
upper = the fast informed bound at b_0 (:mod:`layers.pomdp.bounds`), fixed during the solve.

Stopping: the time limit, the gap upper − lower below ``precision`` (default 1e-3), an interrupt
(Ctrl-C: the best policy so far is returned with ``meta["interrupted"] = True``), or when B has
reached ``max_beliefs`` (or stopped growing) and the values on B have converged, or after
``max_iterations`` value-update rounds (default 2,000), so it always ends. The precision, time
limit and rounds are the :class:`~layers.pomdp.anytime.Stop` given to ``solve``.
"""

from __future__ import annotations

import logging
import math

import numpy as np

from layers.pomdp import bounds
from layers.pomdp.anytime import SEARCH_PRECISION, Anytime, Stop
from layers.pomdp.backup import BLOCK_ELEMENTS, Dynamics, Lower, Solution, backup, check, solution, store_size
from layers.pomdp.belief import update_batch
from layers.pomdp.model import Pomdp
from layers.pomdp.simulate import RowSampler, Sampler

log = logging.getLogger(__name__)


def sample_successors(m: Pomdp, sampler: Sampler, B: np.ndarray, a: int, rng: np.random.Generator) -> np.ndarray:
    """One simulated successor τ(b, a, o) per row of B (N, S): s ~ b, s' ~ T[a, s], o ~ Z[a, s']."""
    n = len(B)
    s = RowSampler(B).sample(np.arange(n), rng.random(n))
    s2 = sampler.trans[a].sample(s, rng.random(s.size))
    o = sampler.obs[a].sample(s2, rng.random(s.size))
    return update_batch(m, B, a, o)


def distances(C: np.ndarray, B: np.ndarray, *, distance_work: float = 3e8) -> np.ndarray:
    """min_b ‖c − b‖ for every row c of C (L1; squared Euclidean when L1 would be too costly)."""
    N, S = C.shape
    if float(N) * B.shape[0] * S > distance_work:
        sq = (C * C).sum(1)[:, None] + (B * B).sum(1)[None, :] - 2.0 * (C @ B.T)
        return np.maximum(sq.min(axis=1), 0.0)
    out = np.empty(N)
    step = max(1, BLOCK_ELEMENTS // max(1, B.shape[0] * S))
    for lo in range(0, N, step):
        out[lo:lo + step] = np.abs(C[lo:lo + step, None, :] - B[None, :, :]).sum(axis=2).min(axis=1)
    return out


def expand(m: Pomdp, sampler: Sampler, B: np.ndarray, rng: np.random.Generator, *, limit: int) -> np.ndarray:
    """SSEA: B plus, for each b, its farthest simulated successor (new ones only, at most ``limit``)."""
    cands = np.stack([sample_successors(m, sampler, B, a, rng) for a in range(m.n_actions)], axis=1)  # (N, A, S)
    N, A, S = cands.shape
    d = distances(cands.reshape(N * A, S), B).reshape(N, A)
    pick = np.argmax(d, axis=1)
    far = d[np.arange(N), pick] > 1e-12
    new = cands[np.arange(N), pick][far]
    if new.shape[0] == 0:
        return B
    _, first = np.unique(np.round(new, 12), axis=0, return_index=True)
    new = new[np.sort(first)][:limit]
    return np.vstack([B, new])


def improve(dyn: Dynamics, B: np.ndarray, low: Lower) -> float:
    """One value update on B: the backups that beat the current value where they were made join
    Γ, which is then pruned to the maxima on B (:class:`layers.pomdp.backup.Lower`); returns the
    largest gain on B."""
    old_v = low.values(B)
    bk = backup(dyn, B, low.vectors)
    take = np.flatnonzero(bk.values > old_v)
    low.add_many(bk.vectors[take], bk.actions[take], bk.refs[take])
    low.prune(B)
    return float(np.max(np.maximum(bk.values, old_v) - old_v))


def solve(
    m: Pomdp, stop: Stop = Stop(), *, rng: np.random.Generator, max_beliefs: int = 4000, sweeps: int = 30,
) -> Solution:
    """PBVI on ``m`` (dense or sparse) until ``stop``; see the module doc for the algorithm and stopping rules."""
    check("pbvi", m, rng)
    clock = Anytime("pbvi", stop, precision=SEARCH_PRECISION, max_iterations=2000)
    precision = clock.precision
    dyn = Dynamics(m)
    sampler = Sampler(m)
    blind = bounds.blind_policy(m, clock.part())
    upper = bounds.fast_informed_bound(m, clock.part()).value(m.initial)
    low = Lower(blind.vectors, blind.actions, max(store_size(m.n_states), 2 * max_beliefs), m.n_observations)
    B = m.initial[None, :].copy()
    tol = precision * (1.0 - m.discount) / m.discount if m.discount > 0 else math.inf
    iteration, interrupted = 0, False
    try:
        while not clock.done(iteration):
            for _ in range(sweeps):
                gain = improve(dyn, B, low)
                iteration += 1
                lower = float(low.values(m.initial)[0])
                clock.report(iteration, upper - lower, lower=lower, upper=upper, vectors=low.n, beliefs=len(B))
                if upper - lower < precision or gain < tol or clock.done(iteration):
                    break
            if upper - lower < precision or clock.expired():
                break
            grown = expand(m, sampler, B, rng, limit=max_beliefs - len(B)) if len(B) < max_beliefs else B
            if len(grown) == len(B) and gain < tol:
                break  # B is complete (or full) and the values on it have converged
            B = grown
    except KeyboardInterrupt:
        interrupted = True
        log.info("pbvi: interrupted after %d iterations; returning the best policy so far", iteration)
    Gamma, actions = low.policy()
    return solution(m, Gamma, actions, solver="pbvi", upper=upper, iterations=iteration, beliefs=len(B),
                    clock=clock, interrupted=interrupted)
