"""The underlying MDP of a POMDP: value iteration, and the two rules that execute it on beliefs.

Indexing follows :mod:`layers.pomdp.model`: ``T[a, s, s']``, ``Z[a, s', o]``, ``R[a, s]``, and
``Q[a, s]`` here. Value iteration applies the Bellman operator of the fully observable MDP

    Q_{k+1}[a, s] = R[a, s] + γ Σ_s' T[a, s, s'] V_k(s'),      V_k(s) = max_a Q_k[a, s],

as one (sparse or dense) matrix-vector product per action, vectorised over states.

Stopping. The operator is a γ-contraction in the sup norm, so after an iteration whose change
(the Bellman residual) is r = ‖Q_{k+1} − Q_k‖_∞, ‖Q_{k+1} − Q*‖_∞ ≤ γ r / (1 − γ). Iteration stops
when that bound is below ``precision`` (r < precision · (1 − γ) / γ), so |V − V*| < precision,
or at the time limit or iteration cap of the :class:`~layers.pomdp.anytime.Stop` it is given.

Starting point. For γ < 1 the iteration starts from the constant max R / (1 − γ), an upper bound
whose Bellman image is below it; the iterates then decrease monotonically and every one of them is
an upper bound on Q*, so the QMDP bound stays valid even when a time or iteration limit stops the
solve early. For γ = 1 there is no such bound and no error estimate: the iteration starts from 0
and ``max_iterations`` is required; after k iterations Q is the optimal k-step (finite-horizon) value.

Near-1 discounts. Value iteration needs about log(precision)/log(γ) iterations: millions at
γ = 0.99999. When it has not converged after ``ITERATIONS_BEFORE_SOLVE`` iterations, it switches
to policy iteration: the greedy policy's value is solved exactly, V = (I − γ T_π)^-1 R_π, until
the policy is stable. The result is then shifted up by its certified error γ·r/(1 − γ), with r its
Bellman residual, so that it stays an upper bound despite rounding.

QMDP (Littman, Cassandra, Kaelbling 1995) reads the rows of Q as alpha vectors: V(b) =
max_a Σ_s b(s) Q[a, s] ≥ V*(b), an upper bound on the optimal POMDP value (for γ < 1).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from typing import Callable

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from layers.pomdp.anytime import BOUND_PRECISION, Anytime, Stop
from layers.pomdp.model import ModelError, Pomdp
from layers.pomdp.policy import AlphaPolicy

log = logging.getLogger(__name__)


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


def start_clock(who: str, m: Pomdp, stop: Stop) -> Anytime:
    """The clock of a value-iteration solver (default precision 1e-6); raise ValueError when the
    model is undiscounted and ``stop`` gives no horizon."""
    c = Anytime(who, stop, precision=BOUND_PRECISION)
    if m.discount >= 1.0 and c.max_iterations is None:
        raise ValueError(
            f"{who}: model '{m.name}' has discount 1, so the Bellman residual bounds nothing and the "
            "iteration may never converge; expected max_iterations (a finite horizon)"
        )
    return c


def before_solve(clock: Anytime, m: Pomdp) -> int | None:
    """The iterations to run before a near-1 discount is solved for by linear algebra (γ < 1:
    at most ``ITERATIONS_BEFORE_SOLVE``), else the clock's cap."""
    cap = clock.max_iterations
    if m.discount >= 1.0:
        return cap
    return ITERATIONS_BEFORE_SOLVE if cap is None else min(cap, ITERATIONS_BEFORE_SOLVE)


def fixed_point(
    step: Callable[[np.ndarray], np.ndarray],
    x0: np.ndarray,
    *,
    discount: float,
    clock: Anytime,
    cap: int | None,
    first_iteration: int = 1,
) -> FixedPoint:
    """Iterate x ← step(x) from x0 until γ‖Δx‖_∞/(1−γ) < the clock's precision, ``cap``
    iterations or the clock's time limit.

    ``step`` must be a γ-contraction in the sup norm (every Bellman-type operator here is). At
    least one iteration is always done. ``first_iteration`` numbers the iterations reported to
    the clock (a solver with two phases continues the count).
    """
    gamma = float(discount)
    precision = clock.precision
    factor = math.inf if gamma == 0.0 else (gamma / (1.0 - gamma) if gamma < 1.0 else math.inf)
    x = x0
    k = 0
    residual = math.inf
    while True:
        new = step(x)
        residual = float(np.max(np.abs(new - x))) if new.size else 0.0
        x = new
        k += 1
        clock.report(first_iteration + k - 1, residual)
        if gamma == 0.0:
            error, converged = 0.0, True  # x = step(anything) is already the fixed point
        elif gamma < 1.0:
            error = factor * residual
            converged = error < precision
        else:
            error, converged = math.inf, residual < precision
        if converged or (cap is not None and k >= cap) or clock.expired():
            break
    return FixedPoint(x, k, residual, error, bool(converged))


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
    return bellman_of_values(m, Q.max(axis=0))


def upper_start(m: Pomdp) -> np.ndarray:
    """Q0 = max R / (1 − γ) everywhere (γ < 1), else 0: the start described in the module doc."""
    if m.discount < 1.0:
        return np.full(m.R.shape, m.R.max() / (1.0 - m.discount))
    return np.zeros(m.R.shape)


ITERATIONS_BEFORE_SOLVE = 1000
"""Value-iteration steps after which the fixed point is solved for by linear algebra instead."""


def policy_matrix(m: Pomdp, policy: np.ndarray) -> tuple[np.ndarray | sp.csr_array, np.ndarray]:
    """T_π[s, s'] = T[π(s), s, s'] and R_π[s] = R[π(s), s] of a deterministic policy π (S,)."""
    states = np.arange(m.n_states)
    R_pi = m.R[policy, states]
    if isinstance(m.T, np.ndarray):  # dense: not m.sparse
        return m.T[policy, states], R_pi
    T_pi = sum(sp.diags_array((policy == a).astype(float)) @ m.trans(a) for a in range(m.n_actions))
    return sp.csr_array(T_pi), R_pi


def fixed_policy_value(m: Pomdp, policy: np.ndarray) -> np.ndarray:
    """V_π = (I − γ T_π)^-1 R_π: the exact value of always doing π(s) in s (γ < 1)."""
    T_pi, R_pi = policy_matrix(m, policy)
    if isinstance(T_pi, np.ndarray):
        return np.linalg.solve(np.eye(m.n_states) - m.discount * T_pi, R_pi)
    A = sp.identity(m.n_states, format="csc") - m.discount * sp.csc_array(T_pi)
    return np.asarray(spla.spsolve(A, R_pi))


def policy_iteration(m: Pomdp, Q: np.ndarray, *, clock: Anytime, first_iteration: int) -> FixedPoint | None:
    """Policy iteration from the greedy policy of Q; None when the clock's time runs out first.

    The returned Q is shifted up by its certified error bound, so it bounds Q* from above.
    """
    policy = np.argmax(Q, axis=0)
    for k in range(1, 10 * m.n_states + 10):
        Q = bellman_of_values(m, fixed_policy_value(m, policy))
        best = np.argmax(Q, axis=0)
        # keep the current action on ties, so that rounding cannot make the policy cycle
        keep = Q[policy, np.arange(m.n_states)] >= Q[best, np.arange(m.n_states)] - 1e-12 * (1 + np.abs(Q).max())
        new = np.where(keep, policy, best)
        residual = float(np.max(np.abs(bellman(m, Q) - Q)))
        clock.report(first_iteration + k - 1, residual)
        if np.array_equal(new, policy):
            error = m.discount * residual / (1.0 - m.discount)
            return FixedPoint(Q + error, k, residual, error, True)
        policy = new
        if clock.expired():
            return None
    return None


def bellman_of_values(m: Pomdp, V: np.ndarray) -> np.ndarray:
    """Q[a, s] = R[a, s] + γ Σ_s' T[a, s, s'] V(s')."""
    return np.stack([m.R[a] + m.discount * np.asarray(m.trans(a) @ V) for a in range(m.n_actions)])


def value_iteration(m: Pomdp, stop: Stop = Stop()) -> MdpSolution:
    """Solve the underlying MDP of ``m`` (dense or sparse) to |V − V*| < precision (γ < 1).

    ``stop``'s precision defaults to 1e-6. For γ = 1, ``max_iterations`` is required and is the
    horizon; ``converged`` then only says the residual fell below the precision. The time limit
    stops after the first iteration that ends past it (the result says ``converged=False``).
    """
    return iterate(m, start_clock("value_iteration", m, stop))


def iterate(m: Pomdp, clock: Anytime) -> MdpSolution:
    """:func:`value_iteration` on a running clock (the fast informed bound's first phase shares its own)."""
    precision = clock.precision
    if m.discount >= 1.0:
        log.warning("value_iteration: '%s' is undiscounted; running %d steps (a finite horizon)", m.name,
                    clock.max_iterations)
    cap = before_solve(clock, m)
    fp = fixed_point(lambda Q: bellman(m, Q), upper_start(m), discount=m.discount, clock=clock, cap=cap)
    if not fp.converged and m.discount < 1.0 and fp.iterations == cap and not clock.spent(fp.iterations):
        log.info("value_iteration: '%s' not converged after %d iterations; solving by policy iteration", m.name, cap)
        pi = policy_iteration(m, fp.x, clock=clock, first_iteration=fp.iterations + 1)
        if pi is not None:
            fp = FixedPoint(pi.x, fp.iterations + pi.iterations, pi.residual, pi.error_bound,
                            pi.error_bound < precision or pi.converged)
    if not fp.converged:
        log.info("value_iteration: '%s' stopped after %d iterations, residual %.3g", m.name, fp.iterations, fp.residual)
    return MdpSolution(fp.x, fp.x.max(axis=0), fp.iterations, fp.residual, fp.error_bound, fp.converged, m.discount)


def qmdp(m: Pomdp, stop: Stop = Stop()) -> AlphaPolicy:
    """QMDP: alpha vectors Q[a] with actions a; V(b) = max_a b · Q[a] ≥ V*(b) when γ < 1.

    ``stop`` as for :func:`value_iteration`. ``meta`` records solver, bound ("upper"; "none"
    when γ = 1, where the vectors are the k-step MDP values and ``horizon`` says k), iterations,
    residual, error bound, converged.
    """
    c = start_clock("qmdp", m, stop)
    sol = iterate(m, c)
    return AlphaPolicy(sol.Q, np.arange(m.n_actions), solution_meta("qmdp", "upper", m, sol, c.precision))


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
