"""Calibration of the speech backend's scores: from decoder scores to the reported distribution.

The scores are PocketSphinx's (:mod:`sim.sphinx`: each label's best path score in the n-best
list). Its likelihoods are far too sharp to be probabilities: normalised as they are
(:func:`raw_distribution`) they put almost all mass on the top hypothesis, right or wrong. With ``F`` frames, ``s* = max s_l`` and each label's margin
per frame ``m_l = (s* - s_l) / F`` (``gap`` for a label beyond the list), the reported
distribution is Platt scaling of the top label on the runner-up's margin ``m_2``, with its own
slope, curvature and intercept for a garbage word and for a word on top (and an intercept for a
label alone in the list), and a temperature ``T`` and biases ``b`` for the others::

    P(top) = sigmoid(c_k + a_k m_2 + q_k m_2^2)
    P(l)   = (1 - P(top)) softmax_{l != top}(-m_l / T + b_l)
    P     <- (1 - eps) P + eps / K
    P(r)  <- sigmoid(d_k + e_k logit P(r)),   r = argmax_l P(l), the others rescaled to the rest

The last line is top-label calibration of what is reported: when a garbage word is on the
decoder's top and not believed, the label reported on top is the runner-up, whose probability
came from the temperature, fitted for every label at once and not for being the one on top.
Measured on 3000 utterances per SNR from held-out speakers (fitted on 2400, December 2026), the
top-label ECE without -> with the last line: -5 dB 0.064 -> 0.048, 0 dB 0.063 -> 0.025 (right
0.41 of the time at a mean confidence of 0.36 without it, 0.41 with), +5 dB 0.040 -> 0.045,
within 0.003 elsewhere; the log-likelihood of the truth better or equal at every SNR.

The parameters are fitted by maximum likelihood on utterances at one SNR
(:func:`fit_calibration`: the first three lines, then the last on them), one set per SNR (:class:`CalibrationTable`: at an SNR where words
drown in babble the same scores mean less, and the robot knows roughly what SNR to expect), and
kept in the kb. Under a uniform prior over the labels the result is the normalised likelihood
the filter's eq. 5 needs (as for :mod:`sim.recognizer`).

Pure numpy (and scipy's optimiser for the fit).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
from scipy.optimize import minimize

LOG_BASE = 1.0001
"""PocketSphinx's log base: a score ``S`` is the log-likelihood ``S ln(1.0001)`` times 2^10 (its
acoustic scale shift), so :data:`NAT` nats per score unit."""


class CalibrationError(ValueError):
    """A calibration is malformed; the message names the parameter."""


@dataclass(frozen=True)
class Calibration:
    """Platt scaling of the decoder's top label, a temperature for the others::

        P(top) = sigmoid(c_s + a_s m_2 + q_s m_2^2)   a garbage word on top, m_2 its margin
        P(top) = sigmoid(c_w + a_w m_2 + q_w m_2^2)   a word on top
        P(top) = sigmoid(c_alone)                     no other label in the n-best list
        P(l)   = (1 - P(top)) softmax_{l != top}(-m_l / T + b_l)     the others
        P     <- (1 - eps) P + eps / K
        P(r)  <- sigmoid(d_k + e_k logit P(r))     r = argmax P, k: a garbage word or a word on
        P(l)  <- P(l) (1 - P(r)') / (1 - P(r))     the decoder's top; l != r, rescaled

    with ``m_l = (s* - s_l) / F`` a label's score below the best, per frame (``gap`` for a label
    beyond the n-best list), ``m_2`` the runner-up's. A word far ahead of the others is likely
    right; a garbage word is likely right only some way ahead (noise alone): close behind it
    the words are nearly as good, and far ahead of every word it is babble-like speech that the
    grammar did not fit, a missed word (measured: at 5 dB, silence is right 0.51 of the time at
    margins below 7 per frame, 0.88 at 7-11, 0.05 above 19), hence the quadratic terms (a word's
    accuracy too rises with its lead and falls again at the largest leads). The last two lines
calibrate the label reported on top (module docstring); ``d = 0, e = 1`` leaves it as it is."""

    slope_silence: float
    curve_silence: float
    slope_word: float
    curve_word: float
    c_silence: float
    c_word: float
    c_alone: float
    temperature: float
    gap: float
    bias: tuple[float, ...]
    floor: float = 0.0
    top_c_silence: float = 0.0
    top_slope_silence: float = 1.0
    top_c_word: float = 0.0
    top_slope_word: float = 1.0

    def check(self, labels: tuple[str, ...]) -> None:
        values = (self.slope_silence, self.curve_silence, self.slope_word, self.curve_word, self.c_silence,
                  self.c_word, self.c_alone, self.top_c_silence, self.top_slope_silence, self.top_c_word,
                  self.top_slope_word, *self.bias)
        if not all(math.isfinite(v) for v in values):
            raise CalibrationError(f"calibration: slopes, intercepts and biases must be finite, got {values}")
        if not (self.temperature > 0 and math.isfinite(self.temperature)):
            raise CalibrationError(f"calibration: temperature {self.temperature!r} must be a positive number")
        if len(self.bias) != len(labels):
            raise CalibrationError(f"calibration: {len(self.bias)} biases for {len(labels)} labels {list(labels)}")
        if not (self.gap >= 0 and math.isfinite(self.gap)) or not 0.0 <= self.floor < 1.0:
            raise CalibrationError(f"calibration: gap {self.gap!r} must be >= 0 and floor {self.floor!r} in [0, 1)")

    def distribution(self, scores: np.ndarray, frames: np.ndarray | int,
                     silence: int = 0) -> np.ndarray:
        """``P`` (n, K), rows summing to 1, for score rows ``scores`` (n, K) of utterances of
        ``frames`` frames; ``silence`` is the index of the silence label."""
        p, sil = self.first_stage(scores, frames, silence)
        return self.top_label(p, sil)

    def first_stage(self, scores: np.ndarray, frames: np.ndarray | int,
                    silence: int = 0) -> tuple[np.ndarray, np.ndarray]:
        """The distribution before the top-label step (every line of the docstring but the last
        two), and for each row whether a garbage word is on the decoder's top."""
        s = np.atleast_2d(np.asarray(scores, dtype=float))
        n, K = s.shape
        f = np.maximum(np.broadcast_to(np.asarray(frames, dtype=float), (n,)), 1.0)[:, None]
        present = np.isfinite(s)
        best = s.max(axis=1, keepdims=True)
        m = np.where(present, (np.where(np.isfinite(best), best, 0.0) - s) / f, self.gap)
        top = np.argmin(m, axis=1)
        rows = np.arange(n)
        m2 = np.partition(np.where(present, m, np.inf), 1, axis=1)[:, 1]
        alone = ~np.isfinite(m2)
        sil = top == silence
        x = np.where(alone, 0.0, m2)
        logit = np.where(sil, self.c_silence + (self.slope_silence + self.curve_silence * x) * x,
                         self.c_word + (self.slope_word + self.curve_word * x) * x)
        p_top = _sigmoid(np.where(alone, self.c_alone, logit))
        z = -m / self.temperature + np.asarray(self.bias)
        z[rows, top] = -np.inf
        z -= z.max(axis=1, keepdims=True)
        rest = np.exp(z)
        p = rest / rest.sum(axis=1, keepdims=True) * (1.0 - p_top)[:, None]
        p[rows, top] = p_top
        return (1.0 - self.floor) * p + self.floor / K, sil

    def top_label(self, p: np.ndarray, sil: np.ndarray) -> np.ndarray:
        """The top-label step on :meth:`first_stage`'s ``p`` and ``sil``."""
        return _recalibrate_top(p, np.where(sil, self.top_c_silence, self.top_c_word),
                                np.where(sil, self.top_slope_silence, self.top_slope_word))


def _recalibrate_top(p: np.ndarray, c: np.ndarray, slope: np.ndarray) -> np.ndarray:
    """Each row of ``p`` with its top ``P(r) -> sigmoid(c + slope logit P(r))`` and the other
    labels rescaled to share the rest (``c``, ``slope``: one per row)."""
    rows = np.arange(len(p))
    r = p.argmax(axis=1)
    conf = p[rows, r]
    new = _sigmoid(c + slope * np.log(np.maximum(conf, 1e-300) / np.maximum(1.0 - conf, 1e-300)))
    q = p * ((1.0 - new) / np.maximum(1.0 - conf, 1e-300))[:, None]
    q[rows, r] = new
    return q


def _sigmoid(x: np.ndarray) -> np.ndarray:
    return 0.5 * (1.0 + np.tanh(0.5 * np.asarray(x, dtype=float)))


def _logit(p: float) -> float:
    p = min(max(p, 1e-12), 1 - 1e-12)
    return math.log(p / (1 - p))


@dataclass(frozen=True)
class CalibrationTable:
    """One :class:`Calibration` per SNR (dB, increasing), fitted on utterances heard at that SNR;
    between two SNRs each parameter is interpolated linearly (the temperature and the gap in
    log, the floor in logit), outside the range the nearest entry holds.

    The SNR is the one the robot expects (:meth:`sim.speech_audio.Acoustics.snr_db` of the
    person's distance, which the robot tracks, and the ambient noise level, which it measures
    between utterances; not the speaker's own vocal effort, which it cannot know): a decoder's
    scores alone cannot tell words drowned in babble from babble, and how often words are
    drowned depends on the SNR."""

    snr_db: tuple[float, ...]
    entries: tuple[Calibration, ...]
    fitted: str = ""

    def check(self, labels: tuple[str, ...]) -> None:
        if not self.entries or len(self.snr_db) != len(self.entries):
            raise CalibrationError(f"calibration: {len(self.snr_db)} SNRs for {len(self.entries)} entries, "
                                   "expected one or more, as many of each")
        if any(b <= a for a, b in zip(self.snr_db, self.snr_db[1:])) or not all(map(math.isfinite, self.snr_db)):
            raise CalibrationError(f"calibration: SNRs {list(self.snr_db)} must be finite and increasing")
        for c in self.entries:
            c.check(labels)

    def at(self, snr_db: float) -> Calibration:
        """The calibration for an expected SNR of ``snr_db``."""
        r = self.snr_db
        if len(r) == 1 or snr_db <= r[0]:
            return self.entries[0]
        if snr_db >= r[-1]:
            return self.entries[-1]
        j = int(np.searchsorted(r, snr_db))
        w = (snr_db - r[j - 1]) / (r[j] - r[j - 1])
        a, b = self.entries[j - 1], self.entries[j]

        def lin(x: float, y: float) -> float:
            return (1 - w) * x + w * y

        def log(x: float, y: float) -> float:
            return math.exp(lin(math.log(max(x, 1e-12)), math.log(max(y, 1e-12))))

        return Calibration(slope_silence=lin(a.slope_silence, b.slope_silence),
                           curve_silence=lin(a.curve_silence, b.curve_silence),
                           slope_word=lin(a.slope_word, b.slope_word), curve_word=lin(a.curve_word, b.curve_word),
                           c_silence=lin(a.c_silence, b.c_silence),
                           c_word=lin(a.c_word, b.c_word), c_alone=lin(a.c_alone, b.c_alone),
                           temperature=log(a.temperature, b.temperature),
                           gap=log(a.gap, b.gap), bias=tuple(lin(x, y) for x, y in zip(a.bias, b.bias)),
                           floor=float(_sigmoid(lin(_logit(a.floor), _logit(b.floor)))),
                           top_c_silence=lin(a.top_c_silence, b.top_c_silence),
                           top_slope_silence=lin(a.top_slope_silence, b.top_slope_silence),
                           top_c_word=lin(a.top_c_word, b.top_c_word), top_slope_word=lin(a.top_slope_word, b.top_slope_word))

    def distribution(self, scores: np.ndarray, frames: np.ndarray | int, snr_db: float,
                     silence: int = 0) -> np.ndarray:
        return self.at(snr_db).distribution(scores, frames, silence)


NAT = 1024 * math.log(LOG_BASE)
"""Nats per score unit."""


def raw_distribution(scores: np.ndarray) -> np.ndarray:
    """The decoder's own scores normalised, ``P(l) ∝ exp(NAT s_l)`` (0 beyond the n-best list):
    what a recogniser that trusted PocketSphinx's likelihoods would report."""
    s = np.atleast_2d(np.asarray(scores, dtype=float))
    top = s.max(axis=1, keepdims=True)
    p = np.where(np.isfinite(s), np.exp(NAT * (s - np.where(np.isfinite(top), top, 0.0))), 0.0)
    empty = p.sum(axis=1) == 0
    p[empty] = 1.0
    return p / p.sum(axis=1, keepdims=True)


FIT_BOUNDS = {"slope": (-5.0, 5.0), "curve": (-1.0, 1.0), "c": (-20.0, 20.0),
              "log_temperature": (math.log(1e-3), math.log(1e4)), "log_gap": (math.log(1e-3), math.log(1e4)),
              "logit_floor": (-14.0, 4.0), "bias": (-10.0, 10.0), "top_c": (-10.0, 10.0), "top_slope": (0.05, 20.0)}
"""Bounds of the fitted parameters (so a degenerate fit, at an SNR where nothing is heard, stays finite)."""

BIAS_PRIOR = 0.01
"""Weight of the ridge term ``BIAS_PRIOR sum_l b_l^2`` added to the mean negative log-likelihood."""

TOP_PRIOR = 1e-3
"""Weight of ``TOP_PRIOR sum_k (d_k^2 + (e_k - 1)^2)`` in the top-label fit: towards leaving the top
as it is where few utterances have a word on the decoder's top (at -10 dB, 2 of 1200)."""


def fit_calibration(scores: np.ndarray, frames: np.ndarray, true: np.ndarray, silence: int = 0) -> Calibration:
    """Maximum likelihood: minimise ``-(1/n) sum_n log P_n(true_n) + BIAS_PRIOR sum_l b_l^2`` over
    utterances of one SNR (``b`` of the silence label fixed at 0), by L-BFGS-B within
    :data:`FIT_BOUNDS` on the slopes, curves and intercepts, ``log T``, ``log gap``, ``logit eps``
    and ``b``, from a few starting temperatures (the best optimum kept); then the same likelihood
    (with its ridge towards ``d = 0, e = 1``) over the top-label calibration ``d_k, e_k``
    alone, the rest held."""
    s = np.asarray(scores, dtype=float)
    f = np.asarray(frames, dtype=float)
    t = np.asarray(true, dtype=int)
    n, K = s.shape
    if len(f) != n or len(t) != n or n == 0:
        raise CalibrationError(f"fit: {n} score rows, {len(f)} frame counts and {len(t)} labels: expected equal, > 0")
    others = [k for k in range(K) if k != silence]

    def unpack(x: np.ndarray) -> Calibration:
        bias = np.zeros(K)
        bias[others] = x[10:]
        return Calibration(slope_silence=float(x[0]), curve_silence=float(x[8]), slope_word=float(x[1]),
                           curve_word=float(x[9]), c_silence=float(x[2]), c_word=float(x[3]), c_alone=float(x[4]),
                           temperature=float(np.exp(x[5])), gap=float(np.exp(x[6])), floor=float(_sigmoid(x[7])),
                           bias=tuple(map(float, bias)))

    def objective(x: np.ndarray) -> float:
        p = unpack(x).distribution(s, f, silence)[np.arange(n), t]
        return float(-np.log(np.maximum(p, 1e-300)).mean() + BIAS_PRIOR * np.sum(x[10:] ** 2))

    b = FIT_BOUNDS
    bounds = ([b["slope"]] * 2 + [b["c"]] * 3 + [b["log_temperature"], b["log_gap"], b["logit_floor"]]
              + [b["curve"]] * 2 + [b["bias"]] * (K - 1))
    best = None
    for t0 in (1.0, 10.0, 100.0):
        x0 = np.array([0.0, 0.1, 0.0, 0.0, 2.0, math.log(t0), math.log(30.0), -8.0, 0.0, 0.0] + [0.0] * (K - 1))
        r = minimize(objective, x0, method="L-BFGS-B", bounds=bounds)
        if best is None or r.fun < best.fun:
            best = r
    first = unpack(best.x)

    def top(x: np.ndarray) -> Calibration:
        return replace(first, top_c_silence=float(x[0]), top_slope_silence=float(x[1]), top_c_word=float(x[2]),
                       top_slope_word=float(x[3]))

    p1, sil = first.first_stage(s, f, silence)   # held: only the top-label step changes

    def top_objective(x: np.ndarray) -> float:
        p = top(x).top_label(p1, sil)[np.arange(n), t]
        return float(-np.log(np.maximum(p, 1e-300)).mean()
                     + TOP_PRIOR * (x[0] ** 2 + (x[1] - 1) ** 2 + x[2] ** 2 + (x[3] - 1) ** 2))

    r = minimize(top_objective, np.array([0.0, 1.0, 0.0, 1.0]), method="L-BFGS-B",
                 bounds=[b["top_c"], b["top_slope"]] * 2)
    return top(r.x)
