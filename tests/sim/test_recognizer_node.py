"""The speech and activity processes on MemoryBus, fed by a scripted truth publisher (no PyBullet)."""


import numpy as np
import pytest

from layers.kb import KbError
from layers.transport.bus import MemoryBus
from layers.transport.messages import Activity, Speech, TruthGesture, TruthRobotPose, TruthUtterance
from layers.runtime import processes
from sim.recognizer import ACTIVITY_LABELS, SPEECH_LABELS, Accuracy, CalibratedRecognizer, speech_recognizer
from sim.recognizer_node import (ActivityNode, SpeechNode, make_activity_node, make_speech_node,
                                 speech_message)

TICK = 50_000_000


def speech_system(seed=0, recognizer=None):
    bus = MemoryBus()
    node = SpeechNode(seed, recognizer)
    node.start(bus.peer("speech"))
    out: list[Speech] = []
    raw: list[bytes] = []
    bus.subscribe("control/speech", Speech, out.append)
    bus.subscribe_raw("control/speech", lambda k, d: raw.append(d))
    return bus.peer("sim"), node, out, raw


def say(sim, k, word, distance_m=1.0, noise=0.1):
    sim.publish("sim/truth/utterance", TruthUtterance(stamp_ns=k * TICK, human="person", utterance=word,
                                                      distance_m=distance_m, noise=noise))


def tick(sim, k):
    """The simulator's tick k as the recognisers see it: the robot pose closes the tick's truth."""
    sim.publish("sim/truth/robot_pose", TruthRobotPose(stamp_ns=k * TICK, x_m=1.0, y_m=1.0, yaw_rad=0.0))


def script(sim, ticks, every=5, words=("want", "a", "yes")):
    """Ticks 1..ticks; an utterance ends on every ``every``-th, cycling through ``words``."""
    truth = {}
    for k in range(1, ticks + 1):
        if k % every == 0:
            truth[k] = words[(k // every) % len(words)]
            say(sim, k, truth[k])
        tick(sim, k)
    return truth


def test_one_speech_list_per_tick_silence_high_between_utterances_true_word_ranked_high():
    sim, node, out, _ = speech_system(seed=4)
    truth = script(sim, 200)
    assert [s.stamp_ns for s in out] == [k * TICK for k in range(1, 201)]      # 20 Hz, one per tick
    for s in out:
        assert np.isclose(sum(s.probs), 1.0) and set(s.utterances) == set(SPEECH_LABELS)
        assert list(s.probs) == sorted(s.probs, reverse=True)
    quiet = [s for s in out if s.stamp_ns // TICK not in truth]
    assert all(s.utterances[0] == "silence" for s in quiet)
    assert not any(s.heard for s in quiet) and all(out[k - 1].heard for k in truth)  # voice activity
    assert np.mean([s.probs[0] for s in quiet]) > 0.8
    ranks = [out[k - 1].utterances.index(w) for k, w in truth.items()]
    # 1 m away in little noise the recogniser is ~90 % right: the true word is first in most lists
    assert sum(r == 0 for r in ranks) >= 0.8 * len(ranks) and max(ranks) <= 3


def test_confidence_follows_the_conditions_the_truth_carries():
    near, far = [], []
    for cond, acc in (((0.8, 0.05), near), ((5.0, 0.9), far)):
        sim, _, out, _ = speech_system(seed=1)
        for k in range(1, 301):
            say(sim, k, "want", *cond)
            tick(sim, k)
        acc += [dict(zip(s.utterances, s.probs))["want"] for s in out]
    assert np.mean(near) > np.mean(far) + 0.3


def test_same_seed_same_bytes_other_seed_other_bytes():
    runs = []
    for seed in (7, 7, 8):
        sim, _, _, raw = speech_system(seed)
        script(sim, 60)
        runs.append(raw)
    assert runs[0] == runs[1] and len(runs[0]) == 60
    assert runs[0] != runs[2]


def test_an_utterance_that_arrives_after_its_tick_is_reported_at_the_next_tick():
    rec = speech_recognizer()
    exact = CalibratedRecognizer(rec.labels, rec.confusion, Accuracy(0.0, (0.0, 0.0), 0.0, 1.0, 1.0))
    sim, _, out, _ = speech_system(recognizer=exact)          # always right, certain
    tick(sim, 1)
    say(sim, 1, "yes", 0.5, 0.0)          # late (the simulator publishes it before the pose)
    tick(sim, 1)                          # the same tick again: ignored
    tick(sim, 2)
    assert [s.stamp_ns for s in out] == [TICK, 2 * TICK]
    assert out[0].utterances == ("silence",) and out[1].utterances == ("yes", "silence")
    assert out[1].probs == (1.0, 0.0)


def test_an_unknown_word_is_counted_and_skipped():
    sim, node, out, _ = speech_system()
    say(sim, 1, "coffee")
    tick(sim, 1)
    assert len(out) == 1 and out[0].utterances[0] == "silence"
    assert node.bus.diagnostics.rejected == {"sim/truth/utterance: unknown label": 1}


def test_silence_is_kept_when_the_list_is_cut():
    s = speech_message(5, {"want": 0.7, "no": 0.3})
    assert s.utterances == ("want", "no", "silence") and s.probs == (0.7, 0.3, 0.0)


def test_activity_every_tick_a_distribution_for_what_the_camera_saw_else_the_prior():
    bus = MemoryBus()
    node = ActivityNode(seed=2)
    node.start(bus.peer("activity"))
    out: list[Activity] = []
    bus.subscribe("control/activity", Activity, out.append)
    sim = bus.peer("sim")
    truth = []
    for k in range(1, 201):
        g = ACTIVITY_LABELS[k % len(ACTIVITY_LABELS)]
        seen = k % 2 == 0
        sim.publish("sim/truth/gesture", TruthGesture(stamp_ns=k * TICK, human="person", gesture=g,
                                                      distance_m=1.5, occlusion=0.05, seen=seen))
        tick(sim, k)
        if seen:
            truth.append((k * TICK, g))
    assert [a.stamp_ns for a in out] == [k * TICK for k in range(1, 201)]      # 20 Hz, one per tick
    assert all(np.isclose(sum(a.probs), 1.0) for a in out)
    looked = [a for a in out if a.seen]
    assert [a.stamp_ns for a in looked] == [t for t, _ in truth]
    right = sum(a.activities[0] == g for a, (_, g) in zip(looked, truth))
    assert right >= 0.8 * len(truth)       # at the camera's best range, hardly occluded
    blind = [a for a in out if not a.seen]  # no look, no evidence: the recogniser's (uniform) prior
    assert len(blind) == 100 and all(np.allclose(a.probs, 1 / len(ACTIVITY_LABELS)) for a in blind)
    node.close()
    sim.publish("sim/truth/gesture", TruthGesture(stamp_ns=0, human="person", gesture="wave", seen=True))
    tick(sim, 201)
    assert len(out) == 200                  # closed: subscriptions gone


def test_factories_read_the_flags_and_check_the_kb_vocabulary(tmp_path):
    parser = processes.parser("speech")
    args = parser.parse_args(["--seed", "3", "--n-best", "3"])
    sp, ac = make_speech_node(args), make_activity_node(args)
    assert sp.recognizer.n_best == 3 and ac.recognizer.n_best == 3
    assert sp.rng.random() == SpeechNode(3).rng.random() != ac.rng.random()
    kb = tmp_path / "kb"
    kb.mkdir()
    with pytest.raises(KbError, match="no such|not a directory"):
        make_speech_node(parser.parse_args(["--scenario", str(kb / "nowhere")]))


from hypothesis import given, settings, strategies as st  # noqa: E402


@settings(max_examples=40, deadline=None)
@given(st.lists(st.tuples(st.integers(1, 30), st.sampled_from(SPEECH_LABELS + ("coffee",)),
                          st.floats(0.0, 8.0), st.floats(0.0, 1.0)), max_size=15),
       st.lists(st.integers(0, 30), min_size=1, max_size=40), st.integers(0, 2 ** 16))
def test_one_distribution_per_new_tick_whatever_the_truth(utterances, clocks, seed):
    sim, node, out, _ = speech_system(seed)
    for k, word, d, noise in utterances:
        say(sim, k, word, d, noise)
    for k in clocks:
        tick(sim, k)
    new = [k for i, k in enumerate(clocks) if all(k > c for c in clocks[:i])]
    assert [s.stamp_ns for s in out] == sorted(s.stamp_ns for s in out)        # time never goes back
    assert sorted({s.stamp_ns for s in out}) == [k * TICK for k in new]
    for s in out:
        assert "silence" in s.utterances and np.isclose(sum(s.probs), 1.0) and min(s.probs) >= 0


def test_a_person_keeping_silent_is_not_an_utterance():
    sim, node, out, _ = speech_system(seed=4)
    say(sim, 1, "silence")
    tick(sim, 1)
    assert len(out) == 1 and not out[0].heard and out[0].utterances[0] == "silence"


def test_only_speech_takes_the_speech_backend_and_an_unknown_one_is_named():
    from layers.runtime import processes
    from sim.recognizer import RecognizerError
    from sim.recognizer_node import speech_node

    assert processes.parser("speech").parse_args(["--speech-backend", "sphinx"]).speech_backend == "sphinx"
    assert processes.parser("speech").parse_args([]).speech_backend is None      # the calibrated model
    assert "--speech-backend" not in processes.parser("activity")._option_string_actions
    with pytest.raises(RecognizerError, match="unknown backend 'sphnx'; did you mean 'sphinx'"):
        speech_node(0, "sphnx")