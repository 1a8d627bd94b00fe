"""SARSOP: successive approximations of the reachable space under optimal policies
(Kurniawati, Hsu, Lee 2008), anytime.

Indexing follows :mod:`layers.pomdp.model`. The bounds are those of :mod:`layers.pomdp.hsvi`
(lower: alpha vectors from the blind policies; upper: FIB-capped sawtooth point set); what
differs is how beliefs are sampled and which vectors are kept.

Sampling (the paper's Algorithm 3). A path from b_0 carries targets (L̂, Û), started at
L̂ = L(b_0), Û = L̂ + ε. At belief b of depth t, with Q_U, Q_L the Q-values of the bounds:

    stop if V̂(b) ≤ L̂ and U(b) ≤ max(Û, L(b) + ε γ^{−t})
    a' = argmax_a Q_U(b, a)                     (only actions that may be optimal: R*)
    L' = max(L̂, max_a Q_L(b, a)),  U' = max(Û, max_a Q_L(b, a) + ε γ^{−t})
    o' = argmax_o P(o | b, a') [U − L − ε γ^{−(t+1)}](τ(b, a', o))   (HSVI's excess uncertainty)
    L̂ ← (L' − R(b, a') − γ Σ_{o ≠ o'} P(o | b, a') L(τ(b, a', o))) / (γ P(o' | b, a'))
    Û ← (U' − R(b, a') − γ Σ_{o ≠ o'} P(o | b, a') U(τ(b, a', o))) / (γ P(o' | b, a'))
    continue at τ(b, a', o') with depth t + 1

so a path goes deeper than HSVI's gap rule alone where the predicted optimal value V̂(b) promises
to lift L(b_0) (selective deep sampling). V̂ comes from binning: beliefs are put in bins by
(their FIB upper bound, their entropy), each cut into ``bins`` intervals, and V̂(b) is the mean
of the lower bounds backed up at beliefs of b's bin (L(b) while the bin is empty, so that an
unexplored region falls back on the gap rule). Both bounds
are backed up at every belief of the path on the way back.

Pruning: a vector stays in the backups only if it is within δ of the best vector at some
stored belief (δ-dominance over the sampled beliefs, δ = ``delta``, 0 by default meaning
strictly the maximum) and is not pointwise dominated; pruned vectors that a kept one is made of
stay in the policy (:class:`layers.pomdp.hsvi.Lower`). Batched lower-bound sweeps over the
stored beliefs (as in :mod:`layers.pomdp.hsvi`) take up to ``sweep_share`` of the time.

Stopping: U(b_0) − L(b_0) < ``precision`` (default 1e-3), the time limit, Ctrl-C (the policy so
far, with ``meta["interrupted"] = True``) or ``max_iterations`` sampled paths (default 100,000):
the :class:`~layers.pomdp.anytime.Stop` given to ``solve``.
"""

from __future__ import annotations

import logging
import math

import numpy as np

from layers.pomdp.anytime import Anytime, Stop
from layers.pomdp.backup import Solution
from layers.pomdp.hsvi import Search, run
from layers.pomdp.model import Pomdp

log = logging.getLogger(__name__)


class Bins:
    """V̂ by binning on (FIB value, entropy): running means of backed-up lower bounds."""

    def __init__(self, fib: np.ndarray, n_states: int, bins: int) -> None:
        self.F = fib
        c = fib.max(axis=0)
        self.lo, self.width = float(c.min()), max(float(c.max() - c.min()), 1e-12) / bins
        self.hwidth = max(math.log(max(n_states, 2)), 1e-12) / bins
        self.bins = bins
        self.sum: dict[tuple[int, int], float] = {}
        self.count: dict[tuple[int, int], int] = {}

    def key(self, b: np.ndarray) -> tuple[int, int]:
        u = float((self.F @ b).max())
        nz = b[b > 0]
        h = float(-(nz * np.log(nz)).sum())
        return (min(self.bins - 1, max(0, int((u - self.lo) / self.width))), min(self.bins - 1, int(h / self.hwidth)))

    def predict(self, b: np.ndarray, default: float) -> float:
        k = self.key(b)
        n = self.count.get(k, 0)
        return self.sum[k] / n if n else default

    def learn(self, b: np.ndarray, value: float) -> None:
        k = self.key(b)
        self.sum[k] = self.sum.get(k, 0.0) + value
        self.count[k] = self.count.get(k, 0) + 1


class Sarsop(Search):
    """The search state of :class:`layers.pomdp.hsvi.Search` with SARSOP's sampling and pruning."""

    def __init__(self, m: Pomdp, clock: Anytime, *, rng: np.random.Generator, bins: int = 5,
                 delta: float = 0.0, sweep_share: float = 0.4, upper_share: float = 0.1, sweep_size: int = 512,
                 relative_target: float = 0.0, rollouts: int = 0) -> None:
        super().__init__(m, clock, rng=rng, sweep_share=sweep_share, upper_share=upper_share,
                         sweep_size=sweep_size, relative_target=relative_target, rollouts=rollouts)
        self.bins = Bins(self.upper.F, m.n_states, bins)
        self.delta = delta

    def trial(self, eps: float) -> int:
        b = self.m.initial
        lb0, _ = self.bounds_at_start()
        L_hat, U_hat = lb0, lb0 + eps
        path = []
        g = self.gamma
        for t in range(self.max_depth):
            if self.pause():
                break
            info = self.node(b)
            lb, ub = info["lb"], info["ub"]
            v_hat = self.bins.predict(b, lb)
            if v_hat <= L_hat and ub <= max(U_hat, lb + eps * g ** (-t)):
                break
            if ub - lb <= 1e-12:
                break
            a = int(np.argmax(info["Qu"]))
            q = float(info["Ql"].max())
            L1, U1 = max(L_hat, q), max(U_hat, q + eps * g ** (-t))
            p, Ls, Us = info["p"][a], info["L"][a], info["U"][a]
            o = int(np.argmax(p * (Us - Ls - eps * g ** (-t - 1))))
            if p[o] <= 0.0:
                break
            rb = float(self.dyn.R[a] @ b)
            rest_L = float(p @ Ls - p[o] * Ls[o])
            rest_U = float(p @ Us - p[o] * Us[o])
            L_hat = (L1 - rb - g * rest_L) / (g * p[o])
            U_hat = (U1 - rb - g * rest_U) / (g * p[o])
            path.append(b)
            b = self.successor(info, a, o)
        for b in reversed(path):
            if self.clock.expired():
                break  # the updates on the way back only tighten the bounds: safe to skip
            info = self.node(b)
            self.bins.learn(b, info["lb"])
        return len(path)

    def prune_lower(self, B: np.ndarray) -> None:
        """δ-dominance over B: keep vectors within δ of the best at some belief of B (and
        what they are made of; see :class:`layers.pomdp.hsvi.Lower`)."""
        self.lower.prune(B, self.delta)


def solve(m: Pomdp, stop: Stop = Stop(), *, rng: np.random.Generator, **options) -> Solution:
    """SARSOP on ``m`` (dense or sparse) until ``stop``; see the module doc. ``options``: ``bins``, ``delta``
    and those of :class:`layers.pomdp.hsvi.Search` (``sweep_share``, ``upper_share``, ...).
    ``rng`` draws the sweeps' pool beliefs (the sampled paths are deterministic)."""
    return run("sarsop", m, Sarsop, stop, rng=rng, **options)
