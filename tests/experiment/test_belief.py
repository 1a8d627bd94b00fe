"""The belief's score against a scripted trace whose answer is worked out by hand."""

from __future__ import annotations

import math

import pytest

from layers import kb
from layers.experiment.belief import score_beliefs
from layers.experiment.trace import Trace
from layers.filter import features
from layers.transport.messages import Belief, Features, TruthCup, TruthGesture, TruthIntent, TruthRobotPose

S = 1_000_000_000
WAIT = (1.5, 2.5)     # the waiting node, inside the 'wait' region


@pytest.fixture(scope="module")
def ff():
    return features.build(kb.load(kb.find("waiter")))


def trace() -> Trace:
    """Four ticks at the waiting spot. 1-2 s: nobody there, the robot's hands empty; 3-4 s: a
    person wanting a cup at table A, the robot holding one. The beliefs' most likely states:
    1 s wait_absent (right), 2 s wait_nocup (says someone is there), 3 s wait_cup_for_a
    (right), 4 s wait_cup_for_b (the other table)."""
    tr = Trace()
    tr.intents += [TruthIntent(stamp_ns=1 * S, human="person", intent="absent", person=0),
                   TruthIntent(stamp_ns=3 * S, human="person", intent="cup_a", person=1)]
    tr.gestures += [TruthGesture(stamp_ns=1 * S, human="person", gesture="leave"),
                    TruthGesture(stamp_ns=3 * S, human="person", gesture="idle")]
    tr.cups += [TruthCup(stamp_ns=1 * S, cup="cup1", x_m=4.0, y_m=4.6, z_m=0.7),
                TruthCup(stamp_ns=3 * S, cup="cup1", x_m=1.5, y_m=2.5, z_m=0.9, held_by="robot")]
    beliefs = {1: {"wait_absent": 0.9, "wait_nocup": 0.1},
               2: {"wait_nocup": 0.8, "wait_absent": 0.2},
               3: {"wait_cup_for_a": 0.6, "wait_cup_for_b": 0.4},
               4: {"wait_cup_for_b": 0.7, "wait_cup_for_a": 0.3}}
    dialogue = {1: {"absent": 0.9, "no_cup": 0.1}, 2: {"no_cup": 0.8, "absent": 0.2},
                3: {"cup_a": 0.6, "cup_b": 0.4}, 4: {"cup_b": 0.7, "cup_a": 0.3}}
    for t, b in beliefs.items():
        tr.poses.append(TruthRobotPose(stamp_ns=t * S, x_m=WAIT[0], y_m=WAIT[1], yaw_rad=0.0))
        tr.beliefs.append(Belief(stamp_ns=t * S, states=tuple(b), probs=tuple(b.values())))
        tr.features.append(Features(stamp_ns=t * S, features={"dialogue": dialogue[t]}))
    return tr


def test_the_scripted_trace_scores_as_worked_out_by_hand(ff):
    s = score_beliefs(trace(), ff)
    assert s.ticks == 4 and s.uncovered == 0
    assert s.consistent == pytest.approx(2 / 4)          # 1 s and 3 s
    assert s.absent_detected == pytest.approx(1 / 2)     # of the two ticks nobody was there
    assert s.other_table == pytest.approx(1 / 2)         # of the two ticks the person wanted A
    assert s.top1 == pytest.approx(2 / 4)
    # -ln P(true state): wait_absent 0.9 and 0.2, wait_cup_for_a 0.6 and 0.3
    assert s.log_loss == pytest.approx(-(math.log(0.9) + math.log(0.2) + math.log(0.6) + math.log(0.3)) / 4)
    assert s.features["dialogue"]["log_loss"] == pytest.approx(
        -(math.log(0.9) + math.log(0.2) + math.log(0.6) + math.log(0.3)) / 4)
    assert s.confusion == {"absent": {"absent": 1, "no_cup": 1, "cup_a": 0, "cup_b": 0},
                           "cup_a": {"absent": 0, "no_cup": 0, "cup_a": 1, "cup_b": 1}}
    assert s.t_s == [1.0, 2.0, 3.0, 4.0] and s.p_true == pytest.approx([0.9, 0.2, 0.6, 0.3])
