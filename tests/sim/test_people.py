"""Simulated people: intent statistics match the behaviour parameters within sampling error."""

import numpy as np
import pytest

from sim.people import HumanBehaviour, People, PeopleError


def _z(k, n, p):
    return abs(k / n - p) / np.sqrt(p * (1 - p) / n)


def test_intent_statistics_match_parameters():
    h = HumanBehaviour(arrival_rate_per_s=2.0, leave_rate_per_s=0.5, p_wants_cup=0.7, p_where_a=0.3,
                       change_rate_per_s=0.2)
    p = People(h, 11)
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
    # changes: Poisson with mean rate * presence (the last one before leaving may fall in the leaving tick)
    expected = 0.2 * present_s
    assert abs(changes - expected) < 4 * np.sqrt(expected)
    # mean time present: 1 / leave rate, plus half a tick of rounding up to the tick
    assert abs(present_s / arrivals - 2.0) < 0.15


def _there(p, wants=True, where="a"):
    """Make the person there now want this (a test's shortcut past arrival)."""
    p.present, p.wants, p.where, p._asked = True, wants, where, set()


def _dialogue(h, question, n, seed):
    p = People(h, seed)
    said = []
    for _ in range(n):
        _there(p)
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
    p = People(h, 9)
    n, left, pointed = 2000, 0, 0
    for _ in range(n):
        _there(p, True, "b")
        p.gesture = "idle"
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
    p = People(h, 0)
    _there(p, True, "a")
    assert not p.deliver("b") and p.deliver("a")
    ev = [e for _ in range(80) for e in p.step(0.05)]
    assert [e.kind for e in ev if e.kind == "leave"] == ["leave"] and p.gesture == "leave"
    assert any(e.kind == "utterance" and e.value == "silence" for e in ev)


def test_errors():
    with pytest.raises(PeopleError, match="unknown robot utterance 'ask_wher'; did you mean 'ask_where'"):
        People(HumanBehaviour(), 0).hear("ask_wher")
    with pytest.raises(PeopleError, match="p_wants_cup = 1.5, expected a probability"):
        HumanBehaviour(p_wants_cup=1.5)


def test_patience_a_repeated_question_makes_people_leave():
    h = HumanBehaviour(arrival_rate_per_s=0.0, leave_rate_per_s=0.0, change_rate_per_s=0.0, p_answer=1.0,
                       p_leave_per_utterance=0.0, p_leave_per_repeat=0.25)
    p = People(h, 5)
    n, left_first, left_repeat = 2000, 0, 0
    for _ in range(n):
        _there(p)
        p._pending = []
        p.hear("ask_where")                          # the first time: nobody leaves for it
        ev = [e for _ in range(30) for e in p.step(0.05)]
        left_first += any(e.kind == "leave" for e in ev)
        _there(p)
        p._asked = {"ask_where"}
        p._pending = []
        p.hear("ask_where")                          # asked again
        ev = [e for _ in range(30) for e in p.step(0.05)]
        left_repeat += any(e.kind == "leave" and e.value == "impatient" for e in ev)
    assert left_first == 0
    assert _z(left_repeat, n, 0.25) < 4


def _timeline(seed, robot):
    """(t, kind, value) of one person process over 30 simulated minutes, with ``robot(p, tick)``
    acting on it each tick."""
    h = HumanBehaviour(p_leave_per_utterance=0.0)
    p, out = People(h, seed), []
    for tick in range(36000):
        robot(p, tick)
        out += [(round(e.t_s, 2), e.kind, e.value) for e in p.step(0.05) if e.kind in ("arrive", "intent")]
    return out


def test_the_same_seed_gives_the_same_people_whatever_the_robot_does():
    def idle(p, tick):
        pass

    def chatty(p, tick):                             # asks every 5 s: answers, never served
        if tick % 100 == 0:
            p.hear("ask_where")

    quiet, talked = _timeline(3, idle), _timeline(3, chatty)
    assert quiet == talked and len(quiet) > 10       # answers do not shift anyone's plan
    first = [e for e in quiet if e[1] == "arrive"]

    def serve(p, tick):                              # delivers what the person wants at once
        if p.present and p.wants and not any(q.kind == "leave" for q in p._pending):
            p.deliver(p.where)

    served = [e for e in _timeline(3, serve) if e[1] == "arrive"]
    assert served[0] == first[0]                     # the first person comes at the same time
    # the k-th person wants what the k-th person wanted without service (earlier, being served sooner)
    assert [v for _, _, v in served[:5]] == [v for _, _, v in first[:5]]
    assert served[4][0] < first[4][0]
    assert _timeline(4, idle) != quiet
