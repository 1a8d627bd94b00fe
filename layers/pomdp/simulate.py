"""Seeded Monte-Carlo evaluation of any policy on a finite POMDP.

N runs advance together, one step at a time. Run i starts in s_0 ~ b_0 (``m.initial``) with
belief b_0, and at step t = 0 .. H-1:

    a_t = policy.act(B_t)[i]                       B_t is the (N, S) batch of beliefs
    r_t = R[a_t, s_t]
    s_{t+1} ~ T[a_t, s_t, :]
    o_{t+1} ~ Z[a_t, s_{t+1}, :]
    b_{t+1} = update(b_t, a_t, o_{t+1})            seed 000, eq. 2

and its discounted return is G_i = Σ_t γ^t r_t with γ = ``m.discount``. The estimate is the
mean of G over runs, its sample standard deviation (ddof = 1) and the 95 % half-width
t_{0.975, N-1} · sd / √N (Student's t: 1.96 only as N grows; 2.78 at N = 5, :func:`ci95`).

Sampling is by inversion: one uniform u per run and draw, and the index chosen from a row p
is the first j with cumsum(p)[j] > u · Σp. The cumulative sums run left to right over the
non-zero entries only (zeros do not change a running sum), so a dense model and its sparse
copy draw the same states and observations from the same generator. (Their beliefs agree to
rounding, which can only matter for a policy whose choice is tied to the last bit.)

Beliefs of a sparse model whose initial belief has a small support are kept as a csr matrix
(N, S) and updated sparse (RockSample_7_8: 12,545 states, at most 256 in any belief); the
policy is always given a dense (N, S) array.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Callable, Iterator, TypeAlias

import numpy as np
import scipy.sparse as sp

from layers.pomdp.belief import update_batch
from layers.pomdp.model import ImpossibleObservation, Pomdp
from layers.pomdp.policy import Policy

log = logging.getLogger(__name__)

Beliefs: TypeAlias = np.ndarray | sp.csr_array
SPARSE_BELIEF_DENSITY = 0.1  # keep csr beliefs when b_0's support is at most this share of S


class SimulationError(RuntimeError):
    """A simulated run cannot continue (a policy returned a bad action, a belief underflowed)."""


@dataclass(frozen=True)
class Evaluation:
    """Monte-Carlo estimate of a policy's expected discounted return from the initial belief."""

    mean: float
    ci95: float
    std: float
    runs: int
    horizon: int
    discount: float

    def __str__(self) -> str:
        return f"{self.mean:.4f} ± {self.ci95:.4f} (95% CI, {self.runs} runs × {self.horizon} steps, γ={self.discount:g})"


@dataclass(frozen=True)
class Step:
    """One step of a traced run: in ``state`` with ``belief``, do ``action``, get ``reward``,
    move to ``next_state`` and observe ``observation`` (all indices into the model's names)."""

    t: int
    state: int
    belief: np.ndarray
    action: int
    reward: float
    next_state: int
    observation: int


class RowSampler:
    """Draws a column index from chosen rows of a row-stochastic matrix (dense or csr)."""

    def __init__(self, P: np.ndarray | sp.csr_array) -> None:
        self._dense: np.ndarray | None  # row cumsums when P is dense; None for csr
        if isinstance(P, np.ndarray):
            self._dense = np.cumsum(np.asarray(P, dtype=float), axis=1)
            self._total = self._dense[:, -1].copy()
            return
        P = sp.csr_array(P)
        self._dense = None
        self._indptr = P.indptr.astype(np.int64)
        self._indices = P.indices.astype(np.int64)
        self._cum = np.empty(P.data.shape, dtype=float)
        lengths = np.diff(self._indptr)
        for n in np.unique(lengths[lengths > 0]):  # rows of equal length share one cumsum call
            rows = np.flatnonzero(lengths == n)
            pos = self._indptr[rows, None] + np.arange(n)
            self._cum[pos] = np.cumsum(P.data[pos], axis=1)
        self._total = np.zeros(P.shape[0])
        has = lengths > 0
        self._total[has] = self._cum[self._indptr[1:][has] - 1]
        self._steps = int(lengths.max(initial=0)).bit_length()

    def sample(self, rows: np.ndarray, u: np.ndarray) -> np.ndarray:
        """For each k, the first column j of row rows[k] with cumsum > u[k] · (row total)."""
        total = self._total[rows]
        target = np.minimum(u * total, np.nextafter(total, 0.0))
        if self._dense is not None:
            return (self._dense[rows] <= target[:, None]).sum(axis=1)
        lo = self._indptr[rows].copy()
        hi = self._indptr[rows + 1].copy()
        last = max(self._cum.size - 1, 0)
        for _ in range(self._steps + 1):  # bisection over each row's segment, all rows at once
            open_ = lo < hi
            if not open_.any():
                break
            mid = (lo + hi) // 2
            above = self._cum[np.minimum(mid, last)] > target
            hi = np.where(open_ & above, mid, hi)
            lo = np.where(open_ & ~above, mid + 1, lo)
        return self._indices[lo]


class Sampler:
    """The model's initial, transition and observation samplers, built once per model."""

    def __init__(self, m: Pomdp) -> None:
        self.initial = RowSampler(m.initial[None, :])
        self.trans = [RowSampler(m.trans(a)) for a in range(m.n_actions)]
        self.obs = [RowSampler(m.obs(a)) for a in range(m.n_actions)]

    def start(self, n: int, rng: np.random.Generator) -> np.ndarray:
        return self.initial.sample(np.zeros(n, dtype=np.int64), rng.random(n))

    def step(self, s: np.ndarray, a: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """Next states s' ~ T[a, s, :] and observations o ~ Z[a, s', :], one per run."""
        u_s, u_o = rng.random(s.size), rng.random(s.size)
        s2 = np.empty_like(s)
        o = np.empty_like(s)
        for act in np.unique(a):  # a loop over actions, each sampling all its runs at once
            k = np.flatnonzero(a == act)
            s2[k] = self.trans[act].sample(s[k], u_s[k])
            o[k] = self.obs[act].sample(s2[k], u_o[k])
        return s2, o


def _actions(m: Pomdp, policy: Policy, B: np.ndarray, t: int) -> np.ndarray:
    a = np.asarray(policy.act(B))
    if a.shape != (B.shape[0],) or a.dtype.kind not in "iu":
        raise SimulationError(
            f"step {t}: policy returned {a.dtype} of shape {a.shape}, expected ({B.shape[0]},) action indices"
        )
    bad = np.flatnonzero((a < 0) | (a >= m.n_actions))
    if bad.size:
        raise SimulationError(
            f"step {t}: policy returned action {int(a[bad[0]])} for run {int(bad[0])}; model '{m.name}' has {m.n_actions} actions"
        )
    return a.astype(np.int64)


def _start(m: Pomdp, n: int) -> Beliefs:
    """n copies of b_0: a csr matrix when the model is sparse and b_0 has at most 10 % of the
    states in its support (RockSample), else a dense array (Hallway2, or any dense model)."""
    B = np.tile(m.initial, (n, 1))
    if m.sparse and np.count_nonzero(m.initial) <= SPARSE_BELIEF_DENSITY * m.n_states:
        return sp.csr_array(B)
    return B


def _dense(B: Beliefs) -> np.ndarray:
    return B if isinstance(B, np.ndarray) else B.toarray()


def _sparse_update(m: Pomdp, B: sp.csr_array, a: np.ndarray, o: np.ndarray) -> sp.csr_array:
    """Eq. 2 for a csr batch of beliefs: B'[i] ∝ (B[i] @ T[a_i]) * Z[a_i, :, o_i], kept sparse.

    The beliefs of large sparse models (RockSample) have few non-zero entries, so this costs
    O(non-zeros) rather than O(N · S) per step.
    """
    parts, order = [], []
    for act in np.unique(a):  # a loop over actions, each updating all its runs at once
        rows = np.flatnonzero(a == act)
        P = sp.csr_array(B[rows] @ m.trans(int(act)))
        run = np.repeat(rows, np.diff(P.indptr))
        P.data *= m.obs_dense(int(act))[P.indices, o[run]]
        parts.append(P)
        order.append(rows)
    P = sp.csr_array(sp.vstack(parts, format="csr"))
    P = P[np.argsort(np.concatenate(order))] if len(parts) > 1 else P
    P.eliminate_zeros()
    totals = np.asarray(P.sum(axis=1)).ravel()
    bad = np.flatnonzero(~(totals > 0.0))
    if bad.size:
        r = int(bad[0])
        raise ImpossibleObservation(m.actions[a[r]], m.observations[o[r]])
    P.data /= np.repeat(totals, np.diff(P.indptr))
    return P


def _update(m: Pomdp, B: Beliefs, a: np.ndarray, o: np.ndarray, t: int) -> Beliefs:
    try:
        return update_batch(m, B, a, o) if isinstance(B, np.ndarray) else _sparse_update(m, B, a, o)
    except ImpossibleObservation as exc:
        raise SimulationError(
            f"step {t}: {exc}; the true state had (numerically) zero belief, which sampling from "
            f"model '{m.name}' cannot cause unless probabilities underflowed"
        ) from exc


def _check(m: Pomdp, policy: Policy, horizon: int) -> None:
    if not isinstance(horizon, (int, np.integer)) or horizon < 1:
        raise ValueError(f"horizon: {horizon!r}, expected a whole number of steps >= 1")
    check = getattr(policy, "check", None)
    if callable(check):
        check(m.n_states, m.n_actions)


def ci95(values) -> float:
    """Half-width of the 95 % confidence interval of the mean of ``values`` (Student's t,
    ``n - 1`` degrees of freedom); 0 for one value or none."""
    x = np.asarray(values, dtype=float)
    if x.size < 2:
        return 0.0
    from scipy.stats import t as student_t

    return float(student_t.ppf(0.975, x.size - 1) * x.std(ddof=1) / np.sqrt(x.size))


def walk(
    m: Pomdp, choose: Callable[[int, Beliefs], np.ndarray], *, runs: int, horizon: int, rng: np.random.Generator,
    last: Callable[[np.ndarray], None] | None = None,
) -> Iterator[tuple[int, np.ndarray, Beliefs, np.ndarray]]:
    """The steps of ``runs`` simulated runs of ``horizon`` steps (module doc), as they happen.

    At each step t it calls ``choose(t, B_t)`` on the batch of beliefs (an (N, S) array, or a csr
    matrix for a sparse model whose b_0 has a small support) for one action per run, then yields
    (t, s_t, B_t, a_t); the runs move on when the next step is asked for, so the draws from
    ``rng`` are the same whoever consumes the steps. The last step is yielded without its
    transition (it cannot change a return), unless ``last`` is given: then the last transition
    is drawn too and ``last(s_H)`` called with the states it ends in.
    """
    sampler = Sampler(m)
    s = sampler.start(runs, rng)
    B = _start(m, runs)
    for t in range(horizon):
        a = choose(t, B)
        yield t, s, B, a
        if t + 1 == horizon:
            if last is not None:
                last(sampler.step(s, a, rng)[0])
            break
        s, o = sampler.step(s, a, rng)
        B = _update(m, B, a, o, t)


def evaluate(m: Pomdp, policy: Policy, *, runs: int, horizon: int, rng: np.random.Generator) -> Evaluation:
    """Mean discounted return of ``policy`` over ``runs`` simulated runs of ``horizon`` steps."""
    if not isinstance(runs, (int, np.integer)) or runs < 2:
        raise ValueError(f"runs: {runs!r}, expected at least 2 (a confidence interval needs two)")
    _check(m, policy, horizon)
    G = np.zeros(runs)
    weight = 1.0
    choose = lambda t, B: _actions(m, policy, _dense(B), t)  # noqa: E731
    for _, s, _, a in walk(m, choose, runs=runs, horizon=horizon, rng=rng):
        G += weight * m.R[a, s]
        weight *= m.discount
    std = float(G.std(ddof=1))
    result = Evaluation(
        mean=float(G.mean()), ci95=ci95(G), std=std,
        runs=int(runs), horizon=int(horizon), discount=m.discount,
    )
    log.debug("evaluated on %s: %s", m.name, result)
    return result


@dataclass(frozen=True)
class Rollout:
    """N runs of H steps, every step kept: ``states`` (N, H + 1) holds s_0 .. s_H, ``actions``
    (N, H) a_0 .. a_{H−1} and ``rewards`` (N, H) r_t = R[a_t, s_t] (undiscounted)."""

    states: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray


def rollout(m: Pomdp, policy: Policy, *, runs: int, horizon: int, rng: np.random.Generator) -> Rollout:
    """``runs`` runs of ``horizon`` steps with every state, action and reward recorded (for
    scoring events such as reaching a goal); same dynamics and draws as :func:`evaluate`."""
    if not isinstance(runs, (int, np.integer)) or runs < 1:
        raise ValueError(f"runs: {runs!r}, expected at least 1")
    _check(m, policy, horizon)
    S = np.empty((runs, horizon + 1), dtype=np.int64)
    A = np.empty((runs, horizon), dtype=np.int64)
    G = np.empty((runs, horizon))
    choose = lambda t, B: _actions(m, policy, _dense(B), t)  # noqa: E731
    for t, s, _, a in walk(m, choose, runs=runs, horizon=horizon, rng=rng,
                           last=lambda s_h: S.__setitem__((slice(None), horizon), s_h)):
        S[:, t], A[:, t], G[:, t] = s, a, m.R[a, s]
    return Rollout(S, A, G)


def trace(m: Pomdp, policy: Policy, *, horizon: int, rng: np.random.Generator) -> list[Step]:
    """One run, step by step (for describing behaviour); same dynamics as :func:`evaluate`."""
    _check(m, policy, horizon)
    sampler = Sampler(m)
    s = sampler.start(1, rng)
    B = _start(m, 1)
    steps: list[Step] = []
    for t in range(horizon):
        b = _dense(B)
        a = _actions(m, policy, b, t)
        s2, o = sampler.step(s, a, rng)
        steps.append(Step(t, int(s[0]), b[0].copy(), int(a[0]), float(m.R[a[0], s[0]]), int(s2[0]), int(o[0])))
        B = _update(m, B, a, o, t)
        s = s2
    return steps
