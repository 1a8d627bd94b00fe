"""Calibrated recognisers: n-best distributions whose confidence varies with the conditions.

One generative model serves speech and activity recognition (seed 001, IV.B.2: the modules
"deliver discrete probability distributions over recognized utterances" / activities). For a
true label ``t`` among ``K`` labels, with condition features ``f`` (distance, noise ...):

1. an accuracy ``q = q_min + (q_max - q_min) * sigmoid(b + w . f + sigma * eps)``, ``eps ~ N(0, 1)``
   (:class:`Accuracy`), known to the recogniser (the acoustic / tracking confidence);
2. the top hypothesis ``h = t`` with probability ``q``, else ``h ~ C[t, :]``, a confusion row
   with zero diagonal (confusable labels are likelier);
3. the reported distribution is the exact posterior of that model,

       P(t' | h, q) ∝ prior(t') * (q [t' = h] + (1 - q) C[t', h]).

Because the report is the generating model's own posterior, it is calibrated by construction:
among hypotheses reported with probability p, a fraction p is right, provided the true labels
are drawn from ``prior`` (:func:`expected_calibration_error` measures it). When the world's label
frequencies differ from ``prior``, calibration holds given the prior the recogniser assumes.

The default prior is uniform, on purpose: then the report is the normalised likelihood
``P(evidence | t')``, which is what the filter's eq. 5 needs, ``Σ_m P(m) O(m | s')``, since
``O(m | s')`` already says how often each label occurs in each state. A recogniser that
reported its posterior under the world's label frequencies would make the filter count those
frequencies twice (it would have to divide them out again).
Cutting the list to ``n_best`` entries (and renormalising) shifts mass to the kept entries; the
default keeps every label with non-zero probability, so the report stays the exact posterior.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from layers.suggest import suggest

log = logging.getLogger(__name__)


class RecognizerError(ValueError):
    """A recogniser's configuration or input is wrong; the message names the field."""


@dataclass(frozen=True)
class Accuracy:
    """``q = q_min + (q_max - q_min) * sigmoid(bias + weights . f + sigma * eps)``."""

    bias: float
    weights: tuple[float, ...]
    sigma: float = 0.8
    q_min: float = 0.2
    q_max: float = 0.98

    def __post_init__(self) -> None:
        if not (0.0 <= self.q_min <= self.q_max <= 1.0) or not self.sigma >= 0.0:
            raise RecognizerError(f"accuracy: expected 0 <= q_min <= q_max <= 1 and sigma >= 0, got q_min "
                                  f"{self.q_min:g}, q_max {self.q_max:g}, sigma {self.sigma:g}")

    def draw(self, features: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """One accuracy per row of ``features`` (shape (n, len(weights)))."""
        f = np.atleast_2d(np.asarray(features, dtype=float))
        if f.shape[1] != len(self.weights):
            raise RecognizerError(f"accuracy: features have {f.shape[1]} columns, expected "
                                  f"{len(self.weights)} (one per weight)")
        z = self.bias + f @ np.asarray(self.weights) + self.sigma * rng.standard_normal(len(f))
        return self.q_min + (self.q_max - self.q_min) / (1.0 + np.exp(-z))


class CalibratedRecognizer:
    """Labels, prior, confusion ``C[t, h]`` (zero diagonal, rows sum to 1) and an accuracy model."""

    def __init__(self, labels: tuple[str, ...], similarity: np.ndarray, accuracy: Accuracy,
                 prior: np.ndarray | None = None, n_best: int | None = None) -> None:
        self.labels = tuple(labels)
        K = len(self.labels)
        W = np.array(similarity, dtype=float)
        if W.shape != (K, K) or (W < 0).any():
            raise RecognizerError(f"recognizer: similarity must be a non-negative ({K}, {K}) array, "
                                  f"got shape {W.shape}")
        np.fill_diagonal(W, 0.0)
        rows = W.sum(axis=1, keepdims=True)
        if (rows <= 0).any():
            bad = self.labels[int(np.flatnonzero(rows[:, 0] <= 0)[0])]
            raise RecognizerError(f"recognizer: label '{bad}' is confusable with nothing "
                                  "(its similarity row is zero off the diagonal)")
        self.confusion = W / rows
        self.prior = np.full(K, 1.0 / K) if prior is None else np.asarray(prior, dtype=float)
        if self.prior.shape != (K,) or (self.prior <= 0).any() or abs(self.prior.sum() - 1) > 1e-9:
            raise RecognizerError(f"recognizer: prior must be {K} positive numbers summing to 1")
        self.accuracy = accuracy
        self.n_best = n_best
        self._cum = np.cumsum(self.confusion, axis=1)

    def index(self, label: str) -> int:
        if label not in self.labels:
            hint = suggest(label, self.labels)
            raise RecognizerError(f"recognizer: unknown label '{label}'{hint}; expected one of "
                                  f"{list(self.labels)}")
        return self.labels.index(label)

    def emit(self, true: np.ndarray, q: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """Top hypotheses: ``true`` with probability ``q``, else a draw from ``C[true, :]``."""
        true = np.asarray(true, dtype=int)
        u = rng.random(len(true))
        confused = np.minimum((self._cum[true] < u[:, None]).sum(axis=1), len(self.labels) - 1)
        keep = rng.random(len(true)) < q
        return np.where(keep, true, confused)

    def posterior(self, h: np.ndarray, q: np.ndarray) -> np.ndarray:
        """``P[n, t] ∝ prior(t) (q_n [t = h_n] + (1 - q_n) C[t, h_n])``, rows summing to 1."""
        h = np.asarray(h, dtype=int)
        q = np.asarray(q, dtype=float)[:, None]
        like = (1.0 - q) * self.confusion[:, h].T
        like[np.arange(len(h)), h] += q[:, 0]
        post = like * self.prior
        return post / post.sum(axis=1, keepdims=True)

    def recognize_many(self, true: np.ndarray, features: np.ndarray,
                       rng: np.random.Generator) -> np.ndarray:
        """Posterior rows (n, K) for true labels ``true`` (n,) under ``features`` (n, k)."""
        q = self.accuracy.draw(features, rng)
        return self.posterior(self.emit(true, q, rng), q)

    def recognize(self, true: str, features: np.ndarray, rng: np.random.Generator) -> dict[str, float]:
        """The n-best list ``label -> probability`` (sorted, summing to 1) for one true label."""
        post = self.recognize_many(np.array([self.index(true)]), np.atleast_2d(features), rng)[0]
        return self.nbest(post)

    def nbest(self, post: np.ndarray) -> dict[str, float]:
        order = np.argsort(-post, kind="stable")
        order = order[post[order] > 0.0]
        if self.n_best is not None:
            order = order[: self.n_best]
        p = post[order] / post[order].sum()
        return {self.labels[i]: float(v) for i, v in zip(order, p)}


def expected_calibration_error(probs: np.ndarray, hits: np.ndarray, n_bins: int = 10) -> float:
    """ECE = sum_b (n_b / n) |mean(hits in b) - mean(probs in b)| over ``n_bins`` equal-width bins."""
    probs = np.asarray(probs, dtype=float).ravel()
    hits = np.asarray(hits, dtype=float).ravel()
    if probs.shape != hits.shape or len(probs) == 0:
        raise RecognizerError(f"ece: probs and hits must be non-empty and equal in size, got "
                              f"{probs.shape} and {hits.shape}")
    b = np.minimum((probs * n_bins).astype(int), n_bins - 1)
    n = np.bincount(b, minlength=n_bins)
    sp = np.bincount(b, probs, minlength=n_bins)
    sh = np.bincount(b, hits, minlength=n_bins)
    return float(np.abs(sh - sp).sum() / len(probs))


SPEECH_LABELS = ("silence", "want", "no", "a", "b", "yes")
ACTIVITY_LABELS = ("point_a", "point_b", "wave", "idle", "leave")
CAMERA_BEST_RANGE_M = 1.5
"""Distance from the person at which the activity recogniser sees best."""


def speech_features(distance_m: float, noise: float) -> np.ndarray:
    """The speech recogniser's condition features: (distance to the person in m, noise level)."""
    return np.array([distance_m, noise], dtype=float)


def activity_features(distance_m: float, occlusion: float) -> np.ndarray:
    """The activity recogniser's features: (|distance - CAMERA_BEST_RANGE_M|, occlusion level)."""
    return np.array([abs(distance_m - CAMERA_BEST_RANGE_M), occlusion], dtype=float)


def speech_accuracy() -> Accuracy:
    """The speech recogniser's accuracy model by default (a scenario's world sets its own,
    :mod:`sim.worlds`): features (distance to the person in m, noise level)."""
    return Accuracy(bias=3.5, weights=(-0.9, -4.0), sigma=0.8, q_min=0.2, q_max=0.98)


def activity_accuracy() -> Accuracy:
    """The activity recogniser's accuracy model by default: features (|distance - 1.5 m|, occlusion)."""
    return Accuracy(bias=2.5, weights=(-1.5, -3.0), sigma=0.8, q_min=0.25, q_max=0.97)


def speech_recognizer(n_best: int | None = None, accuracy: Accuracy | None = None) -> CalibratedRecognizer:
    """Speech: features (distance to the person in m, background noise level in [0, 1]).

    Confusions: ``a``/``b`` and ``yes``/``no`` sound alike; anything short may be lost in
    ``silence`` and ``silence`` may be heard as a word in noise.
    """
    L = SPEECH_LABELS
    W = np.full((len(L), len(L)), 0.2)
    for x, y, w in (("a", "b", 2.0), ("yes", "no", 1.5), ("want", "no", 0.8), ("yes", "want", 0.6)):
        i, j = L.index(x), L.index(y)
        W[i, j] = W[j, i] = w
    W[0, :] = W[:, 0] = 0.6
    return CalibratedRecognizer(L, W, accuracy or speech_accuracy(), n_best=n_best)


def activity_recognizer(n_best: int | None = None, accuracy: Accuracy | None = None) -> CalibratedRecognizer:
    """Activity: features (|distance - 1.5 m| from the camera's best range, occlusion in [0, 1]).

    Confusions: the two pointing directions, pointing and waving, idling and leaving.
    """
    L = ACTIVITY_LABELS
    W = np.full((len(L), len(L)), 0.15)
    for x, y, w in (("point_a", "point_b", 2.0), ("wave", "point_a", 0.8), ("wave", "point_b", 0.8),
                    ("idle", "leave", 1.5), ("idle", "wave", 0.4)):
        i, j = L.index(x), L.index(y)
        W[i, j] = W[j, i] = w
    return CalibratedRecognizer(L, W, accuracy or activity_accuracy(), n_best=n_best)
