"""HSVI2: heuristic search value iteration (Smith and Simmons 2004, 2005), anytime.

Indexing follows :mod:`layers.pomdp.model`. Two bounds on V* are kept:

- lower: alpha vectors Γ, started from the blind policies (:func:`layers.pomdp.bounds.blind_policy`),
  L(b) = max_k Γ_k · b; a point-based backup (:func:`layers.pomdp.backup.backup_one`) at each
  belief visited adds a vector.
- upper: a point set {(b_i, v_i)} with the sawtooth interpolation (Hauskrecht 2000) over the
  corner values c(s) = max_a F[a, s] of the fast informed bound F (:mod:`layers.pomdp.bounds`):

      U(b) = min( max_a F[a] · b,  b · c + min_i λ_i(b) (v_i − b_i · c) ),
      λ_i(b) = min_{s : b_i(s) > 0} b(s) / b_i(s)

  (only points whose support lies in b's support can have λ_i > 0; the rest are skipped). An
  upper backup at b adds the point (b, max_a [R[a] · b + γ Σ_o P(o | b, a) U(τ(b, a, o))]).

Every vector is the value of a conditional plan, and U stays above V* (convexity of V* and the
backup's monotonicity), so lower ≤ V*(b_0) ≤ upper at every moment, whatever stops the search.

Exploration (one trial from b_0, depth-first): at belief b of depth t, stop when
U(b) − L(b) ≤ ε γ^{−t}; else go to τ(b, a*, o*) with a* = argmax_a Q_U(b, a) and
o* = argmax_o P(o | b, a*) [U − L − ε γ^{−(t+1)}](τ(b, a*, o)); both bounds are backed up at
each belief on the way down and again on the way back. ε = ``precision``. Trials repeat until
U(b_0) − L(b_0) < ``precision`` (default 1e-3), the time limit, Ctrl-C (the policy so far is
returned with ``meta["interrupted"] = True``) or ``max_iterations`` trials (default 100,000): the
:class:`~layers.pomdp.anytime.Stop` given to ``solve``.

Engineering beyond the paper (each an option of :class:`Search`, passed through ``solve``):

- Q_U by branch and bound: an action's Q-value under the cheap cap (FIB, corners) bounds its
  sawtooth Q-value from above, so the sawtooth is only evaluated for actions that can still win.
- Batched sweeps: after each trial, the lower bound is backed up at every stored belief plus
  ``sweep_size`` (at most 2·10⁶ / S) beliefs drawn from a pool of successors met on the way (under the actions
  that are greedy for either bound), in one vectorised :func:`layers.pomdp.backup.backup` call,
  for up to ``sweep_share`` of the time; the upper bound likewise at the stored beliefs, for up
  to ``upper_share``. (``sweep_share=0, upper_share=0`` is plain HSVI2, and deterministic.)
- ``rollouts``: beliefs of simulated runs of the current lower-bound policy added to the pool
  per trial (default 0). ``relative_target``: trials aim at ε = max(precision, κ · gap(b_0))
  instead of ε = precision (default κ = 0).

Memory: vectors not maximal at any stored belief leave the backups (which leaves L(b_0)
unchanged); those that a kept vector is made of stay in the policy, in an archive (see
:class:`Lower`: this is what makes the greedy policy earn its lower bound); upper points that no longer lower U where they lie are pruned when the point store is full;
the stores hold at most about 200 MB each (``POINT_BYTES``).
"""

from __future__ import annotations

import inspect
import logging
import math

import numpy as np

from layers.pomdp import bounds
from layers.pomdp.anytime import SEARCH_PRECISION, Anytime, Stop
from layers.pomdp.backup import BLOCK_ELEMENTS, Dynamics, Lower, Solution, backup, backup_one, check, solution, store_size
from layers.pomdp.model import Pomdp
from layers.suggest import suggest
from layers.pomdp.belief import update_batch
from layers.pomdp.simulate import Sampler

log = logging.getLogger(__name__)



TINY = 1e-15
"""Belief entries below this are set to 0 (and the belief renormalised): deep in a trial they
would otherwise decay into subnormal floats, which make every product a hundred times slower."""


def clean(B: np.ndarray) -> np.ndarray:
    """Rows of B with entries below TINY zeroed and renormalised."""
    B = np.where(B < TINY, 0.0, B)
    return B / B.sum(axis=-1, keepdims=True)


class Upper:
    """The sawtooth upper bound over the FIB corners, capped by the FIB itself (module doc).

    Queries may come restricted to sorted columns ``cols`` (the states their beliefs can have,
    as :meth:`layers.pomdp.backup.Dynamics.local_successors` gives them): then only the points
    whose support lies in ``cols`` can lower U, found by each point's first and last state and
    its support size.
    """

    def __init__(self, fib: np.ndarray, capacity: int) -> None:
        self.F = fib
        self.c = fib.max(axis=0)
        S = fib.shape[1]
        self.P = np.empty((capacity, S))
        self.v = np.empty(capacity)
        self.d = np.empty(capacity)  # v_i − b_i · c (≤ 0)
        self.lo = np.empty(capacity, dtype=np.int64)  # first and last state of supp(b_i), its size
        self.hi = np.empty(capacity, dtype=np.int64)
        self.nz = np.empty(capacity, dtype=np.int64)
        self.n = 0
        self.index: dict[bytes, int] = {}

    def values(self, Bq: np.ndarray, cols: np.ndarray | None = None, *, skip_self: bool = False) -> np.ndarray:
        """U(b) for every row of Bq (M, S), or (M, len(cols)) over ``cols``. ``skip_self`` leaves
        out point i at query i (pruning; full rows only).

        λ_i(b) = 1 / max_s b_i(s) · w(s) with w = 1/b on supp(b) and 1e300 elsewhere, which is
        min over supp(b_i) of b / b_i, or (below 1e-280, then set to 0) b_i leaves supp(b).
        """
        Bq = np.atleast_2d(Bq)
        return self.refine(Bq, self.cap(Bq, cols), cols, skip_self=skip_self)

    def cap(self, Bq: np.ndarray, cols: np.ndarray | None = None) -> np.ndarray:
        """min(FIB(b), b · c): the bound before the points, cheap (A·S per belief)."""
        if cols is None:
            return np.minimum((Bq @ self.F.T).max(axis=1), Bq @ self.c)
        return np.minimum((Bq @ self.F[:, cols].T).max(axis=1), Bq @ self.c[cols])

    def refine(self, Bq: np.ndarray, out: np.ndarray, cols: np.ndarray | None = None, *,
               skip_self: bool = False) -> np.ndarray:
        """min(out, sawtooth over the points) for every row of Bq, given out = cap(Bq, cols)."""
        if self.n == 0:
            return out
        n = self.n
        if cols is None:
            P, d, c = self.P[:n], self.d[:n], self.c
        else:
            pts = np.flatnonzero((self.lo[:n] >= cols[0]) & (self.hi[:n] <= cols[-1]) & (self.d[:n] < -1e-12))
            if pts.size == 0:
                return out
            P = self.P[pts[:, None], cols[None, :]]
            inside = np.count_nonzero(P, axis=1) == self.nz[pts]  # supp(b_i) within cols
            P, d, c = P[inside], self.d[pts[inside]], self.c[cols]
            if d.size == 0:
                return out
        M, S = Bq.shape
        K = P.shape[0]
        with np.errstate(divide="ignore"):
            w = np.where(Bq > 0.0, 1.0 / Bq, 1e300)
        outside = P @ (Bq <= 0.0).T.astype(float)  # (K, M): mass of b_i outside supp(query)
        cand = (outside == 0.0) & (d < -1e-12)[:, None]
        if skip_self:
            np.fill_diagonal(cand, False)
        count = int(cand.sum())
        if count == 0:
            return out
        best = np.zeros(M)
        if count > 0.25 * cand.size:  # most pairs count: one broadcast over (queries, points, S)
            step = max(1, BLOCK_ELEMENTS // max(1, K * S))
            for lo in range(0, M, step):
                top = (w[lo:lo + step, None, :] * P[None, :, :]).max(axis=2)  # (m, K)
                lam = np.where(cand[:, lo:lo + step].T, 1.0 / top, 0.0)
                best[lo:lo + step] = np.minimum(0.0, (lam * d[None, :]).min(axis=1))
        else:
            pi, mi = np.nonzero(cand)
            step = max(1, BLOCK_ELEMENTS // S)
            for lo in range(0, pi.size, step):
                p, m = pi[lo:lo + step], mi[lo:lo + step]
                lam = 1.0 / (P[p] * w[m]).max(axis=1)
                np.minimum.at(best, m, lam * d[p])
        return np.minimum(out, Bq @ c + best)

    def add(self, b: np.ndarray, v: float) -> bool:
        """Record U(b) ≤ v; True if the bound went down at b."""
        key = np.round(b, 12).tobytes()
        i = self.index.get(key)
        if i is not None:
            if v < self.v[i]:
                self.v[i] = v
                self.d[i] = v - b @ self.c
                return True
            return False
        sup = np.flatnonzero(b)
        if v >= float(self.values(b[sup], sup)[0]) - 1e-12:
            return False
        if self.n == self.P.shape[0]:
            self.prune()
            if self.n == self.P.shape[0]:
                return False
        i = self.n
        self.P[i], self.v[i], self.d[i] = b, v, v - b @ self.c
        self.lo[i], self.hi[i], self.nz[i] = sup[0], sup[-1], sup.size
        self.index[key] = i
        self.n += 1
        return True

    def prune(self) -> None:
        """Drop points that the other points (or the FIB) already bound as tightly."""
        n = self.n
        others = self.values(self.P[:n], skip_self=True)
        keep = self.v[:n] < others - 1e-12
        self._keep(np.flatnonzero(keep))
        if self.n > 0.9 * self.P.shape[0]:  # still nearly full: keep the most improving half
            order = np.argsort(self.d[:self.n])[: self.n // 2]
            self._keep(np.sort(order))

    def _keep(self, rows: np.ndarray) -> None:
        k = rows.size
        self.P[:k], self.v[:k], self.d[:k] = self.P[rows], self.v[rows], self.d[rows]
        self.lo[:k], self.hi[:k], self.nz[:k] = self.lo[rows], self.hi[rows], self.nz[rows]
        self.n = k
        self.index = {np.round(self.P[i], 12).tobytes(): i for i in range(k)}


class Search:
    """The state shared by HSVI2 and SARSOP: dynamics, both bounds, the node computations."""

    def __init__(
        self, m: Pomdp, clock: Anytime, *, rng: np.random.Generator,
        sweep_share: float = 0.4, upper_share: float = 0.1, sweep_size: int = 512, relative_target: float = 0.0,
        rollouts: int = 0,
    ) -> None:
        self.m = m
        self.rollouts = rollouts
        self.relative_target = relative_target
        self.clock = clock
        self.rng = rng
        self.shares = (sweep_share, upper_share)
        self.spent = [0.0, 0.0]
        self.sweep_size = int(min(sweep_size, max(16, 2e6 // m.n_states)))  # one sweep stays short on big models
        self.sweeps = 0
        self.dyn = Dynamics(m)
        precision = clock.precision
        blind = bounds.blind_policy(m, clock.part())
        fib = bounds.fast_informed_bound(m, clock.part())
        capacity = store_size(m.n_states)
        self.lower = Lower(blind.vectors, blind.actions, capacity, m.n_observations)
        self.upper = Upper(fib.vectors, capacity)
        self.pool = np.empty((capacity, m.n_states))  # successors met on the way (lower-bound sweeps)
        self.pool_n = 0
        self.pool_keys: set[bytes] = set()
        self.gamma = m.discount
        self.sweep_tol = precision * (1.0 - m.discount)  # a sweep gaining less than this ends the sweeps
        span = (m.R.max() - m.R.min()) / (1.0 - m.discount)
        self.max_depth = int(min(2000, max(1, math.ceil(math.log(max(precision, 1e-12) / max(span, 1e-12)) / math.log(m.discount)))
                                 if 0 < m.discount < 1 else 1))

    def node(self, b: np.ndarray, *, update: bool = True) -> dict:
        """Bounds and Q-values at b (and, if ``update``, a backup of both bounds there).

        Returns p (A, O) = P(o | b, a), the successors' beliefs ``succ`` (A, O, C) over the
        states ``cols`` (C of them, all states for a dense model; :meth:`successor` gives one
        as a full belief), their bounds U, L (A, O), the Q-values Qu, Ql (A,), and U(b), L(b)
        after the update.
        """
        dyn = self.dyn
        J, cols = dyn.local_successors(b)
        where = None if cols.size == dyn.nS else cols
        p = J.sum(axis=2)
        ok = p > 0.0
        succ = np.zeros_like(J)
        succ[ok] = clean(J[ok] / p[ok][:, None])
        # Q_U by branch and bound: the cap bounds the sawtooth from above, so an action whose
        # Q-value under the cap is no better than the best refined one cannot be the maximum.
        U = np.zeros_like(p)
        U[ok] = self.upper.cap(succ[ok], where)
        Rb = dyn.R @ b
        Qu = Rb + self.gamma * (p * U).sum(axis=1)
        best = -math.inf
        for a in np.argsort(-Qu):
            if Qu[a] <= best:
                break
            k = ok[a]
            U[a, k] = self.upper.refine(succ[a, k], U[a, k], where)
            Qu[a] = Rb[a] + self.gamma * (p[a] * U[a]).sum()
            best = max(best, Qu[a])
        alpha, a, va, W, parts = backup_one(dyn, b, J, self.lower.vectors, cols)
        L = np.zeros_like(p)
        L[ok] = W[ok] / p[ok]
        Ql = Rb + self.gamma * W.sum(axis=1)
        sup = np.flatnonzero(b)
        lb = float((self.lower.vectors[:, sup] @ b[sup]).max())
        if update:
            if va > lb + 1e-12:
                self.lower.add(alpha, a, parts)
                lb = va
            self.upper.add(b, float(Qu.max()))
            for q in (Qu, Ql):
                k = int(np.argmax(q))
                self.remember(succ[k][ok[k]], where)
        ub = max(float(self.upper.values(b[sup], sup)[0]), lb)
        return {"p": p, "succ": succ, "cols": cols, "U": U, "L": L, "Qu": Qu, "Ql": Ql, "ub": ub, "lb": lb}

    def successor(self, info: dict, a: int, o: int) -> np.ndarray:
        """τ(b, a, o) as a full belief (S,), from what :meth:`node` returned at b."""
        out = np.zeros(self.m.n_states)
        out[info["cols"]] = info["succ"][a, o]
        return out

    def effort(self) -> float:
        """What the sweeps' shares are shares of: the seconds since the solve started (the
        hybrid solver counts backups instead, so that a seed gives one run)."""
        return self.clock.elapsed()

    def pause(self) -> bool:
        """Whether a trial should stop going down (and back up what it has): at the time limit."""
        return self.clock.expired()

    def meta(self) -> dict:
        """What the search did beyond its trials, for the policy's meta."""
        return {"sweeps": self.sweeps}

    def bounds_at_start(self) -> tuple[float, float]:
        b0 = self.m.initial
        lb = float(self.lower.values(b0)[0])
        return lb, max(float(self.upper.values(b0)[0]), lb)

    def remember(self, B: np.ndarray, cols: np.ndarray | None = None) -> None:
        """Add beliefs to the pool (once each, while there is room); rows over ``cols`` if given."""
        for b in B:
            if self.pool_n == self.pool.shape[0]:
                return
            if cols is not None:
                full = np.zeros(self.m.n_states)
                full[cols] = b
                b = full
            key = np.round(b, 9).tobytes()
            if key not in self.pool_keys:
                self.pool_keys.add(key)
                self.pool[self.pool_n] = b
                self.pool_n += 1

    def roll(self, walks: int = 16, epsilon: float = 0.2) -> None:
        """Advance ``walks`` simulated runs of the lower-bound policy (ε-greedy) by
        ``rollouts / walks`` steps, adding their beliefs to the pool; a run restarts from b_0
        after 3 / (1 − γ) steps."""
        m = self.m
        if not hasattr(self, "_walk"):
            self._sampler = Sampler(m)
            self._walk = [self._sampler.start(walks, self.rng), np.tile(m.initial, (walks, 1)), np.zeros(walks, int)]
        s, B, age = self._walk
        G, A = self.lower.vectors, self.lower.actions
        for _ in range(max(1, self.rollouts // walks)):
            a = np.where(self.rng.random(walks) < epsilon, self.rng.integers(m.n_actions, size=walks),
                         A[np.argmax(B @ G.T, axis=1)])
            s, o = self._sampler.step(s, a, self.rng)
            B = clean(update_batch(m, B, a, o))
            age += 1
            self.remember(B)
            old = age >= 3.0 / (1.0 - self.gamma)
            if old.any():
                s[old], B[old], age[old] = self._sampler.start(int(old.sum()), self.rng), m.initial, 0
        self._walk = [s, B, age]

    def maintain(self) -> None:
        """After a trial: batched sweeps of the lower bound (``sweep_share`` of the time) and of
        the upper bound (``upper_share``), each while it is under its share and still improving;
        then pruning of the lower bound if it has grown. Before the sweeps, ``rollouts`` beliefs
        met by running the current lower-bound policy (ε-greedy, ε = 0.2) from b_0 join the pool."""
        if self.rollouts > 0 and self.shares[0] > 0:
            self.roll()
        for which, sweep in ((0, self.sweep), (1, self.sweep_upper)):
            for _ in range(50):
                if self.shares[which] <= 0 or self.spent[which] > self.shares[which] * self.effort():
                    break
                if self.clock.expired():
                    return
                start = self.effort()
                changed = sweep()
                self.sweeps += 1
                self.spent[which] += self.effort() - start
                if not changed:
                    break
        if self.lower.full():
            self.prune_lower(self.beliefs(pool=True))

    def prune_lower(self, B: np.ndarray) -> None:
        self.lower.prune(B)

    def beliefs(self, *, pool: bool = False, sample: int | None = None) -> np.ndarray:
        """b_0 and the stored beliefs (the upper bound's points), with the pool (or ``sample``
        beliefs drawn from it) if asked."""
        parts = [self.m.initial[None, :], self.upper.P[:self.upper.n]]
        if pool and self.pool_n:
            if sample is not None and sample < self.pool_n:
                parts.append(self.pool[self.rng.choice(self.pool_n, size=sample, replace=False)])
            else:
                parts.append(self.pool[:self.pool_n])
        return np.vstack(parts)

    def sweep(self) -> bool:
        """Back up the lower bound at every stored belief at once (one vectorised call) and keep
        the vectors that improve it where they were made; True if one did by more than
        ``sweep_tol`` (then another sweep may pay). The beliefs are the stored points and up to
        ``sweep_size`` drawn from the pool."""
        B = self.beliefs(pool=True, sample=self.sweep_size)
        bk = backup(self.dyn, B, self.lower.vectors)
        gain = bk.values - self.lower.values(B)
        better = np.flatnonzero(gain > 1e-9)
        self.lower.add_many(bk.vectors[better], bk.actions[better], bk.refs[better])
        if self.lower.full():
            self.prune_lower(B)
        return better.size > 0 and float(gain.max()) > self.sweep_tol

    def sweep_upper(self) -> bool:
        """Back up the upper bound at every stored belief (values from the current U, then all
        stored at once); True if it went down somewhere by more than ``sweep_tol``."""
        B = self.beliefs()
        dyn = self.dyn
        N, S = B.shape
        new = np.empty(N)
        step = max(1, BLOCK_ELEMENTS // max(1, dyn.nA * dyn.nO * S))
        for lo in range(0, N, step):
            Bb = B[lo:lo + step]
            J = np.stack([dyn.predict(Bb, a)[:, None, :] * dyn.ZT[a][None] for a in range(dyn.nA)], axis=1)
            p = J.sum(axis=3)  # (n, A, O)
            ok = p > 0.0
            succ = np.zeros_like(J)
            succ[ok] = clean(J[ok] / p[ok][:, None])
            U = np.zeros_like(p)
            U[ok] = self.upper.cap(succ[ok])
            Rb = Bb @ dyn.R.T
            Q = Rb + self.gamma * (p * U).sum(axis=2)  # (n, A), upper bounds on the refined Q
            done = np.zeros(Q.shape, dtype=bool)
            best = np.full(len(Bb), -np.inf)
            for _ in range(dyn.nA):  # branch and bound, as in node(), for all beliefs at once
                Qo = np.where(done, -np.inf, Q)
                a = np.argmax(Qo, axis=1)
                rows = np.flatnonzero(Qo[np.arange(len(Bb)), a] > best)
                if rows.size == 0:
                    break
                sel = ok[rows, a[rows]]  # (r, O)
                r_idx, o_idx = np.nonzero(sel)
                U[rows[r_idx], a[rows][r_idx], o_idx] = self.upper.refine(
                    succ[rows[r_idx], a[rows][r_idx], o_idx], U[rows[r_idx], a[rows][r_idx], o_idx])
                Q[rows, a[rows]] = Rb[rows, a[rows]] + self.gamma * (p[rows, a[rows]] * U[rows, a[rows]]).sum(axis=1)
                done[rows, a[rows]] = True
                best[rows] = np.maximum(best[rows], Q[rows, a[rows]])
            new[lo:lo + step] = best
        old = self.upper.values(B)
        for b, v in zip(B, new):
            self.upper.add(b, float(v))
        return float(np.max(old - np.minimum(old, new))) > self.sweep_tol

    def trial(self, eps: float) -> int:
        """One HSVI trial from b_0 (module doc); returns its depth."""
        path = []
        b = self.m.initial
        for t in range(self.max_depth):
            if self.pause():
                break
            info = self.node(b)
            threshold = eps * self.gamma ** (-t)
            if info["ub"] - info["lb"] <= threshold:
                break
            a = int(np.argmax(info["Qu"]))
            excess = info["p"][a] * (info["U"][a] - info["L"][a] - threshold / self.gamma)
            o = int(np.argmax(excess))
            if info["p"][a, o] <= 0.0:
                break
            path.append(b)
            b = self.successor(info, a, o)
        for b in reversed(path):
            if self.clock.expired():
                break  # the updates on the way back only tighten the bounds: safe to skip
            self.node(b)
        return len(path)


def run(who: str, m: Pomdp, search_cls, stop: Stop, *, rng: np.random.Generator, **options) -> Solution:
    """The anytime loop shared by HSVI2, SARSOP and the hybrid (at most 100,000 trials)."""
    check(who, m, rng)
    known = [k for k, p in inspect.signature(search_cls.__init__).parameters.items() if p.kind is p.KEYWORD_ONLY]
    for k in options:
        if k not in known or k == "rng":
            raise ValueError(f"{who}: unknown option '{k}'{suggest(k, known)}; expected one of {', '.join(known[1:])}")
    clock = Anytime(who, stop, precision=SEARCH_PRECISION, max_iterations=100_000)
    precision = clock.precision
    search = search_cls(m, clock, rng=rng, **options)
    iteration, interrupted = 0, False
    lower, upper = search.bounds_at_start()
    try:
        while upper - lower >= precision and not clock.done(iteration):
            depth = search.trial(max(precision, search.relative_target * (upper - lower)))
            iteration += 1
            search.maintain()
            lower, upper = search.bounds_at_start()
            clock.report(iteration, upper - lower, lower=lower, upper=upper, vectors=search.lower.n,
                         beliefs=search.upper.n)
            log.debug("%s: trial %d reached depth %d", who, iteration, depth)
    except KeyboardInterrupt:
        interrupted = True
        log.info("%s: interrupted after %d trials; returning the best policy so far", who, iteration)
    lower, upper = search.bounds_at_start()
    vectors, actions = search.lower.policy()
    return solution(m, vectors, actions, solver=who, upper=upper, iterations=iteration,
                    beliefs=search.upper.n, clock=clock, interrupted=interrupted, **search.meta())


def solve(m: Pomdp, stop: Stop = Stop(), *, rng: np.random.Generator, **options) -> Solution:
    """HSVI2 on ``m`` (dense or sparse) until ``stop``; see the module doc. ``options`` are those of
    :class:`Search` (``sweep_share``, ``upper_share``, ``sweep_size``, ``rollouts``,
    ``relative_target``). ``rng`` draws the sweeps' pool beliefs (the trials are deterministic)."""
    return run("hsvi", m, Search, stop, rng=rng, **options)
