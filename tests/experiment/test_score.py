"""The waiter's score from ground truth, on a scripted run whose answer is worked out by hand."""

import pytest

from layers.experiment.score import COLUMNS, REWARD, ROWS, score
from layers.experiment.trace import Trace
from layers.transport.messages import Clock, Executed, TruthCup, TruthIntent

S = 1_000_000_000


def _intent(t, intent, person, reason=""):
    return "sim/truth/intent", TruthIntent(stamp_ns=int(t * S), human="person", intent=intent, person=person,
                                           reason=reason)


def _cup(t, cup, held, on=""):
    return "sim/truth/cup", TruthCup(stamp_ns=int(t * S), cup=cup, x_m=1.0, y_m=1.0, z_m=0.65,
                                     held_by="robot" if held else "nobody", on=on)


def _done(t0, t1, action, outcome="succeeded"):
    return "sequencer/executed", Executed(stamp_ns=int(t1 * S), action=action, start_ns=int(t0 * S),
                                          end_ns=int(t1 * S), outcome=outcome)


def scripted() -> Trace:
    """Three people in three minutes (the request of each robot act is in the comment)."""
    rows = [
        ("clock", Clock(stamp_ns=0)), _intent(0, "absent", 0), _cup(0, "cup0", False, "counter"),
        _cup(0, "cup1", False, "counter"),
        _intent(10, "cup_a", 1),                                  # person 1 wants a cup at A
        _done(11, 14, "ask_want_cup"),                            # Fetch cup: the first question (free)
        _done(15, 18, "ask_want_cup"),                            # Fetch cup: asked again -> Reassure
        _done(25, 30, "pick"), _cup(30, "cup0", True),            # Fetch cup x Fetch cup (correct)
        _done(40, 44, "ask_where"),                               # Put to A: the first question (free)
        _done(45, 48, "verify_a"),                                # Put to A: Reassure
        _done(49, 50, "ask_where", "aborted"),                    # aborted: not counted
        _done(55, 60, "place"), _cup(60, "cup0", False), _cup(60.5, "cup0", False, "table_a"),  # correct put
        _intent(61.5, "absent", 1, "served"),
        _intent(80, "none", 2),                                   # person 2 wants no cup
        _done(85, 90, "pick"), _cup(90, "cup1", True),            # Other x Fetch cup (incorrect)
        _done(95, 98, "ask_want_cup"),                            # Other: first (free)
        _done(100, 103, "ask_want_cup"),                          # Other: Reassure
        _intent(110, "cup_b", 2),                                 # changes their mind: cup at B
        _done(115, 120, "place"), _cup(120, "cup1", False, "table_a"),   # Put to B x Put to A (incorrect)
        _intent(130, "absent", 2, "wandered off"),                # left wanting a cup: unserved
        _done(131, 134, "ask_want_cup"),                          # nobody there: not a reassurance
        _intent(150, "cup_a", 3),                                 # still there at the end
        ("clock", Clock(stamp_ns=180 * S)),
    ]
    trace = Trace()
    for key, msg in rows:
        trace.add(key, msg)
    return trace


def test_the_scripted_run_scores_as_worked_out_by_hand():
    s = score(scripted())
    want = {r: {c: 0 for c in COLUMNS} for r in ROWS}
    want["Other"].update({"Reassure": 1, "Fetch cup": 1})
    want["Fetch cup"].update({"Reassure": 1, "Fetch cup": 1})
    want["Put to A"].update({"Reassure": 1, "Put to A": 1})
    want["Put to B"].update({"Put to A": 1})
    assert s.table == want
    assert (s.correct, s.incorrect, s.reassurance) == (2, 2, 3)
    assert (s.served, s.unserved, s.present_at_end, len(s.people)) == (1, 1, 1, 3)
    assert s.time_to_serve_s == [50.0]                  # wanted A from 10 s, put on A at 60 s
    questions, actions = 7, 4                           # ask x5, ask_where x2 (one aborted), verify_a; pick, place x2
    reward = (REWARD["correct_fetch"] + REWARD["correct_put"] + REWARD["incorrect_fetch"] + REWARD["incorrect_put"]
              + 8 * REWARD["question"] + actions * REWARD["action"])
    assert s.reward == pytest.approx(reward)
    assert s.minutes == pytest.approx(3.0) and s.reward_per_min == pytest.approx(reward / 3.0)
    summary = s.summary()
    assert summary["wanted_cup"] == 3 and summary["people"] == 3


def test_a_cup_put_on_the_counter_or_the_floor_is_put_elsewhere():
    trace = Trace()
    for key, msg in [_intent(0, "cup_b", 1), _cup(1, "cup0", True), _cup(5, "cup0", False),
                     _cup(5.2, "cup0", False, "floor")]:
        trace.add(key, msg)
    s = score(trace)
    assert s.table["Fetch cup"]["Fetch cup"] == 1 and s.table["Put to B"]["Put elsewhere"] == 1
    assert (s.correct, s.incorrect) == (1, 1)


def test_a_cup_that_never_comes_to_rest_is_put_elsewhere():
    trace = Trace()
    for key, msg in [_intent(0, "cup_a", 1), _cup(1, "cup0", True), _cup(5, "cup0", False)]:
        trace.add(key, msg)
    assert score(trace).table["Put to A"]["Put elsewhere"] == 1
