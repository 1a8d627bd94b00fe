"""The executive's decision logic, scripted: beliefs, clock ticks, skill outcomes, answers.

Programs are the waiter's (kb/waiter/programs.toml) and the actions those of its scenario.
Status letters in the tables: I idle, R running, S succeeded, F failed, H halted.
"""

from __future__ import annotations

from pathlib import Path

import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from layers.sequencer.executive import Choice, Config, Executive, Snapshot, goals
from layers.sequencer.loader import load
from layers.sequencer.tick import CancelGoal

S = 1_000_000_000
MS = 1_000_000
ROOT = Path(__file__).resolve().parents[2] / "kb" / "waiter"
STATES = ("wait_absent", "wait_wants", "counter_wants")

ACTIONS = {
    "idle": ("idle", {}),
    "goto_counter": ("drive", {"target": "counter"}),
    "goto_wait": ("drive", {"target": "wait"}),
    "ask_want_cup": ("talk", {"utterance": "ask", "text": "Hello! Would you like a cup?"}),
    "pick": ("pick", {}),
    "place": ("place", {}),
    "fetch": ("fetch_cup", {}),                      # three skills one after the other
    "deliver_a": ("deliver", {"table": "table_a"}),
}


@pytest.fixture(scope="module")
def programs():
    return load(ROOT / "programs.toml")


def belief(stamp_ns: int, top: str = "wait_wants") -> Snapshot:
    probs = tuple(0.8 if s == top else 0.1 for s in STATES)
    return Snapshot(stamp_ns, STATES, probs)


def make(programs, **config) -> Executive:
    return Executive(programs, ACTIONS, config=Config(stale_ns=config.pop("stale_ns", 500 * MS), **config))


def test_asks_on_a_fresh_belief_and_runs_the_chosen_actions_program(programs):
    ex = make(programs)
    ex.on_belief(belief(0))
    step = ex.tick(100 * MS)
    assert step.ask == belief(0) and step.commands == ()
    step = ex.decided(100 * MS, Choice("goto_counter", 0))
    (goal,) = goals(step)
    assert (goal.skill, dict(goal.params)) == ("DriveToPos", {"target": "counter"})
    assert ex.action == "goto_counter"
    # the belief keeps being updated; the program runs without asking again
    # tick (ms) | belief stamp | DriveToPos | asks
    #   200     |    150       |     R      |  no
    #   300     |    250       |     S      |  yes: the program finished
    ex.on_belief(belief(150 * MS))
    step = ex.tick(200 * MS)
    assert step.ask is None and step.finished == ()
    ex.on_belief(belief(250 * MS))
    ex.on_skill(goal.goal_id, "succeeded")
    step = ex.tick(300 * MS)
    (done,) = step.finished
    assert (done.action, done.start_ns, done.end_ns, done.outcome) == ("goto_counter", 100 * MS, 300 * MS, "succeeded")
    assert step.ask == belief(250 * MS)


def test_every_node_change_is_a_status_and_the_talk_program_speaks_and_watches(programs):
    ex = make(programs)
    ex.on_belief(belief(0))
    ex.tick(0)
    step = ex.decided(0, Choice("ask_want_cup", 0))
    assert [(g.skill) for g in goals(step)] == ["SpeakText", "MonitorHumanActivity"]
    states = {(s.node_path, s.state) for s in step.statuses}
    assert ((), "running") in states
    assert (("talk", "both"), "running") in states and (("talk", "both", "say"), "running") in states
    assert all(s.action == "ask_want_cup" and s.program == "talk" for s in step.statuses)
    say, watch = goals(step)
    ex.on_skill(say.goal_id, "succeeded")
    ex.on_skill(watch.goal_id, "failed", "person left")
    step = ex.tick(50 * MS)
    (done,) = step.finished
    assert done.outcome == "failed" and "person left" in done.reason
    assert (("talk", "both", "watch"), "failed") in {(s.node_path, s.state) for s in step.statuses}


def test_no_belief_or_a_stale_one_runs_the_safe_action_and_asks_again_after_it(programs):
    ex = make(programs)
    # tick (s) | belief stamp | what runs            | asks
    #  0       |  none        | idle (no belief)     |  no
    #  1.0     |  0.2 (0.8 old: stale)               | idle finished; idle again, no
    #  2.1     |  2.0         | idle finished        |  yes
    step = ex.tick(0)
    assert step.ask is None and goals(step) == () and ex.action == "idle"
    assert step.statuses[0].state == "running" and "no belief yet" in step.statuses[0].reason
    ex.on_belief(belief(200 * MS))
    step = ex.tick(1 * S)
    assert [f.action for f in step.finished] == ["idle"] and step.ask is None and ex.action == "idle"
    assert "belief is stale" in step.statuses[-1].reason or "belief is stale" in step.statuses[-2].reason
    ex.on_belief(belief(2 * S))
    step = ex.tick(2100 * MS)
    assert step.ask == belief(2 * S)
    assert ex.counters.safe_runs == {"no belief yet": 1, "belief is stale": 1}


@pytest.mark.parametrize("choice, problem, why", [
    (None, "query 'reasoner/decide' got no reply within 0.5 s", "no decision"),
    (Choice("dance", 0), "", "unknown action: the reasoner chose 'dance'"),
    (Choice("goto_counter", 7), "", "wrong belief: the decision is for the belief stamped 7 ns, not 0 ns"),
])
def test_a_missing_or_wrong_answer_runs_the_safe_action_and_asks_again(programs, choice, problem, why):
    ex = make(programs)
    ex.on_belief(belief(0))
    assert ex.tick(0).ask is not None
    step = ex.decided(0, choice, problem)
    assert goals(step) == () and ex.action == "idle"
    assert step.statuses[0].reason.startswith(why)
    ex.on_belief(belief(900 * MS))
    assert ex.tick(999 * MS).ask is None  # idle waits one second
    step = ex.tick(1 * S)
    assert [f.action for f in step.finished] == ["idle"] and step.ask == belief(900 * MS)


def test_a_decision_that_comes_back_on_a_stale_belief_is_not_run(programs):
    ex = make(programs)
    ex.on_belief(belief(0))
    ex.tick(400 * MS)
    step = ex.decided(600 * MS, Choice("goto_counter", 0))  # the clock moved on while deciding
    assert goals(step) == () and ex.action == "idle"
    assert step.statuses[0].reason.startswith("late decision: it came back on a stale belief (0.6 s old")
    assert ex.counters.safe_runs == {"late decision": 1}


def test_a_program_whose_belief_goes_stale_is_halted_before_its_next_skill(programs):
    ex = make(programs)
    ex.on_belief(belief(0))
    ex.tick(0)
    (drive,) = goals(ex.decided(0, Choice("goto_counter", 0)))
    # the filter stops; 600 ms later the belief is stale: the drive is cancelled, idle runs
    step = ex.tick(600 * MS)
    assert [c.goal_id for c in step.commands if isinstance(c, CancelGoal)] == [drive.goal_id]
    assert goals(step) == ()
    (done,) = step.finished
    assert (done.action, done.outcome) == ("goto_counter", "aborted") and "belief is stale" in done.reason
    assert ex.action == "idle"


def test_an_interrupted_program_is_halted_and_the_executive_asks_again_after_the_safe_action(programs):
    ex = make(programs)
    ex.on_belief(belief(0))
    ex.tick(0)
    (drive,) = goals(ex.decided(0, Choice("goto_counter", 0)))
    ex.interrupt("skill server gone")     # the simulator died with the drive's goal
    ex.on_belief(belief(100 * MS))
    step = ex.tick(100 * MS)
    assert [c.goal_id for c in step.commands if isinstance(c, CancelGoal)] == [drive.goal_id]
    (done,) = step.finished
    assert (done.action, done.outcome, done.reason) == ("goto_counter", "aborted", "skill server gone")
    assert ex.action == "idle" and ex.counters.safe_runs == {"skill server gone": 1}
    ex.on_belief(belief(1100 * MS))
    assert ex.tick(1100 * MS).ask is not None     # idle waits a second, then the executive decides again
    ex.interrupt("skill server gone")             # nothing decided runs: nothing to halt
    ex.tick(1200 * MS)
    assert ex.counters.safe_runs == {"skill server gone": 1}


def test_goal_ids_differ_between_executions_of_the_same_action(programs):
    ex = make(programs)
    ex.on_belief(belief(0))
    assert ex.tick(0).ask is not None
    (first,) = goals(ex.decided(0, Choice("goto_wait", 0)))
    ex.on_skill(first.goal_id, "succeeded")
    ex.on_belief(belief(100 * MS))
    assert ex.tick(100 * MS).ask is not None  # finished: asks again
    (second,) = goals(ex.decided(100 * MS, Choice("goto_wait", 100 * MS)))
    assert first.goal_id != second.goal_id and first.path == second.path


def test_place_reads_the_latest_features_when_it_starts(programs):
    ex = make(programs)
    ex.on_belief(belief(0))
    ex.on_features(0, {"location": {"table_b": 0.7, "table_a": 0.3}})
    ex.tick(0)
    (g,) = goals(ex.decided(0, Choice("place", 0)))  # first lines up at table B's node ...
    assert (g.skill, dict(g.params)) == ("DriveToPos", {"target": "table_b"})
    ex.on_skill(g.goal_id, "succeeded")
    ex.on_belief(belief(50 * MS))
    (g,) = goals(ex.tick(50 * MS))                      # ... then puts the cup down there
    assert (g.skill, dict(g.params)) == ("PlaceObject", {"location": "table_b"})


def test_configuration_errors_name_what_is_wrong(programs):
    with pytest.raises(ValueError, match="safe action 'rest' is not an action of the scenario"):
        Executive(programs, ACTIONS, config=Config(safe_action="rest"))
    with pytest.raises(ValueError, match="action 'x' runs program 'nothing', which is not loaded"):
        Executive(programs, {"x": ("nothing", {})})
    with pytest.raises(ValueError, match="stale_ns 0: expected a positive integer"):
        Config(stale_ns=0)
    with pytest.raises(ValueError, match="executive mode 'bt'"):
        Executive(programs, ACTIONS, mode="bt")
    ex = make(programs)
    with pytest.raises(RuntimeError, match="decided\\(\\) without a pending ask"):
        ex.decided(0, Choice("idle", 0))


# --- the fsm controller ------------------------------------------------------------------------

NOBODY = {"location": {"wait": 1.0}, "dialogue": {"absent": 1.0}, "activity": {"none": 1.0}}
PERSON = {"location": {"wait": 1.0}, "dialogue": {"absent": 0.9, "cup_a": 0.1}, "activity": {"none": 0.2, "wave": 0.8}}


def test_fsm_runs_without_a_reasoner_holds_on_stale_features_and_reports_each_state(programs):
    ex = Executive(programs, {**ACTIONS, "monitor_activity": ("monitor_activity", {})}, mode="fsm",
                   config=Config(stale_ns=500 * MS))
    # tick (s) | features       | what happens
    #  0       | none           | hold: nothing starts
    #  0.1     | nobody (0.1)   | fsm: DriveToPos wait
    #  1       | (0.1: stale)   | hold, though the drive succeeded
    #  2       | nobody (2.0)   | the drive's outcome is read: fsm_watch starts watching
    #  5       | person (5.0)   | someone waves: fsm_offer asks
    assert ex.tick(0).commands == ()
    ex.on_features(100 * MS, NOBODY)
    (drive,) = goals(ex.tick(100 * MS))
    assert drive.skill == "DriveToPos" and drive.params["target"] == "wait"
    ex.on_skill(drive.goal_id, "succeeded")
    assert ex.tick(1 * S).commands == ()
    ex.on_features(2 * S, NOBODY)
    step = ex.tick(2 * S)
    (watch,) = goals(step)
    assert watch.skill == "MonitorHumanActivity"
    assert [(f.action, f.start_ns, f.end_ns, f.outcome) for f in step.finished] == [("goto_wait", 100 * MS, 2 * S, "succeeded")]
    ex.on_features(5 * S, PERSON)
    ex.on_skill(watch.goal_id, "succeeded")
    step = ex.tick(5 * S)
    assert [g.skill for g in goals(step)] == ["SpeakText", "MonitorHumanActivity"]
    assert [f.action for f in step.finished] == ["monitor_activity"] and ex.execution.program == "fsm_offer"
    assert all(s.action == "fsm_offer" for s in step.statuses if s.program == "fsm_offer")
    assert {s.program for s in step.statuses} == {"fsm_watch", "fsm_offer"}  # the state left, the state entered


# --- property: no skill goal on a stale belief ----------------------------------------------------

op = st.one_of(
    st.tuples(st.just("clock"), st.integers(0, 400 * MS)),              # advance the clock by dt
    st.tuples(st.just("belief"), st.integers(-800 * MS, 0)),            # a belief stamped now + d
    st.tuples(st.just("skill"), st.sampled_from(["succeeded", "failed", "aborted", "running"])),
    st.tuples(st.just("late"), st.integers(0, 800 * MS)),               # next answer arrives dt later
)


@settings(max_examples=100, deadline=None)
@given(st.lists(op, min_size=1, max_size=40), st.lists(st.sampled_from(sorted(ACTIONS) + ["dance", None]), min_size=1))
# fetch's drive succeeds while the filter is silent: its grasp must not start at 600 ms
@example([("belief", 0), ("clock", 0), ("clock", 300 * MS), ("skill", "succeeded"), ("clock", 300 * MS)], ["fetch"])
def test_a_skill_goal_is_never_started_on_a_stale_belief(programs, ops, answers):
    bound = 500 * MS
    ex = make(programs, stale_ns=bound)
    now, late, k, open_goals = 0, 0, 0, []
    for kind, x in ops:
        if kind == "clock":
            now += x
            step = ex.tick(now)
            _check(ex, step, now, bound, open_goals)
            if step.ask is not None:
                a = answers[k % len(answers)]
                k += 1
                t = now + late
                step = ex.decided(t, None if a is None else Choice(a, step.ask.stamp_ns), "no answer")
                _check(ex, step, t, bound, open_goals)
                now, late = t, 0
        elif kind == "belief":
            ex.on_belief(belief(max(0, now + x)))
        elif kind == "skill" and open_goals:
            ex.on_skill(open_goals.pop(0), x)
        elif kind == "late":
            late = x


def _check(ex, step, now, bound, open_goals) -> None:
    for g in goals(step):
        assert ex.belief is not None and now - ex.belief.stamp_ns <= bound, (g, now, ex.belief)
        open_goals.append(g.goal_id)


def test_a_failing_fsm_runs_the_safe_action_before_it_starts_again(programs):
    ex = Executive(programs, ACTIONS, mode="fsm", config=Config(stale_ns=5 * S))
    ex.on_features(0, NOBODY)
    (drive,) = goals(ex.tick(0))
    ex.on_skill(drive.goal_id, "failed", "blocked")
    step = ex.tick(1 * S)
    # tick (s) | what runs
    #  1       | fsm fails (its drive failed): idle, one second
    #  1.5     | idle
    #  2       | idle done: fsm again, DriveToPos wait
    assert [(f.action, f.outcome) for f in step.finished] == [("goto_wait", "failed")]
    assert ex.action == "idle" and goals(step) == () and ex.counters.safe_runs == {"fsm ended": 1}
    assert goals(ex.tick(1500 * MS)) == ()
    step = ex.tick(2 * S)
    assert [f.action for f in step.finished] == ["idle"] and [g.skill for g in goals(step)] == ["DriveToPos"]
