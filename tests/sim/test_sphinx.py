"""The PocketSphinx backend's pure parts: vocabulary, grammar, label scores, calibration, kb table."""

import math
import shutil
from dataclasses import replace

import numpy as np
import pytest

from layers.kb import KbError, find, load
from sim.recognizer import SPEECH_LABELS
from sim.speech_calibration import (NAT, Calibration, CalibrationError, CalibrationTable, fit_calibration,
                                    raw_distribution)
from sim.sphinx import GARBAGE, SphinxError, Vocabulary, config_for, grammar, label_scores, normalise

PHRASES = {"want": ("want", "i want one"), "no": ("no",), "a": ("a", "table a"), "b": ("b", "table b"),
           "yes": ("yes",)}


def vocab():
    return Vocabulary(SPEECH_LABELS, PHRASES)


def test_vocabulary_maps_phrases_and_garbage_to_labels_and_refuses_what_is_wrong():
    v = vocab()
    assert v.label_of("table a") == "a" and v.label_of("want(2)") == "want" and v.label_of("I  want one") == "want"
    assert v.label_of("garbage_babble") == v.label_of("") == "silence"
    assert v.label_of("i") is None and v.label_of("table") is None      # a path that ends inside a phrase
    assert v.words == ("want", "i", "one", "no", "a", "table", "b", "yes")
    with pytest.raises(SphinxError, match="'yess', which is not a spoken label; did you mean 'yes'"):
        Vocabulary(SPEECH_LABELS, {**PHRASES, "yess": ("yes",)})
    with pytest.raises(SphinxError, match="label 'b' has no phrase"):
        Vocabulary(SPEECH_LABELS, {k: p for k, p in PHRASES.items() if k != "b"})
    with pytest.raises(SphinxError, match="phrase 'no' belongs to both 'no' and 'yes'"):
        Vocabulary(SPEECH_LABELS, {**PHRASES, "yes": ("no",)})
    with pytest.raises(SphinxError, match="lack 'silence'"):
        Vocabulary(SPEECH_LABELS[1:], PHRASES)
    assert normalise("Table  A(2)") == "table a"


def test_grammar_has_every_phrase_and_the_garbage_words():
    g = grammar(vocab())
    assert g.startswith("#JSGF V1.0;\ngrammar reply;\n")
    body = g.split("=", 1)[1].strip().rstrip(";")
    assert [a.strip() for a in body.split("|")] == ["want", "i want one", "no", "a", "table a", "b", "table b",
                                                   "yes", *GARBAGE]


def test_label_scores_take_each_labels_best_hypothesis():
    s = label_scores([("table a", -3000.0), ("a", -2500.0), ("i", -100.0), ("garbage_sil", -4000.0),
                      ("yes", float("-inf"))], vocab())
    expected = dict(zip(SPEECH_LABELS, s))
    assert expected["a"] == -2500.0 and expected["silence"] == -4000.0
    assert all(expected[x] == -np.inf for x in ("want", "no", "b", "yes"))


def sig(x):
    return 1 / (1 + math.exp(-x))


def cal(**kw):
    base = dict(slope_silence=-0.1, curve_silence=0.05, slope_word=0.2, curve_word=0.01, c_silence=1.0, c_word=0.5,
                c_alone=3.0, temperature=2.0, gap=3.0, bias=(0.0, 1.0, 0.0, 0.0, 0.0, 0.0), floor=0.06)
    return Calibration(**{**base, **kw})


def test_calibration_by_hand():
    c = cal()
    # scores of silence, want and a (the others beyond the list), 100 frames: want is on top, silence
    # 2 per frame behind it, a 4; the others at the gap, 3
    s = np.array([-1200.0, -1000.0, -np.inf, -1400.0, -np.inf, -np.inf])
    top = sig(0.5 + 0.2 * 2 + 0.01 * 2 ** 2)                   # a word on top, runner-up margin 2
    z = np.array([-1.0 + 0.0, -1.5, -2.0, -1.5, -1.5])         # -m / T + b for silence, no, a, b, yes
    rest = np.exp(z) / np.exp(z).sum() * (1 - top)
    p = np.array([rest[0], top, *rest[1:]]) * 0.94 + 0.01
    assert np.allclose(c.distribution(s, 100)[0], p)
    # silence on top by 1 per frame: the silence slope and intercept; a word alone: c_alone
    p = c.distribution(np.array([[-900.0, -1000.0, *[-np.inf] * 4], [-np.inf, -1000.0, *[-np.inf] * 4]]), 100)
    assert np.isclose(p[0, 0], sig(1.0 - 0.1 * 1 + 0.05 * 1) * 0.94 + 0.01)
    assert np.isclose(p[1, 1], sig(3.0) * 0.94 + 0.01)
    assert np.allclose(p.sum(axis=1), 1.0)
    # the raw normalisation: exp(NAT (s - s*)), nothing beyond the list
    raw = raw_distribution(s)[0]
    assert raw[2] == 0.0 and math.isclose(raw[0] / raw[1], math.exp(-200 * NAT))
    assert np.allclose(raw_distribution(np.full((1, 6), -np.inf)), 1 / 6)
    with pytest.raises(CalibrationError, match="2 biases for 6 labels"):
        cal(bias=(0.0, 1.0)).check(SPEECH_LABELS)


def test_top_label_calibration_by_hand():
    # silence on the decoder's top by 1 per frame but not believed (c_silence low): the label
    # reported on top is a word, whose probability the garbage word's d, e then rescale
    c = cal(c_silence=-3.0, top_c_silence=0.5, top_slope_silence=2.0, top_c_word=-9.0, top_slope_word=0.1)
    s = np.array([[-900.0, -1000.0, *[-np.inf] * 4]])
    plain = replace(c, top_c_silence=0.0, top_slope_silence=1.0).distribution(s, 100)[0]
    r = int(plain.argmax())
    assert r == 1                                                      # want, not silence
    new = sig(0.5 + 2.0 * math.log(plain[1] / (1 - plain[1])))
    expect = plain * (1 - new) / (1 - plain[1])
    expect[1] = new
    p = c.distribution(s, 100)[0]
    assert np.allclose(p, expect) and math.isclose(p.sum(), 1.0)
    # d = 0, e = 1 (the defaults) leave the distribution as it is
    assert np.allclose(plain, replace(c, top_c_silence=0.0, top_slope_silence=1.0, top_c_word=0.0,
                                      top_slope_word=1.0).distribution(s, 100)[0])


def test_table_interpolates_between_snrs_and_holds_outside():
    lo = cal(temperature=1.0, gap=1.0, floor=0.1, c_word=0.0, bias=(0.0,) * 6)
    hi = cal(temperature=100.0, gap=100.0, floor=0.001, c_word=2.0, bias=(0.0, 2.0, 0.0, 0.0, 0.0, 0.0))
    t = CalibrationTable((0.0, 10.0), (lo, hi))
    mid = t.at(5.0)
    assert math.isclose(mid.temperature, 10.0) and math.isclose(mid.gap, 10.0)
    assert mid.bias[1] == 1.0 and mid.c_word == 1.0 and mid.c_silence == 1.0
    assert math.isclose(mid.floor, 1 / (1 + math.sqrt(9 * 999)))          # halfway in logit
    assert t.at(-7.0) is lo and t.at(30.0) is hi
    with pytest.raises(CalibrationError, match="increasing"):
        CalibrationTable((5.0, 0.0), (lo, hi)).check(SPEECH_LABELS)


def test_fit_recovers_the_calibration_that_drew_the_labels():
    rng = np.random.default_rng(5)
    n, K, frames = 3000, 6, 100
    truth = cal(slope_silence=-0.2, curve_silence=0.0, slope_word=0.3, curve_word=0.0, c_silence=0.5, c_word=-0.5,
                c_alone=2.0, temperature=5.0, gap=20.0, bias=(0.0,) * K, floor=0.0)
    scores = rng.normal(0.0, 500.0, size=(n, K))
    scores[rng.random((n, K)) < 0.6] = -np.inf                        # often alone in the list
    scores[np.arange(n), rng.integers(K, size=n)] = 0.0                # at least one label in the list
    p = truth.distribution(scores, frames)
    labels = (p.cumsum(axis=1) < rng.random((n, 1))).sum(axis=1)
    fitted = fit_calibration(scores, np.full(n, frames), labels)
    assert abs(fitted.slope_word - 0.3) < 0.08 and abs(fitted.slope_silence + 0.2) < 0.08
    assert abs(fitted.curve_word) < 0.01 and abs(fitted.curve_silence) < 0.01
    assert abs(fitted.c_word + 0.5) < 0.3 and abs(fitted.c_alone - 2.0) < 0.3
    assert 3.5 < fitted.temperature < 7.0 and max(abs(b) for b in fitted.bias) < 0.3 and fitted.floor < 0.02
    # with the top-label step (which the truth did without), the distribution is the truth's
    assert np.abs(fitted.distribution(scores, frames) - p).sum(axis=1).mean() < 0.08


def test_fit_calibrates_the_label_reported_on_top():
    # drawn from a distribution whose reported top is rescaled: the first stage alone leaves the
    # top label's confidence 0.01 below how often it is right; with the second, within 0.005
    rng = np.random.default_rng(8)
    n, K, frames = 4000, 6, 100
    truth = cal(slope_silence=0.1, curve_silence=0.0, slope_word=0.3, curve_word=0.0, c_silence=-1.0, c_word=0.0,
                c_alone=2.0, temperature=5.0, gap=20.0, bias=(0.0,) * K, floor=0.0,
                top_c_silence=0.8, top_slope_silence=1.5, top_c_word=0.4, top_slope_word=1.2)
    scores = rng.normal(0.0, 500.0, size=(n, K))
    scores[rng.random((n, K)) < 0.5] = -np.inf
    scores[np.arange(n), rng.integers(K, size=n)] = 0.0
    labels = (truth.distribution(scores, frames).cumsum(axis=1) < rng.random((n, 1))).sum(axis=1)
    fitted = fit_calibration(scores, np.full(n, frames), labels)
    first = replace(fitted, top_c_silence=0.0, top_slope_silence=1.0, top_c_word=0.0, top_slope_word=1.0)

    def gap(c):
        p = c.distribution(scores, frames)
        return abs(p.max(axis=1).mean() - np.mean(p.argmax(axis=1) == labels))

    assert gap(fitted) < 0.005 and gap(first) > 0.01


def test_waiter_kb_table_reads_and_every_error_names_the_file_and_key(tmp_path):
    c = config_for(load(find("waiter")))
    assert c.vocabulary.labels == SPEECH_LABELS and c.vocabulary.phrases["a"] == ("a", "table a")
    assert c.calibration.entries and c.calibration.snr_db == tuple(sorted(c.calibration.snr_db))
    assert "maximum likelihood" in c.calibration.fitted
    root = tmp_path / "waiter"
    shutil.copytree(find("waiter"), root)
    f = root / "speech_sphinx.toml"
    text = f.read_text()
    for old, new, match in (
        ("talkers = 6", "talkers = 0", r"speech_sphinx.toml:\d+: \[speech_sphinx.acoustics\] acoustics: .*talkers >= 1"),
        ("pitch = [30, 70]", "pich = [30, 70]", r"speech_sphinx.toml:\d+: \[speech_sphinx.voices.pich\] unknown key "
                                                r"'pich'; did you mean 'pitch'"),
        ('yes = ["yes", "that is right"]', 'yess = ["yes"]', r"\[speech_sphinx.phrases\] phrases for 'yess'"),
        ("n_best = 100", "n_best = 0", r"\[speech_sphinx.n_best\] 0 is not an integer >= 1"),
        ("bias = { silence", "bias = { silense", r"\[speech_sphinx.calibration.snr.0.bias\] .*'silense' is not a "
                                                  r"speech label; did you mean 'silence'"),
    ):
        assert old in text, old
        f.write_text(text.replace(old, new, 1))
        with pytest.raises(KbError, match=match):
            config_for(load(root))
    f.unlink()
    with pytest.raises(KbError, match=r"no \[speech_sphinx\] table"):
        config_for(load(root))
