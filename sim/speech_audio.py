"""The person's words as sound at the robot's microphone: voices, cafeteria noise, SNR, mixing.

Pure numpy (arrays in, arrays out; randomness from an ``rng``); the synthesiser that turns text
into a clean waveform is called by the node (:mod:`sim.sphinx_node`), which passes the samples
in. Audio is mono float in [-1, 1] at :data:`RATE_HZ` (what the acoustic model was trained on).

**Levels** (:class:`Acoustics`). The speech level at the microphone falls with the inverse
square law from its level at 1 m, and the cafeteria's noise level follows the simulator's
ambient ``noise`` in [0, 1] (:mod:`sim.ambient`) linearly in decibels::

    L_s(d)    = L_1m + g_voice - 20 log10(max(d, d_min) / 1 m)       (dB SPL)
    L_n(n)    = L_quiet + n (L_loud - L_quiet)                       (dB SPL)
    SNR(d, n) = L_s(d) - L_n(n)                                      (dB)

with ``g_voice`` the speaker's own vocal effort (:class:`Voice`, a few dB around 0).

**Noise** (:func:`cafeteria_noise`): babble plus a pink floor. Babble is the sum of
``talkers`` independent voices, each Gaussian noise shaped to the long-term average speech
spectrum (:func:`speech_spectrum`: a 100 Hz high-pass and a first-order roll-off above
500 Hz, i.e. about -6 dB per octave, as the LTASS does above its peak) and switched on and off
by a syllabic envelope (a 4 Hz low-passed Gaussian process, half-wave rectified, so each
talker pauses about half the time). The pink floor (power ∝ 1/f: ventilation, clatter) is
``pink_db`` below the babble. The sum is scaled to unit RMS.

**Mixing** (:func:`mix`): the clean waveform (its leading and trailing silence trimmed by
:func:`trim`) is placed after ``lead_s`` of noise and followed by ``lead_s`` more, scaled so
that ``10 log10(P_speech / P_noise) = SNR``, with ``P`` the mean power of the trimmed words
and of the noise.
"""

from __future__ import annotations

import io
import math
import wave
from dataclasses import dataclass

import numpy as np
from scipy.signal import resample_poly

RATE_HZ = 16_000
"""Sample rate of the audio the recogniser decodes (PocketSphinx's en-us model: 16 kHz)."""


class AudioError(ValueError):
    """Audio or an acoustic parameter is malformed; the message says which and what was expected."""


@dataclass(frozen=True)
class Acoustics:
    """Speech and noise levels (dB SPL) that set the SNR (module docstring)."""

    speech_db_at_1m: float = 60.0
    noise_db_quiet: float = 40.0
    noise_db_loud: float = 75.0
    min_distance_m: float = 0.3
    talkers: int = 6
    pink_db: float = 10.0
    lead_s: float = 0.3

    def __post_init__(self) -> None:
        for name in ("speech_db_at_1m", "noise_db_quiet", "noise_db_loud", "pink_db", "lead_s", "min_distance_m"):
            value = getattr(self, name)
            if not math.isfinite(value):
                raise AudioError(f"acoustics: {name} = {value!r}, expected a finite number")
        if self.noise_db_loud < self.noise_db_quiet:
            raise AudioError(f"acoustics: noise_db_loud ({self.noise_db_loud:g}) is below noise_db_quiet "
                             f"({self.noise_db_quiet:g})")
        if self.min_distance_m <= 0 or self.lead_s < 0 or self.talkers < 1:
            raise AudioError("acoustics: min_distance_m must be > 0, lead_s >= 0 and talkers >= 1")

    def snr_db(self, distance_m: float, noise: float, voice_gain_db: float = 0.0) -> float:
        """``SNR(d, n) = L_1m + g_voice - 20 log10(max(d, d_min)) - L_n(n)`` (module docstring)."""
        if not (math.isfinite(distance_m) and distance_m >= 0 and 0.0 <= noise <= 1.0):
            raise AudioError(f"acoustics: distance {distance_m!r} m and noise {noise!r}: expected a distance "
                             ">= 0 and a noise level in [0, 1]")
        speech = self.speech_db_at_1m + voice_gain_db - 20.0 * math.log10(max(distance_m, self.min_distance_m))
        return speech - (self.noise_db_quiet + noise * (self.noise_db_loud - self.noise_db_quiet))


@dataclass(frozen=True)
class Voice:
    """One speaker for the synthesiser: espeak-ng voice and variant, pitch (0-99), speed
    (words per minute), and vocal effort ``gain_db`` relative to :attr:`Acoustics.speech_db_at_1m`."""

    name: str
    variant: str
    pitch: int
    speed_wpm: int
    gain_db: float

    @property
    def espeak(self) -> str:
        """The ``-v`` argument of espeak-ng: ``name+variant``."""
        return f"{self.name}+{self.variant}" if self.variant else self.name


@dataclass(frozen=True)
class Voices:
    """The voices people speak with: espeak-ng voices and variants, and ranges of pitch, speed
    (words per minute) and vocal effort (dB), each drawn uniformly (:meth:`draw`)."""

    names: tuple[str, ...] = ("en-us", "en-gb", "en-gb-scotland", "en-gb-x-rp", "en-029", "en-us-nyc")
    variants: tuple[str, ...] = ("m1", "m2", "m3", "m4", "m5", "m6", "m7", "f1", "f2", "f3", "f4", "f5")
    pitch: tuple[int, int] = (30, 70)
    speed_wpm: tuple[int, int] = (140, 190)
    gain_db: tuple[float, float] = (-3.0, 3.0)

    def __post_init__(self) -> None:
        if not self.names or not self.variants:
            raise AudioError("voices: names and variants must not be empty")
        for name in ("pitch", "speed_wpm", "gain_db"):
            lo, hi = getattr(self, name)
            if not (math.isfinite(lo) and math.isfinite(hi) and lo <= hi):
                raise AudioError(f"voices: {name} = [{lo}, {hi}], expected two finite numbers, low first")

    def draw(self, rng: np.random.Generator) -> Voice:
        """One voice, every attribute uniform over its choices or range."""
        return Voice(name=self.names[int(rng.integers(len(self.names)))],
                     variant=self.variants[int(rng.integers(len(self.variants)))],
                     pitch=int(rng.integers(self.pitch[0], self.pitch[1] + 1)),
                     speed_wpm=int(rng.integers(self.speed_wpm[0], self.speed_wpm[1] + 1)),
                     gain_db=float(rng.uniform(*self.gain_db)))


def speech_spectrum(freqs_hz: np.ndarray) -> np.ndarray:
    """Magnitude ``|H(f)|`` of the long-term speech spectrum: ``(f/100)^2 / (1 + (f/100)^2)``
    (a second-order 100 Hz high-pass) times ``1 / sqrt(1 + (f/500)^2)`` (-6 dB/octave above 500 Hz)."""
    f = np.asarray(freqs_hz, dtype=float)
    hp = (f / 100.0) ** 2 / (1.0 + (f / 100.0) ** 2)
    return hp / np.sqrt(1.0 + (f / 500.0) ** 2)


def _shaped(n: int, rng: np.random.Generator, magnitude) -> np.ndarray:
    """Gaussian noise of ``n`` samples whose spectrum is ``magnitude(f)`` (by FFT)."""
    spec = np.fft.rfft(rng.standard_normal(n))
    spec *= magnitude(np.fft.rfftfreq(n, 1.0 / RATE_HZ))
    return np.fft.irfft(spec, n)


def pink_noise(n: int, rng: np.random.Generator) -> np.ndarray:
    """``n`` samples of pink noise (power ∝ 1/f above 20 Hz), unit RMS."""
    x = _shaped(n, rng, lambda f: 1.0 / np.sqrt(np.maximum(f, 20.0)))
    return x / max(float(np.sqrt(np.mean(x * x))), 1e-12)


def babble(n: int, rng: np.random.Generator, talkers: int = 6) -> np.ndarray:
    """``n`` samples of babble from ``talkers`` speech-shaped, syllabically gated voices, unit RMS."""
    out = np.zeros(n)
    for _ in range(talkers):
        voice = _shaped(n, rng, speech_spectrum)
        env = _shaped(n, rng, lambda f: (f < 4.0).astype(float))      # a 4 Hz syllabic rhythm
        env = np.maximum(env / max(float(env.std()), 1e-12), 0.0)
        out += voice / max(float(voice.std()), 1e-12) * env
    return out / max(float(np.sqrt(np.mean(out * out))), 1e-12)


def cafeteria_noise(n: int, rng: np.random.Generator, acoustics: Acoustics = Acoustics()) -> np.ndarray:
    """Babble plus a pink floor ``pink_db`` below it, unit RMS (module docstring)."""
    x = babble(n, rng, acoustics.talkers) + 10.0 ** (-acoustics.pink_db / 20.0) * pink_noise(n, rng)
    return x / max(float(np.sqrt(np.mean(x * x))), 1e-12)


def trim(x: np.ndarray, threshold_db: float = -40.0) -> np.ndarray:
    """``x`` without its leading and trailing samples below ``threshold_db`` of its peak."""
    x = np.asarray(x, dtype=float)
    peak = float(np.abs(x).max()) if len(x) else 0.0
    if peak <= 0.0:
        raise AudioError("audio: the waveform is silent (no sample above zero)")
    loud = np.flatnonzero(np.abs(x) >= peak * 10.0 ** (threshold_db / 20.0))
    return x[loud[0]: loud[-1] + 1]


def mix(clean: np.ndarray, snr_db: float, rng: np.random.Generator,
        acoustics: Acoustics = Acoustics()) -> np.ndarray:
    """Noise, the trimmed words at ``snr_db`` over it, noise: ``lead_s`` + words + ``lead_s``.

    The words are scaled to the SNR against unit-RMS noise, then the whole is scaled so that
    its peak is at most 0.9 (the microphone's gain control: the ratio is unchanged)."""
    if not math.isfinite(snr_db):
        raise AudioError(f"audio: SNR {snr_db!r} dB is not finite")
    words = trim(clean)
    lead = int(round(acoustics.lead_s * RATE_HZ))
    noise = cafeteria_noise(len(words) + 2 * lead, rng, acoustics)
    gain = 10.0 ** (snr_db / 20.0) / math.sqrt(float(np.mean(words * words)))
    out = noise.copy()
    out[lead: lead + len(words)] += gain * words
    return out * min(1.0, 0.9 / float(np.abs(out).max()))


def noise_only(duration_s: float, rng: np.random.Generator, acoustics: Acoustics = Acoustics()) -> np.ndarray:
    """``duration_s`` of cafeteria noise at peak 0.9: what the microphone hears when nobody speaks."""
    x = cafeteria_noise(max(1, int(round(duration_s * RATE_HZ))), rng, acoustics)
    return x * (0.9 / float(np.abs(x).max()))


def to_pcm16(x: np.ndarray) -> bytes:
    """Float samples in [-1, 1] as 16-bit little-endian PCM (what the decoder reads)."""
    return (np.clip(np.asarray(x, dtype=float), -1.0, 1.0) * 32767.0).astype("<i2").tobytes()


def read_wav(data: bytes, what: str = "audio") -> np.ndarray:
    """A 16-bit mono WAV file's bytes -> float samples at :data:`RATE_HZ` (resampled exactly by a
    polyphase filter, ``RATE_HZ / rate`` reduced to a fraction). espeak-ng writes 22 050 Hz, and
    to a pipe a header whose length fields are unknown; the data chunk is read to the end."""
    try:
        with wave.open(io.BytesIO(data)) as w:
            channels, width, rate = w.getnchannels(), w.getsampwidth(), w.getframerate()
            frames = w.readframes(w.getnframes())
    except (wave.Error, EOFError) as e:
        raise AudioError(f"{what}: not a WAV file ({e})") from None
    if channels != 1 or width != 2:
        raise AudioError(f"{what}: {channels} channels of {8 * width} bits, expected 1 channel of 16 bits")
    x = np.frombuffer(frames[: len(frames) // 2 * 2], dtype="<i2").astype(float) / 32768.0
    if len(x) == 0:
        raise AudioError(f"{what}: the WAV file has no samples")
    if rate != RATE_HZ:
        g = math.gcd(RATE_HZ, rate)
        x = resample_poly(x, RATE_HZ // g, rate // g)
    return x
