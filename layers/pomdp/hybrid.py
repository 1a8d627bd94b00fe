"""The default solver: SARSOP's search and Perseus's randomised backups on one set of vectors, anytime.

Indexing follows :mod:`layers.pomdp.model`. Both bounds are those of :mod:`layers.pomdp.hsvi`
(lower: alpha vectors Γ from the blind policies; upper: the FIB-capped sawtooth point set) and
the belief sampling is SARSOP's (:mod:`layers.pomdp.sarsop`). Beside it, Perseus stages
(:func:`layers.pomdp.perseus.stage`) back up Γ on a set B_P of beliefs met by random walks from
b_0 (``n_beliefs``, grown by runs of the current policy when the values on B_P have converged,
up to ``max_beliefs``, as in :mod:`layers.pomdp.perseus`).

Why both. Randomised backups over broadly explored beliefs lift L(b_0) soonest on problems with
many observations and long paths through a dense belief space: a trial follows one observation
of many at each step, so it covers a thin slice of the reachable beliefs (Hallway, Hallway2:
Perseus has 0.95 after 1 s on Hallway, where SARSOP has 0.89). Upper-bound-guided trials find
the few rewarding paths that random walks never take (RockSample, TagAvoid), and there a
batched backup of a belief over all S states costs more than a trial node. So Perseus gets a
share of the work when both hold,

    share = ``perseus_share`` (0.75)  if A·O·S / BATCH_COST < 1/4 and (O ≥ ``wide`` (8) or S ≤ TINY),
    share = 0 (Perseus off: SARSOP's trials and sweeps alone)  otherwise,

(on a model of a handful of states, TINY, a thousand random beliefs cover the simplex and cost
next to nothing: network's 7 states reach 293.15 in 1 s with Perseus, 252 with trials alone),

the lower-bound sweeps of :meth:`Search.maintain` taking ``sweep_share`` of the work (0.1 where
Perseus runs, whose stages are sweeps too; SARSOP's 0.4 elsewhere),

and the two take turns: a trial that has had a slice of work stops going down when Perseus is
owed more than a slice, and backs up its path; Perseus stages then run until they have had their
share. (A share that followed the gain of L(b_0) per unit of work was tried and starved Perseus:
its first stages lift the values on B_P well before they reach b_0.) Work is counted, not timed,
so that one seed gives one run whatever the machine's load: a trial node is one unit, a belief
backed up in a batch (Perseus's stages, the sweeps) A·O·S / ``BATCH_COST`` units (a batched
backup handles all S states of each belief, a node mostly Python overhead and the states its
successors reach; measured on Hallway, Hallway2, TagAvoid, RockSample_5_7 and _7_8 the ratio is
0.09, 0.13, 1.5, 0.6 and 4.4, which this follows within a factor of 1.6), and at least 0.1 units
(the cost of a call, on small models). A slice is a tenth of
the work so far, at least 20 units. Perseus stops when B_P is full and converged.

Bounds: every vector is the value of a conditional plan and the vectors that kept ones are made
of stay in the policy (:class:`layers.pomdp.backup.Lower`), whichever part made them; pruning
keeps the maxima at the stored beliefs, b_0 and B_P. So lower = max_k Γ_k · b_0 ≤ V*(b_0) ≤ upper
at every moment. The random walks and the sweeps draw from ``rng``: one seed, one run, up to
where the time limit stops it.
"""

from __future__ import annotations

import logging
import math

import numpy as np

from layers.pomdp.anytime import Anytime, Stop
from layers.pomdp.backup import Solution
from layers.pomdp.hsvi import run
from layers.pomdp.model import Pomdp
from layers.pomdp.perseus import _unique, explore, stage
from layers.pomdp.sarsop import Sarsop

log = logging.getLogger(__name__)

TINY = 16
"""Models with at most this many states get Perseus whatever their observations (module doc)."""

BATCH_COST = 8e4
"""A·O·S / BATCH_COST is the work of backing up one belief in a batch, in trial nodes (module doc)."""


class Hybrid(Sarsop):
    """SARSOP's search state with Perseus stages on B_P in :meth:`maintain` (module doc)."""

    def __init__(self, m: Pomdp, clock: Anytime, *, rng: np.random.Generator, bins: int = 5,
                 delta: float = 0.0, sweep_share: float | None = None, upper_share: float = 0.1, sweep_size: int = 512,
                 relative_target: float = 0.0, rollouts: int = 0, n_beliefs: int | None = None,
                 max_beliefs: int | None = None, batch: int = 16, explore_epsilon: float = 0.3,
                 perseus_share: float = 0.75, wide: int = 8) -> None:
        batched = max(0.1, m.n_actions * m.n_observations * m.n_states / BATCH_COST)
        on = batched < 0.25 and (m.n_observations >= wide or m.n_states <= TINY)
        if sweep_share is None:  # Perseus's stages are the lower-bound sweeps where it runs
            sweep_share = 0.1 if on else 0.4
        super().__init__(m, clock, rng=rng, bins=bins, delta=delta, sweep_share=sweep_share,
                         upper_share=upper_share, sweep_size=sweep_size, relative_target=relative_target,
                         rollouts=rollouts)
        n = n_beliefs if n_beliefs is not None else int(min(1000, max(100, 2e6 // m.n_states)))
        self.n_beliefs, self.max_beliefs = n, (max_beliefs if max_beliefs is not None else 5 * n)
        self.batch, self.explore_epsilon = batch, explore_epsilon
        self.tol = clock.precision * (1.0 - m.discount) / m.discount if m.discount > 0 else math.inf
        self.batched = batched
        self.work = 0.0  # trial nodes + batched · beliefs backed up in batches (module doc)
        self.perseus_work = 0.0
        self.stages = 0
        self.perseus_share = float(perseus_share) if on else 0.0
        self.perseus_done = self.perseus_share <= 0.0
        self.B = m.initial[None, :] if self.perseus_done else \
            _unique(np.vstack([m.initial[None, :], explore(m, n - 1, rng)]))
        self._trial_work = 0.0

    def effort(self) -> float:
        return self.work

    def node(self, b: np.ndarray, *, update: bool = True) -> dict:
        self.work += 1.0
        return super().node(b, update=update)

    def sweep(self) -> bool:
        self.work += self.batched * (1 + self.upper.n + min(self.pool_n, self.sweep_size))
        return super().sweep()

    def sweep_upper(self) -> bool:
        self.work += self.batched * (1 + self.upper.n)
        return super().sweep_upper()

    def owed(self) -> float:
        """Work of Perseus's share not yet done."""
        return self.share() * self.work - self.perseus_work

    def slice(self) -> float:
        """A turn: a tenth of the work so far, at least 20 units."""
        return max(20.0, 0.1 * self.work)

    def pause(self) -> bool:
        """A trial stops going down when it has had a slice of work and Perseus is owed more
        than a slice, so the two take turns within a long trial."""
        if self.clock.expired():
            return True
        return not self.perseus_done and self.work - self._trial_work > self.slice() and self.owed() > self.slice()

    def share(self) -> float:
        """Perseus's share of the work (module doc)."""
        return self.perseus_share

    def trial(self, eps: float) -> int:
        """Perseus's due share first, then one SARSOP trial (which pauses when Perseus is owed)."""
        self.perseus_round()
        self._trial_work = self.work
        return super().trial(eps)

    def perseus_round(self) -> None:
        """When Perseus is owed more than a slice, its stages until it is owed nothing."""
        if self.perseus_done or self.owed() <= self.slice():
            return
        while not self.perseus_done and not self.clock.expired() and self.owed() > 0.0:
            before = self.work
            self.perseus_stage()
            self.perseus_work += self.work - before

    def perseus_stage(self) -> None:
        """One Perseus stage on B_P (keeping the maxima at the stored beliefs too), at most what
        Perseus is owed plus a slice; when the values on B_P have converged, B_P grows by runs
        of the current policy (or Perseus ends)."""
        budget = (self.owed() + self.slice()) / self.batched  # beliefs
        gain, done = stage(self.dyn, self.B, self.lower, self.rng, self.batch, keep=self.beliefs(),
                           expired=lambda: self.clock.expired(), max_backups=int(budget) + 1)
        self.work += self.batched * done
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
                "perseus_share": self.perseus_work / max(self.work, 1.0)}

    def prune_lower(self, B: np.ndarray) -> None:
        """δ-dominance over B and B_P (SARSOP's pruning, with Perseus's beliefs kept)."""
        self.lower.prune(np.vstack([B, self.B]), self.delta)


def solve(m: Pomdp, stop: Stop = Stop(), *, rng: np.random.Generator, **options) -> Solution:
    """The hybrid solver on ``m`` (dense or sparse) until ``stop`` (precision 1e-3 and 100,000
    trials unless it says otherwise); see the module doc. ``options``: those of
    :class:`Hybrid` (``perseus_share``, ``wide``, ``n_beliefs``, ``max_beliefs``, ``batch``,
    ``explore_epsilon``, and SARSOP's ``bins``, ``delta``, ``sweep_share``, ...)."""
    return run("hybrid", m, Hybrid, stop, rng=rng, **options)
