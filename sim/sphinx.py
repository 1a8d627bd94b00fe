"""A real speech recogniser: PocketSphinx decodes the person's answer against the kb's labels.

Audio in, a distribution over the speech labels out (seed 001, IV.B.2: the recogniser
"deliver[s] discrete probability distributions over recognized utterances").

**Grammar** (:func:`grammar`). The decoder searches a JSGF grammar whose alternatives are the
phrases of every label (:class:`Vocabulary`: ``a`` is "a" or "table a" ...) and, for
``silence``, three garbage words that stand for "nothing usable": the silence phone ``SIL``,
the noise filler ``+NSN+`` and the unintelligible-speech filler ``+SPN+`` (babble). So a
rejection is a hypothesis of its own, with a score, scored on the same acoustic evidence.

**Scores** (:func:`label_scores`). PocketSphinx's n-best list (A* over the word lattice) gives
complete hypotheses with their path scores ``S_h`` (acoustic plus grammar log-likelihood,
in the decoder's integer log base 1.0001 units, each frame's acoustics normalised by the
best senone of that frame). A label's score is its best hypothesis's:
``s_l = max_{h -> l} S_h``; a label that no hypothesis among the first ``n_best`` reaches
has no score (``-inf``). The list may contain paths that end inside a phrase ("i" of
"i want one"); they belong to no label and are skipped.

**Distribution** (:class:`Calibration`). With ``F`` frames and the best score ``s* = max s_l``,

    z_l = (s_l - s*) / (T F) + b_l          (a label with a score)
    z_l = -g / T + b_l                      (a label without one: beyond the list)
    P(l) = (1 - eps) softmax(z)_l + eps / K

``T`` is a temperature per frame (PocketSphinx's likelihoods are far too sharp to be
probabilities: normalised as they are, :func:`raw_distribution`, they put almost all mass on
the top hypothesis, right or wrong), ``b`` a bias per label (the decoder's silence and
insertion penalties are not a prior of ours), ``g`` the score gap per frame assumed for labels
beyond the list and ``eps`` a floor. They are fitted by maximum likelihood on utterances at
one SNR (:func:`fit_calibration`), one set per SNR (:class:`CalibrationTable`: at an SNR where
words drown in babble, the same scores mean less), and kept in the kb. Under a uniform prior
over the labels the result is the normalised likelihood the filter's eq. 5 needs (as for
:mod:`sim.recognizer`).

The decoder itself (:class:`SphinxDecoder`) wraps ``pocketsphinx.Decoder`` (imported when
built: it is an optional extra, ``pip install '.[asr]'``); it holds no state between
utterances that matters, reads no file but its model at start, and decodes from memory.
"""

from __future__ import annotations

import difflib
import logging
import math
from dataclasses import dataclass, field
from typing import Iterable

import numpy as np
from scipy.optimize import minimize

from layers.transport.messages import SILENCE
from sim.speech_audio import RATE_HZ, Acoustics, Voices, to_pcm16

log = logging.getLogger(__name__)

LOG_BASE = 1.0001
"""PocketSphinx's log base: a score ``S`` is the log-likelihood ``S ln(1.0001)`` (x 2^10 for the
acoustic scale shift; both are absorbed by the temperature)."""

GARBAGE = {"garbage_sil": "SIL", "garbage_noise": "+NSN+", "garbage_babble": "+SPN+"}
"""Words (and their one phone) that stand for "nothing usable": label ``silence``."""


class SphinxError(ValueError):
    """A vocabulary, calibration or decoder setting is wrong; the message names it."""


@dataclass(frozen=True)
class Vocabulary:
    """``labels`` (the kb's speech categories, ``silence`` among them) and each other label's
    phrases, words of the decoder's dictionary (``a`` -> ("a", "table a"))."""

    labels: tuple[str, ...]
    phrases: dict[str, tuple[str, ...]]

    def __post_init__(self) -> None:
        if SILENCE not in self.labels:
            raise SphinxError(f"vocabulary: labels {list(self.labels)} lack '{SILENCE}'")
        for label in self.phrases:
            if label not in self.labels or label == SILENCE:
                hint = difflib.get_close_matches(label, self.labels, n=1)
                raise SphinxError(f"vocabulary: phrases for '{label}', which is not a spoken label"
                                  + (f"; did you mean '{hint[0]}'?" if hint else "")
                                  + f" (labels: {[x for x in self.labels if x != SILENCE]})")
        seen: dict[str, str] = {}
        for label in self.labels:
            if label == SILENCE:
                continue
            if not self.phrases.get(label):
                raise SphinxError(f"vocabulary: label '{label}' has no phrase")
            for p in self.phrases[label]:
                if p != normalise(p) or not p:
                    raise SphinxError(f"vocabulary: phrase {p!r} of '{label}': expected lower-case words "
                                      "separated by single spaces")
                if p in seen:
                    raise SphinxError(f"vocabulary: phrase '{p}' belongs to both '{seen[p]}' and '{label}'")
                seen[p] = label

    @property
    def words(self) -> tuple[str, ...]:
        """Every word of every phrase, once, in order."""
        return tuple(dict.fromkeys(w for ps in self.phrases.values() for p in ps for w in p.split()))

    def label_of(self, hypothesis: str) -> str | None:
        """The label a decoded phrase stands for (a garbage word: ``silence``), else None."""
        text = normalise(hypothesis)
        if text in GARBAGE or text == "":
            return SILENCE
        for label, ps in self.phrases.items():
            if text in ps:
                return label
        return None


def normalise(text: str) -> str:
    """Lower case, single spaces, pronunciation variants ``want(2)`` as ``want``."""
    words = [w.split("(")[0] for w in text.lower().split()]
    return " ".join(words)


def grammar(vocab: Vocabulary, name: str = "reply") -> str:
    """The JSGF grammar: one utterance is one phrase of a label or one garbage word."""
    alternatives = [p for label in vocab.labels if label != SILENCE for p in vocab.phrases[label]]
    alternatives += list(GARBAGE)
    return f"#JSGF V1.0;\ngrammar {name};\npublic <{name}> = {' | '.join(alternatives)};\n"


def label_scores(hypotheses: Iterable[tuple[str, float]], vocab: Vocabulary) -> np.ndarray:
    """``s_l = max over hypotheses h of label l of S_h`` (module docstring); ``-inf`` where none."""
    s = np.full(len(vocab.labels), -np.inf)
    for text, score in hypotheses:
        label = vocab.label_of(text)
        if label is not None and math.isfinite(score):
            i = vocab.labels.index(label)
            s[i] = max(s[i], score)
    return s


@dataclass(frozen=True)
class Calibration:
    """``P(l) = (1 - eps) softmax(z)_l + eps / K`` with ``z`` of the module docstring."""

    temperature: float = 1.0 / (1024 * math.log(LOG_BASE) * 100)
    """Score units per frame per unit of logit (the default: the decoder's own likelihoods, in
    nats, for a one-second utterance)."""
    bias: tuple[float, ...] = ()
    gap: float = 1e6
    """Score units per frame below the best for a label beyond the n-best list (the default: none)."""
    floor: float = 0.0

    def check(self, labels: tuple[str, ...]) -> None:
        if not (self.temperature > 0 and math.isfinite(self.temperature)):
            raise SphinxError(f"calibration: temperature {self.temperature!r} must be a positive number")
        if self.bias and len(self.bias) != len(labels):
            raise SphinxError(f"calibration: {len(self.bias)} biases for {len(labels)} labels {list(labels)}")
        if not (self.gap >= 0 and math.isfinite(self.gap)) or not 0.0 <= self.floor < 1.0:
            raise SphinxError(f"calibration: gap {self.gap!r} must be >= 0 and floor {self.floor!r} in [0, 1)")

    def logits(self, scores: np.ndarray, frames: np.ndarray | int) -> np.ndarray:
        """``z`` (n, K) for score rows ``scores`` (n, K) of utterances of ``frames`` frames."""
        s = np.atleast_2d(np.asarray(scores, dtype=float))
        f = np.maximum(np.asarray(frames, dtype=float).reshape(-1, 1), 1.0)
        top = s.max(axis=1, keepdims=True)
        top = np.where(np.isfinite(top), top, 0.0)
        z = np.where(np.isfinite(s), (s - top) / (self.temperature * f), -self.gap / self.temperature)
        return z + (np.asarray(self.bias) if self.bias else 0.0)

    def distribution(self, scores: np.ndarray, frames: np.ndarray | int) -> np.ndarray:
        """``P`` (n, K), rows summing to 1."""
        z = self.logits(scores, frames)
        z = z - z.max(axis=1, keepdims=True)
        p = np.exp(z)
        p /= p.sum(axis=1, keepdims=True)
        return (1.0 - self.floor) * p + self.floor / p.shape[1]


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
            raise SphinxError(f"calibration: {len(self.snr_db)} SNRs for {len(self.entries)} entries, "
                              "expected one or more, as many of each")
        if any(b <= a for a, b in zip(self.snr_db, self.snr_db[1:])) or not all(map(math.isfinite, self.snr_db)):
            raise SphinxError(f"calibration: SNRs {list(self.snr_db)} must be finite and increasing")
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

        def logit(p: float) -> float:
            p = min(max(p, 1e-12), 1 - 1e-12)
            return math.log(p / (1 - p))

        bias = tuple(lin(x, y) for x, y in zip(a.bias or (0.0,) * len(b.bias), b.bias or (0.0,) * len(a.bias)))
        return Calibration(temperature=math.exp(lin(math.log(a.temperature), math.log(b.temperature))),
                           gap=math.exp(lin(math.log(max(a.gap, 1e-12)), math.log(max(b.gap, 1e-12)))),
                           floor=1.0 / (1.0 + math.exp(-lin(logit(a.floor), logit(b.floor)))), bias=bias)

    def distribution(self, scores: np.ndarray, frames: np.ndarray | int, snr_db: float) -> np.ndarray:
        return self.at(snr_db).distribution(scores, frames)


NAT = 1024 * math.log(LOG_BASE)
"""Nats per score unit (PocketSphinx's log base and its 2^10 acoustic shift)."""


def raw_distribution(scores: np.ndarray) -> np.ndarray:
    """The decoder's own scores normalised, ``P(l) ∝ exp(NAT s_l)`` (0 beyond the n-best list):
    what a recogniser that trusted PocketSphinx's likelihoods would report."""
    s = np.atleast_2d(np.asarray(scores, dtype=float))
    top = s.max(axis=1, keepdims=True)
    p = np.where(np.isfinite(s), np.exp(NAT * (s - np.where(np.isfinite(top), top, 0.0))), 0.0)
    empty = p.sum(axis=1) == 0
    p[empty] = 1.0
    return p / p.sum(axis=1, keepdims=True)


FIT_BOUNDS = {"log_temperature": (math.log(1e-3), math.log(1e4)), "log_gap": (math.log(1e-3), math.log(1e4)),
              "logit_floor": (-14.0, 4.0), "bias": (-10.0, 10.0)}
"""Bounds of the fitted parameters (so a degenerate fit, at an SNR where nothing is heard, stays finite)."""

BIAS_PRIOR = 0.01
"""Weight of the ridge term ``BIAS_PRIOR sum_l b_l^2`` added to the mean negative log-likelihood."""


def fit_calibration(scores: np.ndarray, frames: np.ndarray, true: np.ndarray) -> Calibration:
    """Maximum-likelihood ``T``, ``b`` (``b`` of the first label fixed at 0), ``g`` and ``eps``:

        minimise  -(1/n) sum_n log P_n(true_n) + BIAS_PRIOR sum_l b_l^2

    over held-out utterances, by L-BFGS-B on ``log T``, ``log g``, ``logit eps`` and ``b`` within
    :data:`FIT_BOUNDS`, from a few starting temperatures (the best optimum kept)."""
    s = np.asarray(scores, dtype=float)
    f = np.asarray(frames, dtype=float)
    t = np.asarray(true, dtype=int)
    n, K = s.shape
    if len(f) != n or len(t) != n or n == 0:
        raise SphinxError(f"fit: {n} score rows, {len(f)} frame counts and {len(t)} labels: expected equal, > 0")

    def unpack(x: np.ndarray) -> Calibration:
        return Calibration(temperature=float(np.exp(x[0])), gap=float(np.exp(x[1])),
                           floor=float(1.0 / (1.0 + np.exp(-x[2]))), bias=(0.0, *map(float, x[3:])))

    def objective(x: np.ndarray) -> float:
        p = unpack(x).distribution(s, f)[np.arange(n), t]
        return float(-np.log(np.maximum(p, 1e-300)).mean() + BIAS_PRIOR * np.sum(x[3:] ** 2))

    b = FIT_BOUNDS
    bounds = [b["log_temperature"], b["log_gap"], b["logit_floor"]] + [b["bias"]] * (K - 1)
    best = None
    for t0 in (0.1, 3.0, 30.0):
        x0 = np.array([math.log(t0), math.log(5.0 * t0), -4.0] + [0.0] * (K - 1))
        r = minimize(objective, x0, method="L-BFGS-B", bounds=bounds)
        if best is None or r.fun < best.fun:
            best = r
    return unpack(best.x)


@dataclass(frozen=True)
class SphinxConfig:
    """Everything the backend needs: vocabulary, acoustics, voices, calibration, n-best depth."""

    vocabulary: Vocabulary
    acoustics: Acoustics = Acoustics()
    voices: Voices = Voices()
    calibration: CalibrationTable = CalibrationTable((0.0,), (Calibration(),))
    n_best: int = 100


@dataclass(frozen=True)
class Decoded:
    """One utterance decoded: each label's score (``-inf`` beyond the n-best list), the frames,
    and the decoder's best hypothesis (its words, ``""`` for none)."""

    scores: np.ndarray
    frames: int
    best: str = ""
    hypotheses: tuple[tuple[str, float], ...] = field(default=(), repr=False)


class SphinxDecoder:
    """PocketSphinx (en-us acoustic model shipped with the package) searching :func:`grammar`."""

    def __init__(self, vocab: Vocabulary, n_best: int = 100, **config) -> None:
        try:
            import pocketsphinx
        except ModuleNotFoundError:
            raise SphinxError("the sphinx speech backend needs pocketsphinx: pip install '.[asr]'") from None
        if n_best < 1:
            raise SphinxError(f"decoder: n_best = {n_best}, expected >= 1")
        self.vocab = vocab
        self.n_best = n_best
        self._decoder = pocketsphinx.Decoder(lm=None, loglevel="FATAL", samprate=RATE_HZ, **config)
        missing = [w for w in vocab.words if self._decoder.lookup_word(w) is None]
        if missing:
            raise SphinxError(f"decoder: words {missing} are not in PocketSphinx's en-us dictionary")
        for word, phone in GARBAGE.items():
            self._decoder.add_word(word, phone, True)
        self._decoder.add_jsgf_string("reply", grammar(vocab))
        self._decoder.activate_search("reply")

    def decode(self, audio: np.ndarray) -> Decoded:
        """Decode one utterance (float samples at 16 kHz); never raises on what it hears."""
        d = self._decoder
        d.start_utt()
        d.process_raw(to_pcm16(audio), full_utt=True)
        d.end_utt()
        hyp = d.hyp()
        found: list[tuple[str, float]] = []
        for k, h in enumerate(d.nbest() or ()):
            if k >= self.n_best:
                break
            if h is not None and h.score > 0.0:
                found.append((h.hypstr, math.log(h.score) / math.log(LOG_BASE)))
        scores = label_scores(found, self.vocab)
        if not np.isfinite(scores).any():  # no usable hypothesis: a rejection
            scores[self.vocab.labels.index(SILENCE)] = 0.0
        return Decoded(scores=scores, frames=int(d.n_frames()),
                       best=hyp.hypstr if hyp is not None else "", hypotheses=tuple(found))


# ---- the kb's [speech_sphinx] ---------------------------------------------------------------

TABLE = "speech_sphinx"
"""The kb table of this backend (``kb/{scenario}/speech_sphinx.toml``)."""


def config_for(scenario) -> SphinxConfig:
    """The backend of ``scenario``'s ``[speech_sphinx]`` table: ``phrases`` (required), ``n_best``,
    ``acoustics``, ``voices`` and ``calibration`` (each optional: the defaults of
    :class:`~sim.speech_audio.Acoustics`, :class:`~sim.speech_audio.Voices` and the raw
    :class:`Calibration`). The labels are the kb's speech source categories. Errors are
    :class:`~layers.kb.KbError` naming the file and key."""
    import dataclasses

    from layers.kb import KbError
    from layers.kb.errors import suggest

    path = scenario.files.get(TABLE) if scenario.files else None
    path = path or scenario.root
    table = scenario.reserved.get(TABLE)
    if table is None:
        raise KbError(path, (TABLE,), f"scenario '{scenario.name}' has no [{TABLE}] table: the sphinx speech "
                      "backend needs its phrases (see kb/waiter/speech_sphinx.toml)")
    try:
        labels = tuple(scenario.source("speech").categories)
    except KeyError as e:
        raise KbError(scenario.files.get("sources", path), ("sources", "speech"), str(e).strip("'\"")) from None
    allowed = ("phrases", "n_best", "acoustics", "voices", "calibration")
    for k in table:
        if k not in allowed:
            raise KbError(path, (TABLE, k), f"unknown key '{k}'{suggest(k, allowed)}; expected one of {list(allowed)}")

    def sub(name: str, cls, convert) -> object:
        given = table.get(name, {})
        if not isinstance(given, dict):
            raise KbError(path, (TABLE, name), f"expected a table, got {type(given).__name__}")
        names = [f.name for f in dataclasses.fields(cls)]
        kw = {}
        for k, v in given.items():
            if k not in names:
                raise KbError(path, (TABLE, name, k), f"unknown key '{k}'{suggest(k, names)}; expected one of {names}")
            try:
                kw[k] = convert(k, v)
            except (TypeError, ValueError) as e:
                raise KbError(path, (TABLE, name, k), f"{v!r}: {e}") from None
        try:
            return cls(**kw)
        except (TypeError, ValueError) as e:
            raise KbError(path, (TABLE, name), str(e)) from None

    def plain(k, v):
        if isinstance(v, list):
            return tuple(v)
        if isinstance(v, bool) or not isinstance(v, (int, float, str)):
            raise ValueError("expected a number, a string or a list")
        return v

    phrases = table.get("phrases")
    if not isinstance(phrases, dict):
        raise KbError(path, (TABLE, "phrases"), "expected a table {label = [phrases]} for every spoken label")
    for k, v in phrases.items():
        if not isinstance(v, list) or not all(isinstance(p, str) for p in v):
            raise KbError(path, (TABLE, "phrases", k), f"expected a list of phrases (strings), got {v!r}")
    try:
        vocab = Vocabulary(labels, {k: tuple(v) for k, v in phrases.items()})
    except SphinxError as e:
        raise KbError(path, (TABLE, "phrases"), str(e).removeprefix("vocabulary: ")) from None

    def entry(k, v):
        if k == "bias":
            if not isinstance(v, dict):
                raise ValueError("expected a table {label = bias}")
            for label in v:
                if label not in labels:
                    raise ValueError(f"'{label}' is not a speech label{suggest(label, labels)}")
            return tuple(float(v.get(label, 0.0)) for label in labels)
        return float(plain(k, v))

    given = table.get("calibration", {})
    if not isinstance(given, dict):
        raise KbError(path, (TABLE, "calibration"), f"expected a table, got {type(given).__name__}")
    for k in given:
        if k not in ("fitted", "snr"):
            raise KbError(path, (TABLE, "calibration", k), f"unknown key '{k}'{suggest(k, ['fitted', 'snr'])}; "
                          "expected 'fitted' (how) and [[speech_sphinx.calibration.snr]] entries")
    rows = given.get("snr", [])
    if not isinstance(rows, list) or not all(isinstance(r, dict) for r in rows):
        raise KbError(path, (TABLE, "calibration", "snr"), "expected an array of tables [[speech_sphinx.calibration.snr]]")
    names = [f.name for f in dataclasses.fields(Calibration)]
    snrs, entries = [], []
    for i, row in enumerate(rows):
        if "snr_db" not in row:
            raise KbError(path, (TABLE, "calibration", "snr", i), "no snr_db: the SNR this entry was fitted at")
        kw = {}
        for k, v in row.items():
            if k == "snr_db":
                continue
            if k not in names:
                raise KbError(path, (TABLE, "calibration", "snr", i, k), f"unknown key '{k}'{suggest(k, names)}; "
                              f"expected snr_db and {names}")
            try:
                kw[k] = entry(k, v)
            except (TypeError, ValueError) as e:
                raise KbError(path, (TABLE, "calibration", "snr", i, k), f"{v!r}: {e}") from None
        try:
            snrs.append(float(plain("snr_db", row["snr_db"])))
        except ValueError as e:
            raise KbError(path, (TABLE, "calibration", "snr", i, "snr_db"), str(e)) from None
        entries.append(Calibration(**kw))
    cal = CalibrationTable(tuple(snrs), tuple(entries), str(given.get("fitted", ""))) if rows else \
        SphinxConfig.__dataclass_fields__["calibration"].default
    try:
        cal.check(labels)
    except SphinxError as e:
        raise KbError(path, (TABLE, "calibration"), str(e).removeprefix("calibration: ")) from None
    n_best = table.get("n_best", 100)
    if isinstance(n_best, bool) or not isinstance(n_best, int) or n_best < 1:
        raise KbError(path, (TABLE, "n_best"), f"{n_best!r} is not an integer >= 1")
    return SphinxConfig(vocabulary=vocab, acoustics=sub("acoustics", Acoustics, plain),
                        voices=sub("voices", Voices, plain), calibration=cal, n_best=n_best)
