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

**Distribution**: the label scores go through the kb's calibration
(:mod:`sim.speech_calibration`: Platt scaling of the top label, per expected SNR).

The decoder itself (:class:`SphinxDecoder`) wraps ``pocketsphinx.Decoder`` (imported when
built: it is an optional extra, ``pip install '.[asr]'``); it resets its feature extraction
(noise and cepstral-mean estimates) before each utterance, so an utterance decodes the same
whatever came before; it reads no file but its model at start, and decodes from memory.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from typing import Iterable, Mapping

import numpy as np

from layers.suggest import suggest
from layers.transport.messages import SILENCE
from sim.speech_audio import RATE_HZ, Acoustics, Voices, to_pcm16
from sim.speech_calibration import LOG_BASE, Calibration, CalibrationError, CalibrationTable

log = logging.getLogger(__name__)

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
                spoken = [x for x in self.labels if x != SILENCE]
                raise SphinxError(f"vocabulary: phrases for '{label}', which is not a spoken label"
                                  f"{suggest(label, spoken)} (labels: {spoken})")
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
class SphinxConfig:
    """Everything the backend needs: vocabulary, acoustics, voices, calibration, n-best depth."""

    vocabulary: Vocabulary
    acoustics: Acoustics = Acoustics()
    voices: Voices = Voices()
    calibration: CalibrationTable | None = None
    """None: not fitted yet (the node refuses to start; benchmarks/speech_calibration.py fits it)."""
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
        d.reinit_feat()  # each utterance on its own: no noise or cepstral-mean estimate carried over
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


def config_for(scenario, require_calibration: bool = True) -> SphinxConfig:
    """The backend of ``scenario``'s ``[speech_sphinx]`` table: ``phrases`` (required), ``n_best``,
    ``acoustics`` and ``voices`` (optional: the defaults of :class:`~sim.speech_audio.Acoustics`
    and :class:`~sim.speech_audio.Voices`) and ``calibration`` (required unless
    ``require_calibration`` is False, as for fitting one). The labels are the kb's speech source
    categories. Errors are :class:`~layers.kb.KbError` naming the file and key."""
    from layers.kb import KbError

    path = (scenario.files.get(TABLE) if scenario.files else None) or scenario.root
    table = scenario.reserved.get(TABLE)
    if table is None:
        raise KbError(path, (TABLE,), f"scenario '{scenario.name}' has no [{TABLE}] table: the sphinx speech "
                      "backend needs its phrases (see kb/waiter/speech_sphinx.toml)")
    try:
        labels = tuple(scenario.source("speech").categories)
    except KeyError as e:
        raise KbError(scenario.files.get("sources", path), ("sources", "speech"), str(e).strip("'\"")) from None
    _known(path, (TABLE,), table, ("phrases", "n_best", "acoustics", "voices", "calibration"))
    cal = _calibration(path, table.get("calibration", {}), labels)
    if cal is None and require_calibration:
        raise KbError(path, (TABLE, "calibration"), "no [[speech_sphinx.calibration.snr]] entries: fit them with "
                      "python benchmarks/speech_calibration.py --write-kb")
    n_best = table.get("n_best", 100)
    if isinstance(n_best, bool) or not isinstance(n_best, int) or n_best < 1:
        raise KbError(path, (TABLE, "n_best"), f"{n_best!r} is not an integer >= 1")
    return SphinxConfig(vocabulary=_vocabulary(path, table.get("phrases"), labels),
                        acoustics=_record(path, (TABLE, "acoustics"), table.get("acoustics", {}), Acoustics),
                        voices=_record(path, (TABLE, "voices"), table.get("voices", {}), Voices),
                        calibration=cal, n_best=n_best)


def _known(path, key: tuple, table: object, allowed) -> dict:
    from layers.kb import KbError

    if not isinstance(table, Mapping):
        raise KbError(path, key, f"expected a table, got {type(table).__name__}")
    for k in table:
        if k not in allowed:
            raise KbError(path, (*key, k), f"unknown key '{k}'{suggest(k, allowed)}; expected one of {list(allowed)}")
    return table


def _value(v: object) -> object:
    """A TOML number, string or list (as a tuple) for a dataclass field."""
    if isinstance(v, list):
        return tuple(v)
    if isinstance(v, bool) or not isinstance(v, (int, float, str)):
        raise ValueError("expected a number, a string or a list")
    return v


def _record(path, key: tuple, table: object, cls, convert=lambda k, v: _value(v)):
    """``cls(**table)``, each key a field of ``cls``; errors name the key."""
    import dataclasses

    from layers.kb import KbError

    _known(path, key, table, [f.name for f in dataclasses.fields(cls)])
    kw = {}
    for k, v in table.items():
        try:
            kw[k] = convert(k, v)
        except (TypeError, ValueError) as e:
            raise KbError(path, (*key, k), f"{v!r}: {e}") from None
    try:
        return cls(**kw)
    except (TypeError, ValueError) as e:
        raise KbError(path, key, str(e)) from None


def _vocabulary(path, phrases: object, labels: tuple[str, ...]) -> Vocabulary:
    from layers.kb import KbError

    if not isinstance(phrases, Mapping):
        raise KbError(path, (TABLE, "phrases"), "expected a table {label = [phrases]} for every spoken label")
    for k, v in phrases.items():
        if not isinstance(v, list) or not all(isinstance(p, str) for p in v):
            raise KbError(path, (TABLE, "phrases", k), f"expected a list of phrases (strings), got {v!r}")
    try:
        return Vocabulary(labels, {k: tuple(v) for k, v in phrases.items()})
    except SphinxError as e:
        raise KbError(path, (TABLE, "phrases"), str(e).removeprefix("vocabulary: ")) from None


def _calibration(path, given: object, labels: tuple[str, ...]) -> CalibrationTable | None:
    """``[speech_sphinx.calibration]``: ``fitted`` and one ``[[...snr]]`` table per SNR (None if none)."""
    from layers.kb import KbError

    key = (TABLE, "calibration")
    _known(path, key, given, ("fitted", "snr"))
    rows = given.get("snr", [])
    if not isinstance(rows, list) or not all(isinstance(r, Mapping) for r in rows):
        raise KbError(path, (*key, "snr"), "expected an array of tables [[speech_sphinx.calibration.snr]]")
    if not rows:
        return None

    def per_label(k, v):
        if k not in ("bias",):
            return float(_value(v))
        if not isinstance(v, Mapping):
            raise ValueError("expected a table {label = number}")
        for label in v:
            if label not in labels:
                raise ValueError(f"'{label}' is not a speech label{suggest(label, labels)}")
        return tuple(float(v.get(label, 0.0)) for label in labels)

    snrs, entries = [], []
    for i, row in enumerate(rows):
        if "snr_db" not in row:
            raise KbError(path, (*key, "snr", i), "no snr_db: the SNR this entry was fitted at")
        try:
            snrs.append(float(_value(row["snr_db"])))
        except (TypeError, ValueError) as e:
            raise KbError(path, (*key, "snr", i, "snr_db"), str(e)) from None
        entries.append(_record(path, (*key, "snr", i), {k: v for k, v in row.items() if k != "snr_db"},
                               Calibration, per_label))
    table = CalibrationTable(tuple(snrs), tuple(entries), str(given.get("fitted", "")))
    try:
        table.check(labels)
    except CalibrationError as e:
        raise KbError(path, key, str(e).removeprefix("calibration: ")) from None
    return table
