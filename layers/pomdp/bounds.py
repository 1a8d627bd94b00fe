"""Cheap bounds on the optimal POMDP value: the fast informed bound (upper) and blind policies (lower).

Indexing follows :mod:`layers.pomdp.model`: ``T[a, s, s']``, ``Z[a, s', o]``, ``R[a, s]``; the
alpha vectors are ``alpha[a, s]``, one per action, and each policy's value is
V(b) = max_a alpha[a] · b.

Fast informed bound (Hauskrecht 2000, "Value-function approximations for POMDPs", JAIR 13):

    alpha_a(s) = R[a, s] + γ Σ_o max_a' Σ_s' T[a, s, s'] Z[a, s', o] alpha_a'(s').

Moving the max inside the observation sum but outside the state sum makes it tighter than QMDP
(whose max is inside both) and still an upper bound on V*. Started from QMDP's Q, whose Bellman
image is below it, the iterates decrease monotonically and each is a valid upper bound.

Blind policies (same paper): always doing a, whatever is observed, is worth

    alpha_a = R[a] + γ T[a] alpha_a,

and max_a alpha_a · b ≤ V*(b). Started from min R / (1 − γ), the iterates increase monotonically
and each is a valid lower bound.

Both iterations are γ-contractions and stop like value iteration (see :mod:`layers.pomdp.mdp`):
when γ·residual/(1 − γ) < precision (default 1e-6), at the time limit or after ``max_iterations``
(:class:`~layers.pomdp.anytime.Stop`). For γ = 1 neither bound exists; ``max_iterations`` is then
required, the iteration starts from 0 and the vectors are k-step (finite-horizon) values.
"""

from __future__ import annotations

import logging

import numpy as np

from layers.pomdp.anytime import Stop
from layers.pomdp.mdp import FixedPoint, before_solve, fixed_point, fixed_policy_value, iterate, solution_meta, start_clock
from layers.pomdp.model import Pomdp
from layers.pomdp.policy import AlphaPolicy

log = logging.getLogger(__name__)

BLOCK_ELEMENTS = 1 << 22
"""Largest (S, observations, actions) block of the FIB product held at once (32 MB of floats)."""


def fib_backup(m: Pomdp, alpha: np.ndarray, Z: list[np.ndarray] | None = None) -> np.ndarray:
    """One FIB step: alpha'[a, s] = R[a, s] + γ Σ_o max_a' (T[a] @ (Z[a][:, o] ⊙ alpha_a'))[s].

    For each action, W[s', (o, a')] = Z[a, s', o] · alpha[a', s'] is formed for a block of
    observations and multiplied by T[a] in one product (sparse or dense), giving an
    (S, block, A) array whose max over a' is summed over o.
    """
    Z = Z if Z is not None else [m.obs_dense(a) for a in range(m.n_actions)]
    nA, nS, nO = m.n_actions, m.n_states, m.n_observations
    block = max(1, min(nO, BLOCK_ELEMENTS // max(1, nS * nA)))
    out = np.empty_like(m.R)
    for a in range(nA):
        total = np.zeros(nS)
        for lo in range(0, nO, block):
            hi = min(nO, lo + block)
            W = Z[a][:, lo:hi, None] * alpha.T[:, None, :]  # (S', block, A')
            M = np.asarray(m.trans(a) @ W.reshape(nS, -1)).reshape(nS, hi - lo, nA)
            total += M.max(axis=2).sum(axis=1)
        out[a] = m.R[a] + m.discount * total
    return out


def fast_informed_bound(m: Pomdp, stop: Stop = Stop()) -> AlphaPolicy:
    """The fast informed bound as an AlphaPolicy (vectors (A, S), actions arange(A)); an upper bound.

    Runs QMDP first (same precision; ``max_iterations`` caps each phase, the time limit covers
    both), then the FIB iteration from QMDP's Q. ``meta`` gives solver "fib", bound "upper", the
    FIB iterations, residual, error bound and converged flag, and the QMDP iterations under
    ``qmdp_iterations``.
    """
    clock = start_clock("fast_informed_bound", m, stop)
    if m.discount >= 1.0:
        alpha0, qmdp_iterations = np.zeros(m.R.shape), 0  # k steps from 0 bound the k-step value
    else:
        sol = iterate(m, clock)
        alpha0, qmdp_iterations = sol.Q, sol.iterations
    Z = [m.obs_dense(a) for a in range(m.n_actions)]
    fp = fixed_point(lambda alpha: fib_backup(m, alpha, Z), alpha0, discount=m.discount, clock=clock,
                     cap=clock.max_iterations, first_iteration=qmdp_iterations + 1)
    meta = solution_meta("fib", "upper", m, fp, clock.precision)
    meta["qmdp_iterations"] = qmdp_iterations
    if not fp.converged:
        log.info("fast_informed_bound: '%s' stopped after %d iterations, residual %.3g", m.name, fp.iterations, fp.residual)
    return AlphaPolicy(fp.x, np.arange(m.n_actions), meta)


def blind_backup(m: Pomdp, alpha: np.ndarray) -> np.ndarray:
    """alpha'[a] = R[a] + γ T[a] alpha[a] for every action (one product per action)."""
    out = np.empty_like(m.R)
    for a in range(m.n_actions):
        out[a] = m.R[a] + m.discount * np.asarray(m.trans(a) @ alpha[a])
    return out


def _blind_solved(m: Pomdp, fp: FixedPoint) -> FixedPoint:
    """Each blind policy's value solved exactly, (I − γ T[a]) alpha_a = R[a], shifted down by its
    certified error γ·r/(1 − γ) (r the residual) so that rounding cannot lift it above the truth."""
    alpha = np.stack([fixed_policy_value(m, np.full(m.n_states, a)) for a in range(m.n_actions)])
    residual = float(np.max(np.abs(blind_backup(m, alpha) - alpha)))
    error = m.discount * residual / (1.0 - m.discount)
    return FixedPoint(alpha - error, fp.iterations + 1, residual, error, True)


def blind_policy(m: Pomdp, stop: Stop = Stop()) -> AlphaPolicy:
    """The blind-policy lower bound as an AlphaPolicy (vectors (A, S), actions arange(A)).

    ``meta`` gives solver "blind", bound "lower", iterations, residual, error bound, converged.
    """
    clock = start_clock("blind_policy", m, stop)
    if m.discount < 1.0:
        alpha0 = np.full(m.R.shape, m.R.min() / (1.0 - m.discount))
    else:
        alpha0 = np.zeros(m.R.shape)
    cap = before_solve(clock, m)
    fp = fixed_point(lambda alpha: blind_backup(m, alpha), alpha0, discount=m.discount, clock=clock, cap=cap)
    if not fp.converged and m.discount < 1.0 and fp.iterations == cap and not clock.spent(fp.iterations):
        fp = _blind_solved(m, fp)
    if not fp.converged:
        log.info("blind_policy: '%s' stopped after %d iterations, residual %.3g", m.name, fp.iterations, fp.residual)
    return AlphaPolicy(fp.x, np.arange(m.n_actions), solution_meta("blind", "lower", m, fp, clock.precision))
