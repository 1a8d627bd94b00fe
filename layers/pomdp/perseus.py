"""Perseus: randomized point-based value iteration (Spaan and Vlassis 2005), anytime.

Indexing follows :mod:`layers.pomdp.model`. A set B of beliefs is gathered once by random
exploration (``n_beliefs`` beliefs from parallel random-action walks from b_0, with b_0 first).
Starting from the blind policies Γ_0 (a lower bound), each stage n builds Γ_{n+1} so that
V_{n+1}(b) ≥ V_n(b) for every b ∈ B, backing up only a random part of B:

    B̃ ← B;  Γ_{n+1} ← ∅
    while B̃ ≠ ∅:
        draw a few beliefs b uniformly from B̃ (a batch of up to ``batch``, one backup call)
        α = backup(Γ_n, b);  if α · b < V_n(b): α = argmax_{β ∈ Γ_n} β · b
        Γ_{n+1} ← Γ_{n+1} ∪ {α};  B̃ ← {b ∈ B̃ : V_{n+1}(b) < V_n(b)}

(Spaan and Vlassis draw one belief at a time; a small batch makes one vectorised call do the
work of several Python iterations and adds vectors that improve different parts of B.) Here
the new vectors join Γ_n as they are made, and Γ_{n+1} is the set of maxima on B of the union;
the vectors that they are made of stay in the policy (:class:`layers.pomdp.backup.Lower`), so
that its greedy execution earns at least its value.

When a stage improves no value on B by more than precision·(1 − γ)/γ, B is extended with
``n_beliefs`` beliefs met by running the current policy (ε-greedy, ε = ``explore``) from b_0,
until it holds ``max_beliefs``.

Bounds: lower = V_n(b_0) (b_0 ∈ B, so it never decreases); upper = the fast informed bound at
b_0. Stopping: time limit, gap below ``precision`` (default 1e-3), Ctrl-C (returns the policy so
far with ``meta["interrupted"] = True``), B full and converged, or ``max_iterations`` stages
(default 5,000); the precision, time limit and stages are the :class:`~layers.pomdp.anytime.Stop`
given to ``solve``.
"""

from __future__ import annotations

import hashlib
import logging
import math
from typing import Callable

import numpy as np

from layers.pomdp import bounds
from layers.pomdp.anytime import SEARCH_PRECISION, Anytime, Stop
from layers.pomdp.backup import Dynamics, Lower, Solution, backup, check, solution, store_size
from layers.pomdp.belief import update_batch
from layers.pomdp.model import Pomdp
from layers.pomdp.simulate import Sampler

log = logging.getLogger(__name__)


def explore(
    m: Pomdp, n: int, rng: np.random.Generator, *, act=None, epsilon: float = 1.0, walks: int = 32, max_steps: int = 200
) -> np.ndarray:
    """``n`` beliefs met by ``walks`` parallel runs from b_0 (restarted after ``max_steps``).

    Actions are uniform at random, or, when ``act`` (beliefs (N, S) -> actions) is given,
    ``act``'s choice with probability 1 − ε.
    """
    sampler = Sampler(m)
    s = sampler.start(walks, rng)
    B = np.tile(m.initial, (walks, 1))
    out, t = [], 0
    total = 0
    while total < n:
        a = rng.integers(m.n_actions, size=walks)
        if act is not None:
            greedy = rng.random(walks) >= epsilon
            a = np.where(greedy, np.asarray(act(B)), a)
        s, o = sampler.step(s, a, rng)
        B = update_batch(m, B, a, o)
        out.append(B)
        total += walks
        t += 1
        if t % max_steps == 0:
            s, B = sampler.start(walks, rng), np.tile(m.initial, (walks, 1))
    return np.vstack(out)[:n]


def _unique(B: np.ndarray) -> np.ndarray:
    """The rows of B, each once (equal to 12 decimals), in their first order (by digest: a sort
    of rows of ten thousand entries would take longer than the exploration that made them)."""
    seen: set[bytes] = set()
    first = []
    for i, row in enumerate(np.round(B, 12)):
        key = hashlib.blake2b(row.tobytes(), digest_size=16).digest()
        if key not in seen:
            seen.add(key)
            first.append(i)
    return B[first]


def stage(dyn: Dynamics, B: np.ndarray, low: Lower, rng: np.random.Generator, batch: int,
          keep: np.ndarray | None = None, expired: Callable[[], bool] | None = None,
          max_backups: int | None = None) -> tuple[float, int]:
    """One Perseus stage on ``low`` in place; returns (largest gain on B, backups done).

    The new vectors join Γ as they are made (so later backups of the stage can use them); at the
    end Γ is pruned to the maxima on B (and on the beliefs ``keep``, when another solver shares
    Γ), which are at least V_n everywhere on B, and the vectors the kept ones are made of stay in
    the policy (:class:`layers.pomdp.backup.Lower`). When ``expired()`` says so, or after
    ``max_backups`` beliefs have been backed up, the stage stops early (the values on B have
    still not gone down) and the gain is reported as infinite.
    """
    V = low.values(B)
    cur = np.full(B.shape[0], -np.inf)
    left = np.arange(B.shape[0])
    done = 0
    while left.size:
        if (expired is not None and expired()) or (max_backups is not None and done >= max_backups):
            low.prune(B if keep is None else np.vstack([B, keep]))
            return math.inf, done
        k = max(1, min(batch, left.size // 20))
        idx = rng.choice(left, size=k, replace=False)
        bk = backup(dyn, B[idx], low.vectors)
        done += k
        good = np.flatnonzero(bk.values >= V[idx])
        low.add_many(bk.vectors[good], bk.actions[good], bk.refs[good])
        if good.size:
            cur[left] = np.maximum(cur[left], (B[left] @ bk.vectors[good].T).max(axis=1))
        cur[idx] = np.maximum(cur[idx], V[idx])  # where the backup is worse, the old vector stays
        left = left[cur[left] < V[left]]
    low.prune(B if keep is None else np.vstack([B, keep]))
    return float(np.max(cur - V)), done


def solve(
    m: Pomdp,
    stop: Stop = Stop(),
    *,
    rng: np.random.Generator,
    n_beliefs: int | None = None,
    max_beliefs: int | None = None,
    batch: int = 16,
    explore_epsilon: float = 0.3,
) -> Solution:
    """Perseus on ``m`` (dense or sparse) until ``stop``; see the module doc. ``n_beliefs`` defaults
    to 1,000 (fewer when S is large, so that B stays under about 80 MB) and ``max_beliefs`` to 5 × that."""
    check("perseus", m, rng)
    clock = Anytime("perseus", stop, precision=SEARCH_PRECISION, max_iterations=5000)
    precision = clock.precision
    dyn = Dynamics(m)
    n = n_beliefs if n_beliefs is not None else int(min(1000, max(100, 2e6 // m.n_states)))
    cap = max_beliefs if max_beliefs is not None else 5 * n
    blind = bounds.blind_policy(m, clock.part())
    upper = bounds.fast_informed_bound(m, clock.part()).value(m.initial)
    B = _unique(np.vstack([m.initial[None, :], explore(m, n - 1, rng)]))
    low = Lower(blind.vectors, blind.actions, max(store_size(m.n_states), 2 * cap), m.n_observations)
    tol = precision * (1.0 - m.discount) / m.discount if m.discount > 0 else math.inf
    iteration, backups, interrupted = 0, 0, False
    try:
        while not clock.done(iteration):
            gain, done = stage(dyn, B, low, rng, batch)
            iteration += 1
            backups += done
            lower = float(low.values(m.initial)[0])
            clock.report(iteration, upper - lower, lower=lower, upper=upper, vectors=low.n, beliefs=len(B))
            if upper - lower < precision:
                break
            if gain < tol:  # a stage can gain nothing while Γ still changes: check the full residual
                gain = float(np.max(backup(dyn, B, low.vectors).values - low.values(B)))
            if gain < tol:
                if len(B) >= cap:
                    break
                policy = lambda X, G=low.vectors.copy(), A=low.actions.copy(): A[np.argmax(X @ G.T, axis=1)]  # noqa: E731
                more = explore(m, min(n, cap - len(B)), rng, act=policy, epsilon=explore_epsilon)
                grown = _unique(np.vstack([B, more]))
                if len(grown) == len(B):
                    break
                B = grown
    except KeyboardInterrupt:
        interrupted = True
        log.info("perseus: interrupted after %d stages; returning the best policy so far", iteration)
    Gamma, actions = low.policy()
    return solution(m, Gamma, actions, solver="perseus", upper=upper, iterations=iteration, beliefs=len(B),
                    clock=clock, interrupted=interrupted, backups=backups)
