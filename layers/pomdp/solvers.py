"""The registry of solvers that ``layers solve --solver NAME`` can run.

Each entry takes a model and its limits and returns a :class:`Solved`: the policy to write, and
honest bounds at the initial belief (``lower`` a value some policy is guaranteed to reach,
``upper`` a value no policy can beat; either may be unknown).

:func:`solve` hands back lower-bound policies compacted (:func:`layers.pomdp.pruning.compact`):
only the vectors that are the first maximum at some belief the policy meets from b_0, which
leaves its value and action at b_0, and its actions at every belief sampled, as they were. The
compaction runs after the solver's time limit, as writing a policy does (``meta["compact"]``
gives its time); ``Limits(compact=False)`` keeps every vector.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Callable

import numpy as np

from layers.pomdp import bounds, exact, hsvi, hybrid, mdp, pbvi, perseus, pruning, sarsop
from layers.pomdp.anytime import BOUND_PRECISION, SEARCH_PRECISION, Stop
from layers.pomdp.model import ModelError, Pomdp
from layers.suggest import suggest
from layers.pomdp.policy import AlphaPolicy

@dataclass(frozen=True)
class Limits:
    """How a solver of the registry runs: when it stops (a precision it leaves None is the
    solver's own default), a horizon (required when the discount is 1), the seed of its
    random draws, and whether its policy is compacted (module doc)."""

    stop: Stop = Stop()
    horizon: int | None = None
    seed: int = 0
    compact: bool = True

    def steps(self) -> Stop:
        """The stop of the value-iteration solvers (mdp, qmdp, fib, blind): the horizon is their
        iteration count."""
        return self.stop if self.horizon is None else replace(self.stop, max_iterations=self.horizon)


@dataclass(frozen=True)
class Solved:
    policy: AlphaPolicy
    lower: float | None
    upper: float | None


def _bounded(m: Pomdp, p: AlphaPolicy, other: AlphaPolicy | None = None) -> Solved:
    """Read each policy's own bound off its meta ("upper", "lower" or "none")."""
    found: dict[str, float | None] = {"lower": None, "upper": None}
    for q in (p, other):
        if q is not None and q.meta.get("bound") in found:
            found[q.meta["bound"]] = q.value(m.initial)
    return Solved(p, found["lower"], found["upper"])


def _blind_lower(m: Pomdp, lim: Limits) -> AlphaPolicy:
    """Blind policies, run beside the upper-bound solvers so that they report a lower bound too."""
    return bounds.blind_policy(m, replace(lim.steps(), progress=None))


def _infinite(m: Pomdp, lim: Limits, solver: str) -> None:
    """The value-iteration solvers take a horizon only as the step count of an undiscounted model."""
    if lim.horizon is not None and m.discount < 1.0:
        raise ModelError(
            f"--horizon: solver '{solver}' computes infinite-horizon bounds when the discount is below 1 "
            f"(here {m.discount:g}); use --time-limit to stop it early, or --solver exact for an H-step value"
        )


def _qmdp(m: Pomdp, lim: Limits) -> Solved:
    _infinite(m, lim, "qmdp")
    return _bounded(m, mdp.qmdp(m, lim.steps()), _blind_lower(m, lim))


def _mdp(m: Pomdp, lim: Limits) -> Solved:
    _infinite(m, lim, "mdp")
    s = _bounded(m, mdp.qmdp(m, lim.steps()), _blind_lower(m, lim))
    meta = {**s.policy.meta, "solver": "mdp", "execution": "most-likely-state"}
    return Solved(AlphaPolicy(s.policy.vectors, s.policy.actions, meta), s.lower, s.upper)


def _fib(m: Pomdp, lim: Limits) -> Solved:
    _infinite(m, lim, "fib")
    return _bounded(m, bounds.fast_informed_bound(m, lim.steps()), _blind_lower(m, lim))


def _blind(m: Pomdp, lim: Limits) -> Solved:
    _infinite(m, lim, "blind")
    return _bounded(m, bounds.blind_policy(m, lim.steps()))


def _exact(m: Pomdp, lim: Limits) -> Solved:
    s = exact.solve(m, lim.stop, horizon=lim.horizon)
    return Solved(s.policy, s.lower, s.upper)


def _point_based(module):
    """A point-based solver (seeded: the same seed gives the same policy)."""

    def run(m: Pomdp, lim: Limits) -> Solved:
        if lim.horizon is not None:
            raise ModelError(f"--horizon: solver '{module.__name__.rsplit('.', 1)[-1]}' solves the discounted "
                             "infinite-horizon problem; use --solver exact for an H-step value")
        s = module.solve(m, lim.stop, rng=np.random.default_rng(lim.seed))
        return Solved(s.policy, s.lower, s.upper)

    return run


SOLVERS: dict[str, tuple[Callable[[Pomdp, Limits], Solved], str]] = {
    "qmdp": (_qmdp, "QMDP: MDP Q-values read as alpha vectors (an upper bound)"),
    "mdp": (_mdp, "MDP value iteration, executed on the most likely state"),
    "fib": (_fib, "fast informed bound (Hauskrecht 2000; an upper bound tighter than QMDP)"),
    "blind": (_blind, "blind policies: one action forever (a lower bound)"),
    "pbvi": (_point_based(pbvi), "point-based value iteration (Pineau, Gordon, Thrun 2003)"),
    "perseus": (_point_based(perseus), "randomised point-based backups (Spaan, Vlassis 2005)"),
    "hsvi": (_point_based(hsvi), "heuristic search value iteration, HSVI2 (Smith, Simmons 2005)"),
    "sarsop": (_point_based(sarsop), "optimally reachable belief sampling, SARSOP (Kurniawati, Hsu, Lee 2008)"),
    "hybrid": (_point_based(hybrid), "SARSOP's search and Perseus's backups sharing one lower bound, "
               "time shared by what each earns (the default)"),
    "exact": (_exact, "incremental pruning (Cassandra, Littman, Zhang 1997), exact; --horizon H for H steps"),
}


VALUE_ITERATION = ("qmdp", "mdp", "fib", "blind")

DEFAULT = "hybrid"
"""The solver of ``layers solve MODEL`` and of the reasoner when none is named."""


def default_precision(solver: str) -> float:
    """The precision ``layers solve`` and the hierarchy give a solver: 1e-6 for the value-iteration
    bounds (cheap to converge); 1e-3 for the search-based solvers (exact included)."""
    return BOUND_PRECISION if solver in VALUE_ITERATION else SEARCH_PRECISION


def solve(m: Pomdp, solver: str, lim: Limits) -> Solved:
    """Run ``solver`` on ``m`` within ``lim``; a lower-bound policy comes back compacted (module doc)."""
    try:
        run, _ = SOLVERS[solver]
    except KeyError:
        raise ModelError(f"unknown solver '{solver}'{suggest(solver, list(SOLVERS))}; expected one of {', '.join(SOLVERS)}") from None
    solved = run(m, lim)
    p = solved.policy
    if not lim.compact or p.meta.get("bound") != "lower" or p.meta.get("execution") is not None or m.discount >= 1.0:
        return solved
    small = pruning.compact(m, p, np.random.default_rng(lim.seed))
    lower = small.value(m.initial)  # the written vectors' own value (the same: b_0's maximiser is kept)
    meta = {**small.meta, "lower": lower} if "lower" in small.meta else small.meta
    return Solved(AlphaPolicy(small.vectors, small.actions, meta), lower, solved.upper)


def execution_policy(p: AlphaPolicy) -> mdp.MostLikelyState | AlphaPolicy:
    """The rule a saved policy asks to be executed with (alpha vectors unless it says otherwise)."""
    if p.meta.get("execution") == "most-likely-state":
        Q = np.zeros((int(p.actions.max()) + 1, p.n_states))
        Q[p.actions] = p.vectors
        return mdp.MostLikelyState(Q)
    return p
