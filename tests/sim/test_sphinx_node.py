"""The PocketSphinx backend for real: espeak-ng speaks, PocketSphinx decodes, the node reports.

Needs the optional extra (``pip install '.[asr]'``) and espeak-ng (``apt-get install espeak-ng``)."""

import shutil

import numpy as np
import pytest

pytest.importorskip("pocketsphinx", reason="the sphinx backend needs pip install '.[asr]'")
if shutil.which("espeak-ng") is None:
    pytest.skip("the sphinx backend needs espeak-ng (apt-get install espeak-ng)", allow_module_level=True)

from layers.kb import find, load  # noqa: E402
from layers.transport import codec  # noqa: E402
from layers.transport.bus import MemoryBus  # noqa: E402
from layers.transport.messages import Speech, TruthIntent, TruthRobotPose, TruthUtterance  # noqa: E402
from sim.recognizer_node import SpeechNode, speech_message, speech_node  # noqa: E402
from sim.speech_audio import Voice, mix, noise_only  # noqa: E402
from sim.sphinx import config_for  # noqa: E402
from sim.sphinx_node import Espeak, SphinxListener  # noqa: E402

TICK = 50_000_000
CONFIG = config_for(load(find("waiter")))
LISTEN = SphinxListener.factory(CONFIG, seed=0)
SPOKEN = [x for x in CONFIG.vocabulary.labels if x != "silence"]
VOICES = (Voice("en-us", "m3", 50, 160, 0.0), Voice("en-gb", "f2", 60, 150, 0.0))


@pytest.fixture(scope="module")
def listener():
    return LISTEN(np.random.default_rng(1))


@pytest.mark.parametrize("voice", VOICES, ids=lambda v: v.espeak)
def test_words_said_clearly_are_decoded_to_their_label(listener, voice):
    for label in SPOKEN:
        for phrase in CONFIG.vocabulary.phrases[label]:
            clean = listener.synth.say(voice, phrase)
            d = listener.decode(mix(clean, 30.0, np.random.default_rng(2), CONFIG.acoustics))
            p = CONFIG.calibration.distribution(d.scores, d.frames, 30.0, 0)[0]
            heard = CONFIG.vocabulary.labels[int(np.argmax(p))]
            assert heard == label, (phrase, d.best, dict(zip(CONFIG.vocabulary.labels, p.round(3))))
            # confident, and more than five times the runner-up: at +20 dB (the table's top entry)
            # a word on the decoder's top is right 0.80-0.90 of the time when it leads the
            # runner-up by 3-5 per frame, as "table a" led "table b" here (2400 utterances, 2026-12)
            second = np.sort(p)[-2]
            assert p.max() > 0.7 and p.max() > 5 * second, dict(zip(CONFIG.vocabulary.labels, p.round(3)))


def test_noise_alone_or_nothing_at_all_is_a_rejection_never_an_error(listener):
    labels = CONFIG.vocabulary.labels
    for audio in (noise_only(1.5, np.random.default_rng(3)), np.zeros(16000), np.zeros(40),
                  listener.audio("yes", VOICES[0], -30.0)):
        d = listener.decode(audio)
        assert labels[int(np.argmax(d.scores))] == "silence", d.best
        p = CONFIG.calibration.distribution(d.scores, d.frames, -10.0, 0)[0]
        assert np.isclose(p.sum(), 1.0) and (p > 0).all()
    quiet = listener.heard_nothing(1.3, 0.3)
    assert next(iter(quiet)) == "silence" and np.isclose(sum(quiet.values()), 1.0)


def test_an_utterance_decodes_the_same_whatever_came_before(listener):
    x = listener.audio("no", VOICES[1], 3.0)
    first = listener.decode(x).scores
    listener.decode(listener.audio("a", VOICES[0], 20.0))
    listener.decode(noise_only(2.0, np.random.default_rng(9)))
    assert np.array_equal(listener.decode(x).scores, first)


def test_the_reported_message_validates_and_round_trips(listener):
    heard = listener.hear("a", 1.3, 0.2, episode=1)
    assert set(heard) == set(CONFIG.vocabulary.labels) and list(heard.values()) == sorted(heard.values(), reverse=True)
    msg = speech_message(7 * TICK, heard)
    assert codec.decode(codec.encode(msg), Speech) == msg


def test_the_cache_holds_one_waveform_per_voice_and_phrase_the_latest_used():
    synth = Espeak(cache_size=2)
    a = synth.say(VOICES[0], "table a")
    assert synth.say(VOICES[0], "table a") is a and len(synth._cache) == 1
    assert synth.say(VOICES[1], "table a") is not a and len(synth._cache) == 2
    synth.say(VOICES[0], "table a")                  # used again: the other is the oldest now
    synth.say(VOICES[0], "no")
    assert list(synth._cache) == [(VOICES[0], "table a"), (VOICES[0], "no")]


def run(seed):
    """The speech node with the sphinx backend on MemoryBus: two people, six answers, 120 ticks."""
    bus = MemoryBus()
    node = speech_node(seed, "sphinx", load(find("waiter")))
    node.start(bus.peer("speech"))
    raw: list[bytes] = []
    out: list[Speech] = []
    bus.subscribe_raw("control/speech", lambda k, d: raw.append(d))
    bus.subscribe("control/speech", Speech, out.append)
    sim = bus.peer("sim")
    words = {10: ("want", 1.3, 0.2), 30: ("a", 1.3, 0.3), 50: ("yes", 4.0, 0.3),
             80: ("no", 1.3, 0.1), 100: ("b", 2.5, 0.6), 110: ("silence", 1.3, 0.2)}
    for k in range(1, 121):
        if k in (5, 70):
            sim.publish("sim/truth/intent", TruthIntent(stamp_ns=k * TICK, human="person", intent="cup_a"))
        if k == 60:
            sim.publish("sim/truth/intent", TruthIntent(stamp_ns=k * TICK, human="person", intent="absent"))
        if k in words:
            w, d, n = words[k]
            sim.publish("sim/truth/utterance", TruthUtterance(stamp_ns=k * TICK, human="person", utterance=w,
                                                              distance_m=d, noise=n))
        sim.publish("sim/truth/robot_pose", TruthRobotPose(stamp_ns=k * TICK, x_m=1.0, y_m=1.0, yaw_rad=0.0))
    node.close()
    return node, raw, out


def test_same_seed_same_audio_same_decoding_same_messages():
    node, first, out = run(4)
    assert node.episode == 2 and node.listener.voice(1) != node.listener.voice(2)
    assert [s.stamp_ns for s in out] == [k * TICK for k in range(1, 121)]   # one report per tick
    assert [k for k, s in enumerate(out, 1) if s.heard] == [10, 30, 50, 80, 100]  # silence: nothing to hear
    assert all(not s.heard and s.utterances[0] == "silence" for s in out if not s.heard)
    assert run(4)[1] == first
    assert run(5)[1] != first


def test_n_best_cuts_the_list_and_renormalises():
    short = LISTEN(np.random.default_rng(1))
    short.keep = 2
    heard = short.hear("b", 1.3, 0.2, episode=1)
    assert len(heard) == 2 and np.isclose(sum(heard.values()), 1.0)
    assert speech_message(0, heard).utterances[-1] == "silence"     # kept, at 0, if it was cut


def test_the_calibrated_backend_stays_the_default():
    assert SpeechNode(0).listener is None and speech_node(0).listener is None
