"""The person's words at the microphone: SNR from the levels, noise models, mixing, WAV bytes."""

import io
import math
import wave

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from sim.speech_audio import (RATE_HZ, Acoustics, AudioError, Voices, babble, cafeteria_noise, mix, noise_only,
                              pink_noise, read_wav, speech_spectrum, to_pcm16, trim)


def test_snr_from_distance_and_noise_by_hand():
    a = Acoustics(speech_db_at_1m=60.0, noise_db_quiet=40.0, noise_db_loud=75.0, min_distance_m=0.3)
    # 60 - 20 log10(2) - (40 + 0.5 * 35) = 60 - 6.0206 - 57.5
    assert math.isclose(a.snr_db(2.0, 0.5), -3.5206, abs_tol=1e-4)
    assert math.isclose(a.snr_db(1.0, 0.0, voice_gain_db=3.0), 23.0)
    assert a.snr_db(0.1, 0.0) == a.snr_db(0.3, 0.0)          # closer than min_distance_m: no louder
    with pytest.raises(AudioError, match="noise level in"):
        a.snr_db(1.0, 1.5)
    with pytest.raises(AudioError, match="noise_db_loud"):
        Acoustics(noise_db_quiet=70.0, noise_db_loud=60.0)


def _band_power(x, lo, hi):
    spec = np.abs(np.fft.rfft(x)) ** 2
    f = np.fft.rfftfreq(len(x), 1 / RATE_HZ)
    return spec[(f >= lo) & (f < hi)].sum()


def test_noise_models_unit_rms_and_shaped_like_speech_and_pink():
    rng = np.random.default_rng(0)
    n = 4 * RATE_HZ
    for x in (babble(n, rng), pink_noise(n, rng), cafeteria_noise(n, rng)):
        assert len(x) == n and math.isclose(float(np.sqrt(np.mean(x * x))), 1.0, rel_tol=1e-9)
    b = babble(n, rng)
    assert _band_power(b, 300, 1000) > 10 * _band_power(b, 5000, 8000)   # -6 dB/octave above 500 Hz
    assert speech_spectrum(np.array([500.0]))[0] > speech_spectrum(np.array([50.0, 4000.0])).max()
    p = pink_noise(n, rng)   # equal power per octave: 250-500 Hz and 2-4 kHz within a factor 1.5
    assert 1 / 1.5 < _band_power(p, 250, 500) / _band_power(p, 2000, 4000) < 1.5
    env = np.abs(b).reshape(-1, RATE_HZ // 50).mean(axis=1)   # babble comes and goes (20 ms frames)
    assert env.std() / env.mean() > 0.15


@settings(max_examples=20, deadline=None)
@given(st.floats(-20, 30), st.integers(0, 2**31))
def test_mix_puts_the_words_at_the_snr(snr, seed):
    a = Acoustics(lead_s=0.2)
    t = np.arange(int(0.5 * RATE_HZ)) / RATE_HZ
    clean = np.concatenate([np.zeros(800), np.cos(2 * np.pi * 440 * t) * 0.3, np.zeros(800)])
    words = trim(clean)                                                 # trimmed before mixing
    assert len(words) > 7900
    out = mix(clean, snr, np.random.default_rng(seed), a)
    noise = cafeteria_noise(len(words) + 2 * 3200, np.random.default_rng(seed), a)
    lead = 3200
    assert len(out) == len(words) + 2 * lead and np.abs(out).max() <= 0.9 + 1e-12
    scale = out[0] / noise[0]                                          # the gain control's factor
    speech = out[lead:lead + len(words)] / scale - noise[lead:lead + len(words)]
    assert math.isclose(10 * math.log10(np.mean(speech ** 2) / np.mean(noise ** 2)), snr, abs_tol=1e-6)


def test_noise_only_trim_pcm_and_errors():
    x = noise_only(0.5, np.random.default_rng(1))
    assert len(x) == RATE_HZ // 2 and math.isclose(float(np.abs(x).max()), 0.9)
    assert np.array_equal(trim(np.array([0.0, 0.001, 0.5, -0.2, 0.0])), np.array([0.5, -0.2]))
    with pytest.raises(AudioError, match="silent"):
        trim(np.zeros(10))
    pcm = to_pcm16(np.array([0.0, 1.0, -1.0, 2.0]))
    assert np.frombuffer(pcm, "<i2").tolist() == [0, 32767, -32767, 32767]


def _wav(samples, rate, channels=1):
    buf = io.BytesIO()
    with wave.open(buf, "wb") as w:
        w.setnchannels(channels)
        w.setsampwidth(2)
        w.setframerate(rate)
        w.writeframes(np.asarray(samples, "<i2").tobytes())
    return buf.getvalue()


def test_read_wav_resamples_to_16k_and_says_what_is_wrong():
    t = np.arange(22050) / 22050
    tone = (np.sin(2 * np.pi * 300 * t) * 16000).astype(int)
    x = read_wav(_wav(tone, 22050))
    assert len(x) == 16000                                   # 1 s at 16 kHz: 320/441 exactly
    f = np.fft.rfftfreq(len(x), 1 / RATE_HZ)[np.argmax(np.abs(np.fft.rfft(x)))]
    assert math.isclose(f, 300.0, abs_tol=1.0)
    assert len(read_wav(_wav(tone[:1600], 16000))) == 1600
    with pytest.raises(AudioError, match="2 channels of 16 bits, expected 1 channel"):
        read_wav(_wav(np.zeros(20), 16000, channels=2))
    with pytest.raises(AudioError, match="espeak: not a WAV file"):
        read_wav(b"hello", "espeak")


def test_voices_drawn_within_their_ranges_and_the_same_for_one_seed():
    v = Voices()
    drawn = [v.draw(np.random.default_rng((3, i))) for i in range(50)]
    assert drawn == [v.draw(np.random.default_rng((3, i))) for i in range(50)]
    assert all(x.name in v.names and x.variant in v.variants and 30 <= x.pitch <= 70
               and 140 <= x.speed_wpm <= 190 and -3 <= x.gain_db <= 3 for x in drawn)
    assert len({x.espeak for x in drawn}) > 20 and drawn[0].espeak.count("+") == 1
    with pytest.raises(AudioError, match="pitch = \\[70, 30\\]"):
        Voices(pitch=(70, 30))
