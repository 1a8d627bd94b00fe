"""The ``speech`` process's PocketSphinx backend: the person's words synthesised, mixed and decoded.

``layers run speech --speech-backend sphinx`` (``layers launch ... --speech-backend sphinx``). For each
utterance the simulator reports (``sim/truth/utterance``: the label, the distance to the robot
and the ambient noise level):

1. the person's voice: one per person, drawn from the run seed and the person's number (``person``
   of ``sim/truth/intent``), so the same person keeps one voice and the same seed gives the same
   people (:meth:`SphinxListener.voice`);
2. the phrase: one of the label's phrases (:class:`sim.sphinx.Vocabulary`), drawn from the
   node's generator;
3. the clean waveform: espeak-ng speaks the phrase in that voice (:class:`Espeak`, the only
   I/O here besides the bus: a subprocess, cached per (voice, phrase) in memory);
4. the sound at the microphone: cafeteria noise at the SNR the distance and noise level give
   (:mod:`sim.speech_audio`), drawn from the node's generator;
5. PocketSphinx decodes it (:class:`sim.sphinx.SphinxDecoder`) and the kb's calibration
   (:class:`sim.sphinx.Calibration`, ``[speech_sphinx]`` of the scenario) turns the label
   scores into the reported distribution.

Decoding happens inside the tick's handler, before the tick's report, so at ``--rate max`` the
simulator waits for it like for any recogniser; the same seed gives the same audio and the same
decoding, so the same ``Speech`` messages.
"""

from __future__ import annotations

import collections
import logging
import shutil
import subprocess

import numpy as np

from layers.transport.messages import SILENCE
from sim.speech_audio import RATE_HZ, AudioError, Voice, mix, noise_only, read_wav, trim
from sim.sphinx import Decoded, SphinxConfig, SphinxDecoder, SphinxError
from sim.streams import rng_for

log = logging.getLogger(__name__)


class Espeak:
    """espeak-ng as a synthesiser: ``say(voice, text)`` -> float samples at 16 kHz, cached in memory
    per (voice, phrase), the ``cache_size`` most recently used (a person has a voice of their own, so
    a long run would otherwise keep every past person's words: ~64 kB each, as float32)."""

    def __init__(self, executable: str = "espeak-ng", timeout_s: float = 20.0, cache_size: int = 1024) -> None:
        path = shutil.which(executable)
        if path is None:
            raise AudioError(f"the sphinx speech backend needs {executable} to synthesise speech "
                             "(Debian/Ubuntu: apt-get install espeak-ng)")
        self.path = path
        self.timeout_s = timeout_s
        self.cache_size = cache_size
        self._cache: collections.OrderedDict[tuple[Voice, str], np.ndarray] = collections.OrderedDict()

    def say(self, voice: Voice, text: str) -> np.ndarray:
        key = (voice, text)
        if key in self._cache:
            self._cache.move_to_end(key)
        else:
            argv = [self.path, "-v", voice.espeak, "-p", str(voice.pitch), "-s", str(voice.speed_wpm),
                    "--stdout", text]
            try:
                done = subprocess.run(argv, capture_output=True, check=True, timeout=self.timeout_s)
            except (subprocess.CalledProcessError, subprocess.TimeoutExpired) as e:
                err = getattr(e, "stderr", b"") or b""
                raise AudioError(f"espeak-ng failed for voice {voice.espeak}, text {text!r}: "
                                 f"{err.decode(errors='replace').strip() or e}") from None
            self._cache[key] = read_wav(done.stdout, f"espeak-ng ({voice.espeak}, {text!r})").astype(np.float32)
            while len(self._cache) > self.cache_size:
                self._cache.popitem(last=False)
        return self._cache[key]


class SphinxListener:
    """The person's words as audio, decoded: one ``hear`` per utterance (module docstring)."""

    def __init__(self, config: SphinxConfig, seed: int, rng: np.random.Generator,
                 decoder: SphinxDecoder | None = None, synth: Espeak | None = None,
                 keep: int | None = None) -> None:
        self.keep = keep
        self.config = config
        self.seed = int(seed)
        self.rng = rng
        self.synth = synth or Espeak()
        self.decoder = decoder or SphinxDecoder(config.vocabulary, n_best=config.n_best)
        self._voices: dict[int, Voice] = {}
        self._silence = config.vocabulary.labels.index(SILENCE)

    @property
    def calibration(self):
        if self.config.calibration is None:
            raise SphinxError("sphinx: the kb has no calibration (python benchmarks/speech_calibration.py --write-kb)")
        return self.config.calibration

    @classmethod
    def factory(cls, config: SphinxConfig, seed: int, keep: int | None = None):
        """``rng -> SphinxListener`` with the decoder and synthesiser built now (so a missing
        pocketsphinx or espeak-ng is reported when the process starts); ``keep``: report the
        ``keep`` most likely labels only (renormalised; ``--n-best``)."""
        decoder, synth = SphinxDecoder(config.vocabulary, n_best=config.n_best), Espeak()
        return lambda rng: cls(config, seed, rng, decoder, synth, keep)

    def voice(self, episode: int) -> Voice:
        """The voice of the person of ``episode``: drawn from the run's ``voices`` stream for that person."""
        if episode not in self._voices:
            self._voices[episode] = self.config.voices.draw(rng_for(self.seed, "voices", episode))
        return self._voices[episode]

    def audio(self, label: str, voice: Voice, snr_db: float) -> np.ndarray:
        """What the microphone hears when ``voice`` says one phrase of ``label`` at ``snr_db``
        (``silence``: noise as long as a phrase of that voice)."""
        vocab = self.config.vocabulary
        if label == SILENCE:
            spoken = [x for x in vocab.labels if x != SILENCE]
            other = spoken[int(self.rng.integers(len(spoken)))]
            phrases = vocab.phrases[other]
            words = trim(self.synth.say(voice, phrases[int(self.rng.integers(len(phrases)))]))
            lead = self.config.acoustics.lead_s
            return noise_only(len(words) / RATE_HZ + 2 * lead, self.rng, self.config.acoustics)
        phrases = vocab.phrases[label]
        clean = self.synth.say(voice, phrases[int(self.rng.integers(len(phrases)))])
        return mix(clean, snr_db, self.rng, self.config.acoustics)

    def decode(self, audio: np.ndarray) -> Decoded:
        return self.decoder.decode(audio)

    def hear(self, label: str, distance_m: float, noise: float, episode: int) -> dict[str, float]:
        """The reported distribution (label -> probability, most likely first) for ``label`` said
        by the person of ``episode`` at ``distance_m`` in ambient ``noise``."""
        vocab = self.config.vocabulary
        if label not in vocab.labels:
            raise SphinxError(f"sphinx: unknown label '{label}'; expected one of {list(vocab.labels)}")
        voice = self.voice(episode)
        acoustics = self.config.acoustics
        decoded = self.decoder.decode(self.audio(label, voice, acoustics.snr_db(distance_m, noise, voice.gain_db)))
        expected = acoustics.snr_db(distance_m, noise)  # what the robot can know: not the voice's effort
        return self.nbest(self.calibration.distribution(decoded.scores, decoded.frames, expected, self._silence)[0])

    def heard_nothing(self, distance_m: float, noise: float) -> dict[str, float]:
        """The report of a period without an utterance: the calibrated distribution, at the
        expected SNR of the latest conditions, of a decoder whose only hypothesis is a garbage
        word (the rejection). Nothing is decoded: it is a function of the conditions."""
        labels = self.config.vocabulary.labels
        scores = np.where(np.array(labels) == SILENCE, 0.0, -np.inf)
        expected = self.config.acoustics.snr_db(distance_m, noise)
        return self.nbest(self.calibration.distribution(scores, 1, expected, self._silence)[0])

    def nbest(self, p: np.ndarray) -> dict[str, float]:
        """Labels by decreasing probability (the first ``keep``, renormalised)."""
        labels = self.config.vocabulary.labels
        order = np.argsort(-p, kind="stable")[: self.keep]
        total = float(p[order].sum())
        return {labels[i]: float(p[i]) / total for i in order}
