"""When a solver stops (:class:`Stop`), and the clock that applies it (:class:`Anytime`).

Every solver and bound of this package is anytime: it stops at the first of

- the precision: its own gap or error bound (the point-based solvers: U(b_0) − L(b_0); value
  iteration: γ·residual/(1 − γ); exact: a sup-norm bound on V* − V_t) falls below ``precision``;
- the time limit ``time_limit_s`` (checked between iterations, so the last one may end past it);
- ``max_iterations`` iterations (trials, rounds, stages or Bellman steps: each solver says which);

and reports each iteration to ``progress``. A :class:`Stop` says what the caller asks; a field
left at None takes the solver's own default, which the solver hands to its :class:`Anytime`:

- precision: :data:`SEARCH_PRECISION` (1e-3) for the point-based solvers, whose gap closes
  slowly; :data:`BOUND_PRECISION` (1e-6) for the value-iteration bounds and exact, cheap to
  converge;
- max_iterations: a cap that makes a point-based solver always end (100,000 trials for HSVI2,
  SARSOP and the hybrid, 2,000 rounds for PBVI, 5,000 stages for Perseus); none for value
  iteration (γ < 1 converges) and exact.

So a solver is called alone as ``hsvi.solve(m, rng=rng)``, or ``hsvi.solve(m, Stop(time_limit_s=5),
rng=rng)``; its algorithm's own options stay keywords of its ``solve``.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass
from typing import Callable

log = logging.getLogger(__name__)

Progress = Callable[..., None]
"""Called after each iteration as progress(iteration, gap_or_residual, elapsed_s, **extra); extra
may give lower, upper, vectors and beliefs (the point-based solvers) or vectors (exact)."""

SEARCH_PRECISION = 1e-3
"""The point-based solvers' default precision."""

BOUND_PRECISION = 1e-6
"""The value-iteration bounds' (and exact's) default precision."""


@dataclass(frozen=True)
class Stop:
    """When to stop (module doc); None leaves a field to the solver's default."""

    time_limit_s: float | None = None
    precision: float | None = None
    max_iterations: int | None = None
    progress: Progress | None = None

    def __post_init__(self) -> None:
        p, t, k = self.precision, self.time_limit_s, self.max_iterations
        if p is not None and not (isinstance(p, (int, float)) and math.isfinite(p) and p > 0):
            raise ValueError(f"stop: precision {p!r}, expected a finite number > 0 or None")
        if t is not None and not (isinstance(t, (int, float)) and not math.isnan(t) and t >= 0):
            raise ValueError(f"stop: time_limit_s {t!r}, expected a number >= 0 or None")
        if k is not None and (isinstance(k, bool) or not isinstance(k, int) or k < 1):
            raise ValueError(f"stop: max_iterations {k!r}, expected an integer >= 1 or None")


class Anytime:
    """A :class:`Stop` applied from the moment this clock is made: ``who`` runs it, and
    ``precision`` and ``max_iterations`` are the solver's defaults for the fields left None.

    The one reader of a Stop: solvers ask it whether the time or the iterations are spent, hand
    it their progress, and give the parts they run (a bound to start from) :meth:`part`.
    """

    def __init__(self, who: str, stop: Stop, *, precision: float, max_iterations: int | None = None) -> None:
        self.who = who
        self.stop = stop
        self.precision: float = stop.precision if stop.precision is not None else precision
        self.max_iterations = stop.max_iterations if stop.max_iterations is not None else max_iterations
        self.start = time.perf_counter()

    def elapsed(self) -> float:
        return time.perf_counter() - self.start

    def expired(self) -> bool:
        """Whether the time limit has passed."""
        limit = self.stop.time_limit_s
        return limit is not None and self.elapsed() >= limit

    def remaining(self) -> float | None:
        limit = self.stop.time_limit_s
        return None if limit is None else max(0.0, limit - self.elapsed())

    def deadline(self) -> float | None:
        """The ``time.perf_counter()`` reading at which the time limit passes (None: no limit)."""
        limit = self.stop.time_limit_s
        return None if limit is None else self.start + limit

    def spent(self, iterations: int) -> bool:
        """Whether ``iterations`` have reached the iteration cap."""
        return self.max_iterations is not None and iterations >= self.max_iterations

    def done(self, iterations: int) -> bool:
        """Whether the iteration cap or the time limit stops the solver now."""
        return self.spent(iterations) or self.expired()

    def part(self, max_iterations: int | None = None) -> Stop:
        """The Stop of a part of the solve run now: the same precision within the time left,
        ``max_iterations``, and no progress reports."""
        return Stop(self.remaining(), self.precision, max_iterations)

    def report(self, iteration: int, gap: float, **extra: object) -> None:
        """Log the iteration (at debug level) and pass it to ``progress``."""
        elapsed = self.elapsed()
        if log.isEnabledFor(logging.DEBUG):
            more = "".join(f", {k} {v:.6g}" if isinstance(v, float) else f", {k} {v}" for k, v in extra.items())
            log.debug("%s: iteration %d, gap %.3g%s, %.2f s", self.who, iteration, gap, more, elapsed)
        if self.stop.progress is not None:
            self.stop.progress(iteration, gap, elapsed, **extra)
