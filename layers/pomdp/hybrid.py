"""The default solver: SARSOP's search and Perseus's randomised backups on one set of vectors, anytime.

Indexing follows :mod:`layers.pomdp.model`. Both bounds are those of :mod:`layers.pomdp.hsvi`
(lower: alpha vectors Γ from the blind policies; upper: the FIB-capped sawtooth point set) and
the belief sampling is SARSOP's (:mod:`layers.pomdp.sarsop`). Beside it, Perseus stages
(:func:`layers.pomdp.perseus.stage`) back up Γ on a set B_P of beliefs met by random walks from
b_0 (``n_beliefs``, grown by runs of the current policy when the values on B_P have converged,
up to ``max_beliefs``, as in :mod:`layers.pomdp.perseus`).

Why both. Randomised backups over broadly explored beliefs lift L(b_0) soonest on problems with
many observations and long paths through a dense belief space (Hallway, Hallway2: 0.95 after
1 s on Hallway, where SARSOP has 0.89); upper-bound-guided trials find the few rewarding paths
that random walks never take (RockSample, TagAvoid). Which one pays is measured, not guessed:
they take turns (a trial stops going down when Perseus is owed a slice of time, and backs up
its path; Perseus stages then run until they have had their share), the share being

    share = clip(r_P / (r_P + r_T), ``min_share``, 1 − ``min_share``),
    r_X = (gain of L(b_0) while X ran) / (time X took),

the trials' time and gain being everything else (``FIRST_SHARE`` until both have run), counted from the
end of the preparation (matrices, blind and FIB bounds). Perseus stops when B_P is full and
converged.

Bounds: every vector is the value of a conditional plan and the vectors that kept ones are made
of stay in the policy (:class:`layers.pomdp.backup.Lower`), whichever part made them; pruning
keeps the maxima at the stored beliefs, b_0 and B_P. So lower = max_k Γ_k · b_0 ≤ V*(b_0) ≤ upper
at every moment. The random walks and the sweeps draw from ``rng``: one seed, one run, up to
where the time limit stops it.
"""

from __future__ import annotations

import logging
import math
import time

import numpy as np

from layers.pomdp.backup import Anytime, Solution
from layers.pomdp.hsvi import run
from layers.pomdp.model import Pomdp
from layers.pomdp.perseus import _unique, explore, stage
from layers.pomdp.sarsop import Sarsop

log = logging.getLogger(__name__)

FIRST_SHARE = 0.25
"""Perseus's share until both it and the trials have run (then what each earned decides)."""


class Hybrid(Sarsop):
    """SARSOP's search state with Perseus stages on B_P in :meth:`maintain` (module doc)."""

    def __init__(self, m: Pomdp, clock: Anytime, precision: float, *, rng: np.random.Generator, bins: int = 5,
                 delta: float = 0.0, sweep_share: float = 0.1, upper_share: float = 0.1, sweep_size: int = 512,
                 relative_target: float = 0.0, rollouts: int = 0, n_beliefs: int | None = None,
                 max_beliefs: int | None = None, batch: int = 16, explore_epsilon: float = 0.3,
                 min_share: float = 0.05) -> None:
        super().__init__(m, clock, precision, rng=rng, bins=bins, delta=delta, sweep_share=sweep_share,
                         upper_share=upper_share, sweep_size=sweep_size, relative_target=relative_target,
                         rollouts=rollouts)
        n = n_beliefs if n_beliefs is not None else int(min(1000, max(100, 2e6 // m.n_states)))
        self.n_beliefs, self.max_beliefs = n, (max_beliefs if max_beliefs is not None else 5 * n)
        self.B = _unique(np.vstack([m.initial[None, :], explore(m, n - 1, rng)]))
        self.batch, self.explore_epsilon, self.min_share = batch, explore_epsilon, min_share
        self.tol = precision * (1.0 - m.discount) / m.discount if m.discount > 0 else math.inf
        self.perseus_time = 0.0
        self.perseus_gain = 0.0
        self.trial_gain = 0.0
        self.stages = 0
        self.perseus_done = False
        self._trial_start = self.bounds_at_start()[0]
        self.t0 = clock.elapsed()  # the search's own time starts after the matrices and initial bounds

    def searched(self) -> float:
        return self.clock.elapsed() - self.t0

    def owed(self) -> float:
        """Seconds of Perseus's share not yet taken."""
        return self.share() * self.searched() - self.perseus_time

    def slice(self) -> float:
        """A turn: a tenth of the search so far, at least 20 ms."""
        return max(0.02, 0.1 * self.searched())

    def pause(self) -> bool:
        """A trial stops going down when Perseus is owed more than a slice of time, so the two
        take turns within one trial."""
        return self.clock.expired() or (not self.perseus_done and self.owed() > self.slice())

    def share(self) -> float:
        """Perseus's share of the time (module doc)."""
        t_trials = self.searched() - self.perseus_time
        if self.perseus_time <= 0.0 or t_trials <= 0.0:
            return FIRST_SHARE
        rp, rt = self.perseus_gain / self.perseus_time, self.trial_gain / t_trials
        if rp + rt <= 0.0:
            return FIRST_SHARE
        return float(np.clip(rp / (rp + rt), self.min_share, 1.0 - self.min_share))

    def trial(self, eps: float) -> int:
        """Perseus's due share first, then one SARSOP trial (which pauses when Perseus is owed)."""
        self.perseus_round()
        self._trial_start = self.bounds_at_start()[0]
        return super().trial(eps)

    def maintain(self) -> None:
        """The trial's sweeps and pruning (:meth:`Search.maintain`), counted as the trial's."""
        super().maintain()
        self.trial_gain += self.bounds_at_start()[0] - self._trial_start

    def perseus_round(self) -> None:
        """When Perseus is owed more than a slice, its stages until it is owed nothing."""
        if self.perseus_done or self.owed() <= self.slice():
            return
        now = self.bounds_at_start()[0]
        while not self.perseus_done and not self.clock.expired() and self.owed() > 0.0:
            start = time.perf_counter()
            self.perseus_stage()
            self.perseus_time += time.perf_counter() - start
            after = self.bounds_at_start()[0]
            self.perseus_gain += after - now
            now = after

    def perseus_stage(self) -> None:
        """One Perseus stage on B_P (keeping the maxima at the stored beliefs too); when the
        values on B_P have converged, B_P grows by runs of the current policy (or Perseus ends)."""
        limit = self.clock.elapsed() + max(0.05, 0.2 * self.searched())  # a stage is not one long wait
        gain, _ = stage(self.dyn, self.B, self.lower, self.rng, self.batch, keep=self.beliefs(),
                        expired=lambda: self.clock.expired() or self.clock.elapsed() > limit)
        self.stages += 1
        if gain >= self.tol:
            return
        if len(self.B) >= self.max_beliefs:
            self.perseus_done = True
            return
        G, A = self.lower.vectors.copy(), self.lower.actions.copy()
        more = explore(self.m, min(self.n_beliefs, self.max_beliefs - len(self.B)), self.rng,
                       act=lambda X: A[np.argmax(X @ G.T, axis=1)], epsilon=self.explore_epsilon)
        grown = _unique(np.vstack([self.B, more]))
        self.perseus_done = len(grown) == len(self.B)
        self.B = grown

    def meta(self) -> dict:
        return {**super().meta(), "stages": self.stages, "perseus_beliefs": len(self.B),
                "perseus_time_s": self.perseus_time}

    def prune_lower(self, B: np.ndarray) -> None:
        """δ-dominance over B and B_P (SARSOP's pruning, with Perseus's beliefs kept)."""
        self.lower.prune(np.vstack([B, self.B]), self.delta)


def solve(
    m: Pomdp,
    *,
    time_limit_s: float | None = None,
    precision: float = 1e-3,
    rng: np.random.Generator,
    progress=None,
    max_iterations: int = 100_000,
    **options,
) -> Solution:
    """The hybrid solver on ``m`` (dense or sparse); see the module doc. ``options``: those of
    :class:`Hybrid` (``n_beliefs``, ``max_beliefs``, ``batch``, ``explore_epsilon``,
    ``min_share``, and SARSOP's ``bins``, ``delta``, ``sweep_share``, ...)."""
    return run("hybrid", m, Hybrid, time_limit_s=time_limit_s, precision=precision, rng=rng, progress=progress,
               max_iterations=max_iterations, **options)
