"""The Flexible Programs engine, driven by scripted skill outcomes.

Each test writes the expected status table beside its ticks (py_trees style): one column per
node, one row per tick; I idle, R running, S succeeded, F failed, H halted.
"""

from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tests.sequencer.scripted import Driver

from layers.sequencer.condition import EvalError, evaluate, parse_condition
from layers.sequencer.execution import Execution
from layers.sequencer.program import Branch, Check, Expand, Parallel, Program, Retry, Select, Sequence, Skill, Timeout, Wait
from layers.sequencer.tick import CancelGoal, Context, SkillEvent, StartGoal, State

S = 1_000_000_000  # one second in ns


def drive_to(name: str, target: str = "x") -> Skill:
    return Skill(name, "DriveToPos", {"target": target})


def lib(*programs: Program) -> dict[str, Program]:
    return {p.name: p for p in programs}


def cond(text: str):
    return parse_condition(text)


# --- sequence ------------------------------------------------------------------------------------

def test_sequence_runs_children_depth_first_left_to_right():
    p = Program("p", Sequence("seq", (drive_to("a", "counter"), drive_to("b", "table_a"))))
    d = Driver(Execution(lib(p), "p", instance=7))
    # tick | seq | seq/a | seq/b
    #  0   |  R  |   R   |   I      a's goal is sent
    #  1   |  R  |   R   |   I      a accepted, running: nothing changes
    #  2   |  R  |   S   |   R      a succeeded: b starts in the same tick
    #  3   |  S  |   S   |   S
    t0 = d.tick(0)
    assert t0.commands == (StartGoal("7:p/seq/a#1", "DriveToPos", {"target": "counter"}, "p/seq/a"),)
    assert d.row() == {"seq": "R", "seq/a": "R", "seq/b": "I"}
    t1 = d.tick(1 * S, ("seq/a", "accepted"), ("seq/a", "running"))
    assert t1.commands == () and t1.changes == ()
    assert d.row() == {"seq": "R", "seq/a": "R", "seq/b": "I"}
    t2 = d.tick(2 * S, ("seq/a", "succeeded"))
    assert [c.goal_id for c in t2.commands] == ["7:p/seq/b#1"]
    assert t2.commands[0].params == {"target": "table_a"}
    assert d.row() == {"seq": "R", "seq/a": "S", "seq/b": "R"}
    t3 = d.tick(3 * S, ("seq/b", "succeeded"))
    assert d.row() == {"seq": "S", "seq/a": "S", "seq/b": "S"}
    assert t3.state is State.SUCCEEDED and d.ex.state is State.SUCCEEDED
    assert [(c.path, c.old, c.new) for c in t3.changes] == [
        ("p/seq/b", State.RUNNING, State.SUCCEEDED), ("p/seq", State.RUNNING, State.SUCCEEDED)]
    assert d.tick(4 * S).changes == ()  # done: further ticks do nothing


def test_sequence_failure_propagates_with_its_reason():
    p = Program("p", Sequence("seq", (drive_to("a"), drive_to("b"), drive_to("c"))))
    d = Driver(Execution(lib(p), "p"))
    # tick | seq | a | b | c
    #  0   |  R  | R | I | I
    #  1   |  R  | S | R | I
    #  2   |  F  | S | F | I      b aborted: the sequence fails with b's reason, c never starts
    d.tick(0)
    d.tick(1, ("seq/a", "succeeded"))
    t = d.tick(2, ("seq/b", "aborted", "path blocked"))
    assert d.row() == {"seq": "F", "seq/a": "S", "seq/b": "F", "seq/c": "I"}
    assert t.state is State.FAILED
    assert t.reason == "p/seq/b: DriveToPos aborted: path blocked"
    assert d.ex.reason == t.reason
    assert [c.skill for c in d.started] == ["DriveToPos", "DriveToPos"]


def test_events_for_other_goals_are_ignored_and_a_terminal_event_wins():
    p = Program("p", drive_to("a"))
    d = Driver(Execution(lib(p), "p"))
    d.tick(0)
    stray = SkillEvent("0:p/elsewhere#1", "succeeded")
    assert d.ex.tick(1, Context(events=(stray,))).changes == ()
    goal = d.goal("a")
    t = d.ex.tick(2, Context(events=(SkillEvent(goal, "failed", "dropped"), SkillEvent(goal, "running"))))
    assert t.state is State.FAILED and t.reason == "p/a: DriveToPos failed: dropped"


def test_skill_event_rejects_an_unknown_status():
    with pytest.raises(ValueError, match="status 'done', expected one of"):
        SkillEvent("g", "done")


# --- selection -----------------------------------------------------------------------------------

def choose() -> Program:
    return Program("p", Select("which", (
        Branch(cond("feature.dialogue.want_cup > 0.6"), drive_to("fetch", "counter")),
        Branch(cond('belief_max == "s_wants_a"'), drive_to("to_a", "table_a")),
        Branch(None, Wait("rest", 2 * S)),
    )))


@pytest.mark.parametrize("features, belief, taken", [
    ({"dialogue": {"want_cup": 0.7, "no": 0.3}}, {"s_wants_a": 0.9, "s_idle": 0.1}, "fetch"),
    ({"dialogue": {"want_cup": 0.6, "no": 0.4}}, {"s_wants_a": 0.9, "s_idle": 0.1}, "to_a"),
    ({"dialogue": {"want_cup": 0.1, "no": 0.9}}, {"s_wants_a": 0.2, "s_idle": 0.8}, "rest"),
])
def test_selection_takes_the_first_branch_whose_condition_holds(features, belief, taken):
    d = Driver(Execution(lib(choose()), "p"))
    d.tick(0, features=features, belief=belief)
    row = d.row()
    assert row.pop("which") == "R" and row.pop(f"which/{taken}") == "R"
    assert set(row.values()) == {"I"}


def test_selection_is_decided_when_it_starts():
    d = Driver(Execution(lib(choose()), "p"))
    # tick | which | fetch | to_a | rest
    #  0   |   R   |   I   |  I   |  R     no cup wanted, most likely idle: rest
    #  1   |   R   |   I   |  I   |  R     the belief changes, the branch does not
    #  2   |   S   |   I   |  I   |  S     rest's 2 s are over
    low = {"dialogue": {"want_cup": 0.1}}
    d.tick(0, features=low, belief={"s_idle": 1.0})
    d.tick(1 * S, features={"dialogue": {"want_cup": 0.99}}, belief={"s_wants_a": 1.0})
    assert d.row() == {"which": "R", "which/fetch": "I", "which/to_a": "I", "which/rest": "R"}
    t = d.tick(2 * S, features=low)
    assert d.row() == {"which": "S", "which/fetch": "I", "which/to_a": "I", "which/rest": "S"}
    assert t.state is State.SUCCEEDED and d.started == []


def test_selection_fails_when_no_condition_holds_or_a_name_is_missing():
    p = Program("p", Select("which", (Branch(cond("belief.s_a > 0.5"), drive_to("a")),)))
    t = Execution(lib(p), "p").tick(0, Context(belief={"s_a": 0.2, "s_b": 0.8}))
    assert t.state is State.FAILED and t.reason == "p/which: no condition held ('belief.s_a > 0.5')"
    t = Execution(lib(p), "p").tick(0, Context(belief={"s_b": 1.0}))
    assert t.state is State.FAILED
    assert t.reason == "p/which: condition 'belief.s_a > 0.5': the belief has no 's_a'"


def test_selection_on_a_skill_result():
    p = Program("p", Sequence("steps", (
        Retry("tries", drive_to("grasp"), 2),
        Select("then", (Branch(cond('result.grasp == "succeeded"'), drive_to("serve")),
                        Branch(None, drive_to("give_up")))),
    )))
    d = Driver(Execution(lib(p), "p"))
    d.tick(0)
    d.tick(1, ("grasp", "failed"))
    d.tick(2, ("grasp", "succeeded"))
    assert d.row()["steps/then/serve"] == "R" and d.row()["steps/then/give_up"] == "I"


def test_condition_language_precedence_and_values():
    ctx = Context(belief={"a": 0.5, "b": 0.3, "c": 0.2}, features={"loc": {"door": 0.1, "hall": 0.9}})
    cases = {
        "belief.a > 0.4 and belief.b > 0.4 or belief.c < 0.3": True,    # (F) or T
        "belief.a > 0.4 and (belief.b > 0.4 or belief.c < 0.3)": True,
        "not belief.a > 0.4 or belief.b > 0.4": False,                  # (not T) or F
        "not (belief.a >= 0.5 and feature.loc.hall != 0.9)": True,
        'feature_max.loc == "hall" and belief_max == "a"': True,
        'result.x == "idle"': True,                                      # never run
        "belief.a <= -1": False,
        "belief.a + belief.b - belief.c > 0.55": True,                  # 0.6
        "-belief.a < 0 and 1 - belief.a == 0.5": True,
        "true": True,
    }
    for text, expected in cases.items():
        assert evaluate(parse_condition(text), ctx) is expected, text
    with pytest.raises(EvalError, match="feature 'loc' has no 'kitchen'"):
        evaluate(parse_condition("feature.loc.kitchen > 0"), ctx)


# --- parallel ------------------------------------------------------------------------------------

def speak_and_watch(policy: str) -> Program:
    return Program("p", Parallel("both", (
        Skill("say", "SpeakText", {"text": "Would you like a cup?"}),
        Skill("watch", "MonitorHumanActivity", {"duration_ns": 5 * S}),
    ), policy))


def test_parallel_all_succeeds_when_every_child_has():
    d = Driver(Execution(lib(speak_and_watch("all")), "p"))
    # tick | both | say | watch
    #  0   |  R   |  R  |  R       both goals sent in one tick, left to right
    #  1   |  R   |  S  |  R
    #  2   |  S   |  S  |  S
    t0 = d.tick(0)
    assert [c.skill for c in t0.commands] == ["SpeakText", "MonitorHumanActivity"]
    d.tick(1 * S, ("say", "succeeded"))
    assert d.row() == {"both": "R", "both/say": "S", "both/watch": "R"}
    assert d.tick(5 * S, ("watch", "succeeded")).state is State.SUCCEEDED
    assert d.row() == {"both": "S", "both/say": "S", "both/watch": "S"}


def test_parallel_all_fails_at_the_first_failure_and_halts_the_rest():
    d = Driver(Execution(lib(speak_and_watch("all")), "p"))
    # tick | both | say | watch
    #  0   |  R   |  R  |  R
    #  1   |  F   |  F  |  H       say failed: watch is cancelled
    d.tick(0)
    t = d.tick(1 * S, ("say", "failed", "speaker muted"))
    assert d.row() == {"both": "F", "both/say": "F", "both/watch": "H"}
    assert t.reason == "p/both/say: SpeakText failed: speaker muted"
    assert t.commands == (CancelGoal(d.goal("watch"), "MonitorHumanActivity", "p/both: parallel decided", "p/both/watch"),)


def test_parallel_any_succeeds_at_the_first_success():
    d = Driver(Execution(lib(speak_and_watch("any")), "p"))
    # tick | both | say | watch
    #  0   |  R   |  R  |  R
    #  1   |  S   |  S  |  H
    d.tick(0)
    t = d.tick(1 * S, ("say", "succeeded"))
    assert d.row() == {"both": "S", "both/say": "S", "both/watch": "H"}
    assert [c.goal_id for c in t.commands if isinstance(c, CancelGoal)] == [d.goal("watch")]


def test_an_outcome_read_in_the_same_tick_is_kept_not_cancelled():
    d = Driver(Execution(lib(speak_and_watch("any")), "p"))
    # tick | both | say | watch
    #  0   |  R   |  R  |  R
    #  1   |  S   |  S  |  S       both ended in this tick: watch keeps its outcome, no cancel
    d.tick(0)
    t = d.tick(1, ("say", "succeeded"), ("watch", "succeeded"))
    assert d.row() == {"both": "S", "both/say": "S", "both/watch": "S"}
    assert t.commands == ()


def test_parallel_any_fails_when_all_have_failed():
    d = Driver(Execution(lib(speak_and_watch("any")), "p"))
    # tick | both | say | watch
    #  0   |  R   |  R  |  R
    #  1   |  R   |  F  |  R
    #  2   |  F   |  F  |  F
    d.tick(0)
    d.tick(1, ("say", "failed", "a"))
    assert d.row() == {"both": "R", "both/say": "F", "both/watch": "R"}
    t = d.tick(2, ("watch", "aborted", "b"))
    assert t.reason == "p/both/say: SpeakText failed: a; p/both/watch: MonitorHumanActivity aborted: b"
    assert d.cancelled == []


# --- retry and timeout ---------------------------------------------------------------------------

def test_retry_reruns_a_failing_child_with_a_new_goal():
    p = Program("p", Retry("tries", Skill("grasp", "GraspObject", {"object": "cup"}), 3))
    d = Driver(Execution(lib(p), "p", instance=2))
    # tick | tries | grasp
    #  0   |   R   |  R     goal #1
    #  1   |   R   |  R     #1 failed; reset to I and restarted: goal #2
    #  2   |   R   |  R     #2 failed; goal #3
    #  3   |   S   |  S
    d.tick(0)
    t1 = d.tick(1, ("grasp", "failed", "slipped"))
    assert [(c.old, c.new) for c in t1.changes] == [
        (State.RUNNING, State.FAILED), (State.FAILED, State.IDLE), (State.IDLE, State.RUNNING)]
    assert d.row() == {"tries": "R", "tries/grasp": "R"}
    d.tick(2, ("grasp", "failed", "slipped"))
    d.tick(3, ("grasp", "succeeded"))
    assert d.row() == {"tries": "S", "tries/grasp": "S"}
    assert [c.goal_id for c in d.started] == ["2:p/tries/grasp#1", "2:p/tries/grasp#2", "2:p/tries/grasp#3"]


def test_retry_fails_after_its_attempts():
    p = Program("p", Retry("tries", Skill("grasp", "GraspObject", {"object": "cup"}), 2))
    d = Driver(Execution(lib(p), "p"))
    # tick | tries | grasp
    #  0   |   R   |  R
    #  1   |   R   |  R     attempt 2
    #  2   |   F   |  F
    d.tick(0)
    d.tick(1, ("grasp", "failed", "slipped"))
    t = d.tick(2, ("grasp", "aborted", "no cup"))
    assert d.row() == {"tries": "F", "tries/grasp": "F"}
    assert t.reason == "p/tries/grasp: GraspObject aborted: no cup (after 2 attempts)"


def test_retry_of_an_instant_failure_ends_in_the_same_tick():
    p = Program("p", Retry("tries", Check("ok", cond("belief.a > 0.5")), 4))
    t = Execution(lib(p), "p").tick(0, Context(belief={"a": 0.1}))
    assert t.state is State.FAILED
    assert t.reason == "p/tries/ok: condition 'belief.a > 0.5' is false (after 4 attempts)"
    assert sum(1 for c in t.changes if c.path == "p/tries/ok" and c.new is State.FAILED) == 4


def test_timeout_halts_its_child_and_fails():
    p = Program("p", Timeout("bounded", drive_to("go"), 30 * S))
    d = Driver(Execution(lib(p), "p"))
    # time s | bounded | go
    #   10   |    R    |  R     started at 10 s: deadline 40 s
    #   39   |    R    |  R
    #   40   |    F    |  H     cancelled
    d.tick(10 * S)
    assert d.ex.next_deadline_ns() == 40 * S
    d.tick(39 * S, ("go", "running"))
    assert d.row() == {"bounded": "R", "bounded/go": "R"}
    t = d.tick(40 * S)
    assert d.row() == {"bounded": "F", "bounded/go": "H"}
    assert t.reason == "p/bounded: timed out after 30 s"
    assert t.commands == (CancelGoal(d.goal("go"), "DriveToPos", "p/bounded: timed out after 30 s", "p/bounded/go"),)


def test_timeout_lets_an_outcome_at_the_deadline_win():
    p = Program("p", Timeout("bounded", drive_to("go"), 30 * S))
    d = Driver(Execution(lib(p), "p"))
    d.tick(0)
    t = d.tick(30 * S, ("go", "succeeded"))
    assert t.state is State.SUCCEEDED and t.commands == ()


# --- halt ----------------------------------------------------------------------------------------

def test_halt_reaches_every_running_node_and_cancels_its_skill():
    p = Program("p", Sequence("steps", (
        Parallel("both", (Skill("say", "SpeakText", {"text": "hi"}),
                          Timeout("bounded", Skill("watch", "MonitorHumanActivity", {"duration_ns": S}), 9 * S))),
        drive_to("after"),
    )))
    d = Driver(Execution(lib(p), "p"))
    # tick | steps | both | say | bounded | watch | after
    #  0   |   R   |  R   |  R  |    R    |   R   |   I
    #  1   |   H   |  H   |  H  |    H    |   H   |   I     halt("new decision")
    d.tick(0)
    t = d.halt(1, "preempted by a new decision")
    assert d.row() == {"steps": "H", "steps/both": "H", "steps/both/say": "H", "steps/both/bounded": "H",
                       "steps/both/bounded/watch": "H", "steps/after": "I"}
    assert sorted(c.goal_id for c in t.commands) == sorted([d.goal("say"), d.goal("watch")])
    assert all(isinstance(c, CancelGoal) and c.reason == "preempted by a new decision" for c in t.commands)
    assert t.state is State.HALTED and t.reason == "preempted by a new decision"
    assert d.tick(2, ("say", "succeeded")).changes == ()
    assert d.halt(3, "again").commands == ()


def test_halt_before_the_first_tick_sends_nothing():
    ex = Execution(lib(Program("p", drive_to("a"))), "p")
    t = ex.halt(0, "never mind")
    assert t.commands == () and t.state is State.HALTED
    assert ex.tick(1, Context()).commands == ()


# --- expansion -----------------------------------------------------------------------------------

def test_expand_instantiates_a_program_with_arguments():
    drive_p = Program("drive", Timeout("bounded", Skill("go", "DriveToPos", {"target": "$target"}), 60 * S),
                      params=("target",))
    fetch = Program("fetch", Sequence("steps", (
        Expand("there", "drive", {"target": "counter"}),
        Skill("grasp", "GraspObject", {"object": "cup"}),
        Expand("back", "drive", {"target": "wait"}),
    )))
    d = Driver(Execution(lib(drive_p, fetch), "fetch"))
    # tick | steps | there | there/drive/bounded(/go) | grasp | back | back/drive/bounded(/go)
    #  0   |   R   |   R   |            R             |   I   |  I   |   (not expanded yet)
    #  1   |   R   |   S   |            S             |   R   |  I   |
    #  2   |   R   |   S   |            S             |   S   |  R   |            R
    #  3   |   S   |   S   |            S             |   S   |  S   |            S
    d.tick(0)
    assert d.row() == {"steps": "R", "steps/there": "R", "steps/there/drive/bounded": "R",
                       "steps/there/drive/bounded/go": "R", "steps/grasp": "I", "steps/back": "I"}
    d.tick(1, ("there/drive/bounded/go", "succeeded"))
    d.tick(2, ("grasp", "succeeded"))
    assert d.row()["steps/back/drive/bounded/go"] == "R"
    t = d.tick(3, ("back/drive/bounded/go", "succeeded"))
    assert t.state is State.SUCCEEDED
    assert [(c.skill, dict(c.params)) for c in d.started] == [
        ("DriveToPos", {"target": "counter"}), ("GraspObject", {"object": "cup"}), ("DriveToPos", {"target": "wait"})]


def test_recursive_expansion_is_bounded_in_depth():
    again = Program("again", Sequence("steps", (drive_to("go"), Expand("more", "again"))))
    d = Driver(Execution(lib(again), "again", max_depth=2))
    # each level drives, then expands one level deeper; the third level is beyond the bound
    d.tick(0)
    d.tick(1, ("steps/go", "succeeded"))
    d.tick(2, ("more/again/steps/go", "succeeded"))
    t = d.tick(3, ("more/again/steps/more/again/steps/go", "succeeded"))
    assert t.state is State.FAILED
    assert t.reason == ("again/steps/more/again/steps/more/again/steps/more: expansion depth exceeds "
                        "the bound 2 (again -> again -> again -> again)")


def test_immediate_recursion_fails_at_once():
    loop = Program("loop", Expand("self", "loop"))
    t = Execution(lib(loop), "loop", max_depth=5).tick(0, Context())
    assert t.state is State.FAILED and "expansion depth exceeds the bound 5" in t.reason
    spin = Program("spin", Expand("self", "spin", tail=True))
    t = Execution(lib(spin), "spin", max_depth=5).tick(0, Context())
    assert t.state is State.FAILED
    assert t.reason == "spin/self: more than 5 tail expansions in one tick (last into 'spin'): a loop that never waits"


def fsm_programs() -> dict[str, Program]:
    """Two states: ping drives to a, pong to b; each hands over to the other."""
    def state(name: str, target: str, other: str) -> Program:
        return Program(name, Sequence("steps", (
            drive_to("go", target),
            Select("decide", (Branch(cond("belief.stop > 0.5"), Wait("end", 0)),
                              Branch(None, Expand("next", other, tail=True)))),
        )))
    return lib(state("ping", "a", "pong"), state("pong", "b", "ping"))


def test_a_state_machine_of_tail_expansions_runs_in_constant_depth():
    d = Driver(Execution(fsm_programs(), "ping", max_depth=2))
    # tick | program | steps | steps/go | steps/decide
    #  0   |  ping   |   R   |    R     |      I
    #  1   |  pong   |   R   |    R     |      I        ping succeeded "continued as 'pong'"
    #  2   |  ping   |   R   |    R     |      I        ... fifty transitions, depth stays 2 nodes
    d.tick(0)
    for k in range(1, 51):
        t = d.tick(k, ("steps/go", "succeeded"), belief={"stop": 0.0})
        assert d.ex.program == ("pong" if k % 2 else "ping")
        assert d.row() == {"steps": "R", "steps/go": "R", "steps/decide": "I", "steps/decide/end": "I",
                           "steps/decide/next": "I"}
    # the 50th transition: pong's nodes end "continued as 'ping'"
    assert ("pong/steps", State.RUNNING, State.SUCCEEDED, "continued as 'ping'") in [
        (c.path, c.old, c.new, c.reason) for c in t.changes]
    assert [c.params["target"] for c in d.started[:4]] == ["a", "b", "a", "b"]
    t = d.tick(51, ("steps/go", "succeeded"), belief={"stop": 1.0})
    assert t.state is State.SUCCEEDED and d.ex.program == "ping"


def test_a_tail_expansion_inside_a_nested_program_replaces_only_that_program():
    programs = fsm_programs()
    programs["main"] = Program("main", Sequence("steps", (Expand("machine", "ping"), drive_to("home"))))
    d = Driver(Execution(programs, "main", max_depth=2))
    d.tick(0)
    d.tick(1, ("machine/ping/steps/go", "succeeded"), belief={"stop": 0.0})
    d.tick(2, ("machine/pong/steps/go", "succeeded"), belief={"stop": 0.0})
    assert d.row()["steps/machine/ping/steps/go"] == "R"
    d.tick(3, ("machine/ping/steps/go", "succeeded"), belief={"stop": 1.0})
    assert d.row()["steps/machine"] == "S" and d.row()["steps/home"] == "R"


def test_wait_and_check():
    p = Program("p", Sequence("steps", (Wait("pause", 2 * S), Check("clear", cond("feature.path.free > 0.5")))))
    ex = Execution(lib(p), "p")
    ctx = Context(features={"path": {"free": 0.9}})
    assert ex.tick(0, ctx).state is State.RUNNING and ex.next_deadline_ns() == 2 * S
    assert ex.running_leaves() == ("p/steps/pause",)
    assert ex.tick(2 * S - 1, ctx).state is State.RUNNING
    assert ex.tick(2 * S, ctx).state is State.SUCCEEDED


def test_execution_checks_its_program_and_arguments():
    programs = lib(Program("drive", drive_to("go", "$target"), params=("target",)))
    with pytest.raises(ValueError, match="unknown program 'drve'; did you mean 'drive'"):
        Execution(programs, "drve")
    with pytest.raises(ValueError, match=r"program 'drive' needs argument\(s\) target"):
        Execution(programs, "drive")
    with pytest.raises(ValueError, match="program 'drive' takes no argument 'speed'"):
        Execution(programs, "drive", {"target": "x", "speed": 1})
    ex = Execution(programs, "drive", {"target": "table_b"})
    assert ex.tick(0, Context()).commands[0].params == {"target": "table_b"}


def test_node_definitions_reject_bad_values():
    with pytest.raises(ValueError, match="attempts 0, expected an integer >= 1"):
        Retry("r", drive_to("a"), 0)
    with pytest.raises(ValueError, match="policy 'some'"):
        Parallel("p", (), "some")
    with pytest.raises(ValueError, match="duration 0 ns, expected > 0"):
        Timeout("t", drive_to("a"), 0)
    with pytest.raises(ValueError, match="parallel 'p': no children"):
        Parallel("p", ())
    with pytest.raises(ValueError, match="program 'p': node name 'a' appears twice"):
        Program("p", Sequence("s", (drive_to("a"), Retry("r", drive_to("a"), 2))))
    with pytest.raises(ValueError, match="program 'p': tail expansion 'next' is not the program's last step"):
        Program("p", Parallel("both", (Expand("next", "q", tail=True), drive_to("a"))))
    Program("p", Sequence("s", (drive_to("a"), Select("c", (Branch(None, Expand("next", "q", tail=True)),)))))


# --- properties ----------------------------------------------------------------------------------

def mixed() -> dict[str, Program]:
    return lib(Program("p", Sequence("steps", (
        Timeout("bounded", Retry("tries", drive_to("go"), 2), 5 * S),
        Parallel("both", (Skill("say", "SpeakText", {"text": "hi"}),
                          Skill("watch", "MonitorHumanActivity", {"duration_ns": S})), "any"),
        Select("end", (Branch(cond('result.say == "succeeded"'), drive_to("a")), Branch(None, drive_to("b")))),
    ))))


outcome = st.sampled_from(["accepted", "running", "succeeded", "failed", "aborted", None])


@settings(max_examples=60, deadline=None)
@given(st.lists(st.lists(outcome, min_size=3, max_size=3), min_size=1, max_size=12), st.integers(0, 12))
def test_no_skill_is_left_running_and_runs_are_deterministic(script, halt_at):
    """Whatever the skills report, every goal started ends with an outcome or a cancel once the
    execution is done (or halted), and the same script gives the same ticks."""
    def run() -> list:
        ex, out, open_goals = Execution(mixed(), "p"), [], {}
        for k, row in enumerate([*script, None]):
            events = ()
            if k == halt_at or row is None:
                t = ex.halt(k * S, "stop")
            else:
                events = tuple(SkillEvent(g, s) for g, s in zip(list(open_goals), row) if s is not None)
                t = ex.tick(k * S, Context(events=events))
            out.append(t)
            for e in events:
                if e.status in ("succeeded", "failed", "aborted"):
                    open_goals.pop(e.goal_id, None)
            for c in t.commands:
                if isinstance(c, StartGoal):
                    open_goals[c.goal_id] = c
                else:
                    open_goals.pop(c.goal_id)
            if k == halt_at or row is None:
                break
        assert open_goals == {}
        assert ex.state in (State.SUCCEEDED, State.FAILED, State.HALTED)
        assert State.RUNNING not in ex.states().values()
        return out
    assert run() == run()
