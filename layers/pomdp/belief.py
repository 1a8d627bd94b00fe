"""Belief tracking: Bayes' rule on a finite POMDP (seed 000, eq. 2)."""

from __future__ import annotations

import numpy as np

from layers.pomdp.model import ImpossibleObservation, Pomdp


def predict(m: Pomdp, b: np.ndarray, a: int) -> np.ndarray:
    """Prediction Σ_s T[a, s, s'] b(s), for one belief (S,) or a batch (N, S)."""
    return np.asarray(b @ m.trans(a))


def observation_probability(m: Pomdp, b: np.ndarray, a: int) -> np.ndarray:
    """P(o | a, b) = Σ_s' Z[a, s', o] Σ_s T[a, s, s'] b(s), shape (O,) or (N, O)."""
    return np.asarray(predict(m, b, a) @ m.obs(a))


def update(m: Pomdp, b: np.ndarray, a: int, o: int) -> np.ndarray:
    """b'(s') ∝ Z[a, s', o] · Σ_s T[a, s, s'] b(s)   (seed 000, eq. 2)."""
    unnormalised = predict(m, b, a) * m.obs_dense(a)[:, o]
    total = unnormalised.sum()
    if not total > 0.0:
        raise ImpossibleObservation(m.actions[a], m.observations[o])
    return unnormalised / total


def update_batch(m: Pomdp, B: np.ndarray, actions: np.ndarray | int, obs: np.ndarray) -> np.ndarray:
    """Eq. 2 for N beliefs at once: B (N, S), one action per row (or one for all), obs (N,).

    Raises :class:`ImpossibleObservation` naming the first row whose observation has
    probability zero; no row is ever NaN.
    """
    B = np.atleast_2d(np.asarray(B, dtype=float))
    obs = np.asarray(obs, dtype=int)
    acts = np.broadcast_to(np.asarray(actions, dtype=int), obs.shape)
    out = np.empty_like(B)
    for a in np.unique(acts):
        rows = np.flatnonzero(acts == a)
        pred = predict(m, B[rows], int(a))
        out[rows] = pred * m.obs_dense(int(a))[:, obs[rows]].T
    totals = out.sum(axis=1)
    bad = np.flatnonzero(~(totals > 0.0))
    if bad.size:
        r = int(bad[0])
        raise ImpossibleObservation(m.actions[acts[r]], m.observations[obs[r]])
    return out / totals[:, None]
