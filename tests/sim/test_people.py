"""Simulated people: intent statistics match the behaviour parameters within sampling error."""

import numpy as np
import pytest

from sim.people import HumanBehaviour, People, PeopleError


def _z(k, n, p):
    return abs(k / n - p) / np.sqrt(p * (1 - p) / n)


def test_intent_statistics_match_parameters():
    h = HumanBehaviour(arrival_rate_per_s=2.0, leave_rate_per_s=0.5, p_wants_cup=0.7, p_where_a=0.3,
                       change_rate_per_s=0.2)
    p = People(h, np.random.default_rng(11))
    arrivals, wants, at_a, changes, present_s = 0, 0, 0, 0, 0.0
    dt = 0.05
    for _ in range(120000):
        for e in p.step(dt):
            if e.kind == "arrive":
                arrivals += 1
                wants += e.value != "none"
                at_a += e.value == "cup_a"
            elif e.kind == "intent":
                changes += 1
        present_s += dt * p.present
    assert arrivals > 1500
    assert _z(wants, arrivals, 0.7) < 4
    assert _z(at_a, wants, 0.3) < 4
    # changes: Poisson with mean rate * presence (but a step cannot both leave and change)
    expected = 0.2 * present_s * np.exp(-0.5 * dt)
    assert abs(changes - expected) < 4 * np.sqrt(expected)
    # mean time present: 1 / leave rate
    assert abs(present_s / arrivals - 2.0) < 0.15


def _dialogue(h, question, n, seed):
    p = People(h, np.random.default_rng(seed))
    said = []
    for _ in range(n):
        p.present = True
        p.wants, p.where = True, "a"
        p.hear(question)
        words = [e.value for _ in range(40) for e in p.step(0.05) if e.kind == "utterance" and e.value != "silence"]
        said.append(words[0] if words else "")
    return said


def test_answers_are_consistent_with_the_set_probability():
    h = HumanBehaviour(arrival_rate_per_s=0.0, leave_rate_per_s=0.0, change_rate_per_s=0.0,
                       p_answer=1.0, p_leave_per_utterance=0.0, p_say_consistent=0.8)
    said = _dialogue(h, "ask_where", 2000, 3)
    assert _z(said.count("a"), 2000, 0.8) < 4 and said.count("b") + said.count("a") == 2000
    said = _dialogue(h, "verify_b", 1000, 4)
    assert _z(said.count("no"), 1000, 0.8) < 4
    said = _dialogue(h, "ask", 1000, 5)
    assert _z(said.count("want"), 1000, 0.8) < 4


def test_pointing_and_leaving_mid_dialogue():
    h = HumanBehaviour(arrival_rate_per_s=0.0, leave_rate_per_s=0.0, change_rate_per_s=0.0, p_answer=1.0,
                       p_leave_per_utterance=0.2, p_point=0.5, p_point_consistent=1.0)
    p = People(h, np.random.default_rng(9))
    n, left, pointed = 2000, 0, 0
    for _ in range(n):
        p.present, p.wants, p.where, p.gesture = True, True, "b", "idle"
        p._pending = []
        p.hear("ask_where")
        ev = [e for _ in range(30) for e in p.step(0.05)]
        left += any(e.kind == "leave" for e in ev)
        pointed += any(e.kind == "gesture" and e.value == "point_b" for e in ev)
        assert not any(e.kind == "gesture" and e.value == "point_a" for e in ev)
    assert _z(left, n, 0.2) < 4
    assert _z(pointed, n - left, 0.5) < 4


def test_served_person_leaves_and_silence_fills_gaps():
    h = HumanBehaviour(arrival_rate_per_s=0.0, leave_rate_per_s=0.0, change_rate_per_s=0.0)
    p = People(h, np.random.default_rng(0))
    p.present, p.wants, p.where = True, True, "a"
    assert not p.deliver("b") and p.deliver("a")
    ev = [e for _ in range(80) for e in p.step(0.05)]
    assert [e.kind for e in ev if e.kind == "leave"] == ["leave"] and p.gesture == "leave"
    assert any(e.kind == "utterance" and e.value == "silence" for e in ev)


def test_errors():
    with pytest.raises(PeopleError, match="unknown robot utterance 'ask_wher'; did you mean 'ask_where'"):
        People(HumanBehaviour(), np.random.default_rng(0)).hear("ask_wher")
    with pytest.raises(PeopleError, match="p_wants_cup = 1.5, expected a probability"):
        HumanBehaviour(p_wants_cup=1.5)
