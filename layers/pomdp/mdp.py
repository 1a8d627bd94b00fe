"""The underlying MDP of a POMDP: value iteration, and the two rules that execute it on beliefs.

Indexing follows :mod:`layers.pomdp.model`: ``T[a, s, s']``, ``Z[a, s', o]``, ``R[a, s]``, and
``Q[a, s]`` here. Value iteration applies the Bellman operator of the fully observable MDP

    Q_{k+1}[a, s] = R[a, s] + γ Σ_s' T[a, s, s'] V_k(s'),      V_k(s) = max_a Q_k[a, s],

as one (sparse or dense) matrix-vector product per action, vectorised over states.

Stopping. The operator is a γ-contraction in the sup norm, so after an iteration whose change
(the Bellman residual) is r = ‖Q_{k+1} − Q_k‖_∞, ‖Q_{k+1} − Q*‖_∞ ≤ γ r / (1 − γ). Iteration stops
when that bound is below ``precision`` (r < precision · (1 − γ) / γ), so |V − V*| < precision.

Starting point. For γ < 1 the iteration starts from the constant max R / (1 − γ), an upper bound
whose Bellman image is below it; the iterates then decrease monotonically and every one of them is
an upper bound on Q*, so the QMDP bound stays valid even when a time or iteration limit stops the
solve early. For γ = 1 there is no such bound and no error estimate: the iteration starts from 0
and ``max_iter`` is required; after k iterations Q is the optimal k-step (finite-horizon) value.

QMDP (Littman, Cassandra, Kaelbling 1995) reads the rows of Q as alpha vectors: V(b) =
max_a Σ_s b(s) Q[a, s] ≥ V*(b), an upper bound on the optimal POMDP value (for γ < 1).
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass
from typing import Callable

import numpy as np

from layers.pomdp.model import ModelError, Pomdp
from layers.pomdp.policy import AlphaPolicy

log = logging.getLogger(__name__)

Progress = Callable[[int, float, float], None]
"""Called after each iteration with (iteration, residual, elapsed seconds)."""


@dataclass(frozen=True)
class FixedPoint:
    """The result of iterating a γ-contraction: the last iterate and how the iteration ended.

    ``residual`` is ‖x_k − x_{k−1}‖_∞ of the last iteration; ``error_bound`` is γ·residual/(1−γ),
    a bound on ‖x_k − x*‖_∞ (infinite when γ = 1); ``converged`` says error_bound < precision
    (for γ = 1: residual < precision, which guarantees nothing about the infinite horizon).
    """

    x: np.ndarray
    iterations: int
    residual: float
    error_bound: float
    converged: bool
    elapsed_s: float


def check_limits(
    who: str, m: Pomdp, precision: float, max_iter: int | None, time_limit_s: float | None
) -> None:
    """Raise ValueError unless the solver limits make sense for this model."""
    if not (isinstance(precision, (int, float)) and math.isfinite(precision) and precision > 0):
        raise ValueError(f"{who}: precision {precision!r}, expected a finite number > 0")
    if max_iter is not None and (isinstance(max_iter, bool) or not isinstance(max_iter, int) or max_iter < 1):
        raise ValueError(f"{who}: max_iter {max_iter!r}, expected an integer >= 1 or None")
    if time_limit_s is not None and not (
        isinstance(time_limit_s, (int, float)) and not math.isnan(time_limit_s) and time_limit_s >= 0
    ):
        raise ValueError(f"{who}: time_limit_s {time_limit_s!r}, expected a number >= 0 or None")
    if m.discount >= 1.0 and max_iter is None:
        raise ValueError(
            f"{who}: model '{m.name}' has discount 1, so the Bellman residual bounds nothing and the "
            "iteration may never converge; expected max_iter (a finite horizon)"
        )


def fixed_point(
    step: Callable[[np.ndarray], np.ndarray],
    x0: np.ndarray,
    *,
    discount: float,
    precision: float,
    max_iter: int | None = None,
    time_limit_s: float | None = None,
    progress: Progress | None = None,
    first_iteration: int = 1,
) -> FixedPoint:
    """Iterate x ← step(x) from x0 until γ‖Δx‖_∞/(1−γ) < precision, max_iter or time_limit_s.

    ``step`` must be a γ-contraction in the sup norm (every Bellman-type operator here is). At
    least one iteration is always done. ``first_iteration`` numbers the iterations reported to
    ``progress`` (a solver with two phases continues the count).
    """
    gamma = float(discount)
    factor = math.inf if gamma == 0.0 else (gamma / (1.0 - gamma) if gamma < 1.0 else math.inf)
    start = time.perf_counter()
    x = x0
    k = 0
    residual = math.inf
    while True:
        new = step(x)
        residual = float(np.max(np.abs(new - x))) if new.size else 0.0
        x = new
        k += 1
        elapsed = time.perf_counter() - start
        if progress is not None:
            progress(first_iteration + k - 1, residual, elapsed)
        if gamma == 0.0:
            error, converged = 0.0, True  # x = step(anything) is already the fixed point
        elif gamma < 1.0:
            error = factor * residual
            converged = error < precision
        else:
            error, converged = math.inf, residual < precision
        if converged or (max_iter is not None and k >= max_iter):
            break
        if time_limit_s is not None and elapsed >= time_limit_s:
            break
    return FixedPoint(x, k, residual, error, bool(converged), time.perf_counter() - start)


@dataclass(frozen=True, eq=False)
class MdpSolution:
    """Value iteration's result: Q (A, S), V = max_a Q (S,), and how the iteration ended.

    ``error_bound`` bounds ‖Q − Q*‖_∞ and so ‖V − V*‖_∞ (γ < 1); it is infinite for γ = 1, where
    Q is the optimal ``iterations``-step value.
    """

    Q: np.ndarray
    V: np.ndarray
    iterations: int
    residual: float
    error_bound: float
    converged: bool
    discount: float


def bellman(m: Pomdp, Q: np.ndarray) -> np.ndarray:
    """Q'[a, s] = R[a, s] + γ Σ_s' T[a, s, s'] max_a' Q[a', s'] (one product per action)."""
    V = Q.max(axis=0)
    out = np.empty_like(m.R)
    for a in range(m.n_actions):
        out[a] = m.R[a] + m.discount * np.asarray(m.trans(a) @ V)
    return out


def upper_start(m: Pomdp) -> np.ndarray:
    """Q0 = max R / (1 − γ) everywhere (γ < 1), else 0: the start described in the module doc."""
    if m.discount < 1.0:
        return np.full(m.R.shape, m.R.max() / (1.0 - m.discount))
    return np.zeros(m.R.shape)


def value_iteration(
    m: Pomdp,
    *,
    precision: float = 1e-6,
    max_iter: int | None = None,
    time_limit_s: float | None = None,
    progress: Progress | None = None,
) -> MdpSolution:
    """Solve the underlying MDP of ``m`` (dense or sparse) to |V − V*| < precision (γ < 1).

    For γ = 1, ``max_iter`` is required and is the horizon; ``converged`` then only says the
    residual fell below ``precision``. ``time_limit_s`` stops after the first iteration that ends
    past the limit (the result says ``converged=False``).
    """
    check_limits("value_iteration", m, precision, max_iter, time_limit_s)
    if m.discount >= 1.0:
        log.warning("value_iteration: '%s' is undiscounted; running %d steps (a finite horizon)", m.name, max_iter)
    fp = fixed_point(
        lambda Q: bellman(m, Q), upper_start(m), discount=m.discount, precision=precision,
        max_iter=max_iter, time_limit_s=time_limit_s, progress=progress,
    )
    if not fp.converged:
        log.info("value_iteration: '%s' stopped after %d iterations, residual %.3g", m.name, fp.iterations, fp.residual)
    return MdpSolution(fp.x, fp.x.max(axis=0), fp.iterations, fp.residual, fp.error_bound, fp.converged, m.discount)


def qmdp(
    m: Pomdp,
    *,
    precision: float = 1e-6,
    max_iter: int | None = None,
    time_limit_s: float | None = None,
    progress: Progress | None = None,
) -> AlphaPolicy:
    """QMDP: alpha vectors Q[a] with actions a; V(b) = max_a b · Q[a] ≥ V*(b) when γ < 1.

    ``meta`` records solver, bound ("upper"; "none" when γ = 1, where the vectors are the
    k-step MDP values and ``horizon`` says k), iterations, residual, error bound, converged.
    """
    check_limits("qmdp", m, precision, max_iter, time_limit_s)
    sol = value_iteration(m, precision=precision, max_iter=max_iter, time_limit_s=time_limit_s, progress=progress)
    return AlphaPolicy(sol.Q, np.arange(m.n_actions), solution_meta("qmdp", "upper", m, sol, precision))


def solution_meta(solver: str, bound: str, m: Pomdp, fp: FixedPoint | MdpSolution, precision: float) -> dict:
    """The meta dict every solver of this package saves with its policy."""
    undiscounted = m.discount >= 1.0
    return {
        "solver": solver,
        "bound": "none" if undiscounted else bound,
        "model": m.name,
        "discount": m.discount,
        "precision": float(precision),
        "iterations": int(fp.iterations),
        "residual": float(fp.residual),
        "error_bound": float(fp.error_bound),
        "converged": bool(fp.converged),
        "horizon": int(fp.iterations) if undiscounted else None,
    }


@dataclass(frozen=True, eq=False)
class MostLikelyState:
    """The MDP policy executed on the most likely state: a(b) = argmax_a Q[a, argmax_s b(s)].

    Ties (between states or actions) go to the lowest index.
    """

    Q: np.ndarray

    def __post_init__(self) -> None:
        Q = np.asarray(self.Q, dtype=float)
        if Q.ndim != 2 or 0 in Q.shape:
            raise ModelError(f"most-likely-state policy: Q must be a non-empty (actions, states) array, got shape {Q.shape}")
        if not np.all(np.isfinite(Q)):
            raise ModelError("most-likely-state policy: Q contains a value that is not finite")
        object.__setattr__(self, "Q", Q)

    @property
    def n_states(self) -> int:
        return self.Q.shape[1]

    def check(self, n_states: int, n_actions: int) -> None:
        """Raise unless this policy fits a model of these sizes."""
        if self.Q.shape != (n_actions, n_states):
            raise ModelError(
                f"most-likely-state policy: Q has shape {self.Q.shape}, the model has "
                f"(actions, states) = {(n_actions, n_states)}"
            )

    def act(self, B: np.ndarray) -> np.ndarray:
        """One action per belief: B (S,) -> scalar array, (N, S) -> (N,)."""
        B = np.asarray(B, dtype=float)
        s = np.argmax(B, axis=-1)
        return np.argmax(self.Q[:, s], axis=0)

    def action(self, b: np.ndarray) -> int:
        return int(self.act(b))
