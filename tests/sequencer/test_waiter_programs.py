"""kb/waiter/programs.toml: it loads, fits the scenario's actions, and its tasks run as designed."""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.sequencer.scripted import Driver

from layers.kb.loader import load as load_scenario
from layers.sequencer.loader import load
from layers.sequencer.execution import Execution
from layers.sequencer.tick import State

S = 1_000_000_000
PROGRAMS = Path(__file__).resolve().parents[2] / "kb" / "waiter" / "programs.toml"

# features of the waiter scenario (kb/waiter/scenario.toml) at some moments
NOBODY = {"location": {"wait": 0.9, "counter": 0.1}, "dialogue": {"absent": 1.0},
          "activity": {"none": 0.9, "stand": 0.1}}
WANTS_A = {"location": {"wait": 0.9, "counter": 0.1}, "dialogue": {"absent": 0.1, "cup_a": 0.8, "cup_b": 0.1},
           "activity": {"none": 0.1, "stand": 0.9}}
AT_TABLE_B = {"location": {"table_b": 0.7, "table_a": 0.3}}


@pytest.fixture(scope="module")
def programs():
    return load(PROGRAMS)


def test_the_programs_fit_the_scenarios_actions_features_and_states():
    sc = load_scenario(PROGRAMS.parent)
    programs = load(PROGRAMS, features={f.name: f.categories for f in sc.features},
                    states=sc.state_names, actions={a.name: (a.program, a.params) for a in sc.actions})
    assert {a.program for a in sc.actions} <= set(programs)


def test_fetch_cup_drives_grasps_with_retries_and_comes_back(programs):
    d = Driver(Execution(programs, "fetch_cup", instance=4))
    # tick | steps | to_counter | grasp (retry) | grasp_once/pick/bounded/grasp | back
    #  0   |   R   |     R      |       I       |              -                |  I
    #  1   |   R   |     S      |       R       |   R (goal #1)                 |  I
    #  2   |   R   |     S      |       R       |   R (goal #2: #1 slipped)     |  I
    #  3   |   R   |     S      |       S       |   S                           |  R
    #  4   |   S   |     S      |       S       |   S                           |  S
    d.tick(0)
    d.tick(20 * S, ("to_counter/drive/bounded/go", "succeeded"))
    assert d.row()["steps/grasp"] == "R" and d.row()["steps/back"] == "I"
    d.tick(25 * S, ("pick/bounded/grasp", "failed", "cup slipped"))
    assert d.row()["steps/grasp"] == "R"
    d.tick(30 * S, ("pick/bounded/grasp", "succeeded"))
    assert d.row()["steps/grasp"] == "S" and d.row()["steps/back"] == "R"
    t = d.tick(50 * S, ("back/drive/bounded/go", "succeeded"))
    assert t.state is State.SUCCEEDED
    assert [(c.skill, dict(c.params)) for c in d.started] == [
        ("DriveToPos", {"target": "counter"}), ("GraspObject", {"object": "cup"}),
        ("GraspObject", {"object": "cup"}), ("DriveToPos", {"target": "wait"})]
    assert d.started[2].goal_id == "4:fetch_cup/steps/grasp/grasp_once/pick/bounded/grasp#2"


def test_drive_gives_up_after_two_minutes(programs):
    d = Driver(Execution(programs, "drive", {"target": "table_a"}))
    d.tick(0)
    t = d.tick(120 * S)
    assert t.state is State.FAILED and t.reason == "drive/bounded: timed out after 120 s"
    assert [c.goal_id for c in t.commands] == [d.started[0].goal_id]


def test_talk_speaks_while_watching(programs):
    d = Driver(Execution(programs, "talk", {"utterance": "ask", "text": "Hello! Would you like a cup?"}))
    t = d.tick(0)
    assert [(c.skill, dict(c.params)) for c in t.commands] == [
        ("SpeakText", {"utterance": "ask", "text": "Hello! Would you like a cup?"}), ("MonitorHumanActivity", {"duration_s": 5.0})]


def test_place_puts_the_cup_where_the_robot_most_likely_is(programs):
    """At table B (most likely): line up at its node, put the cup down; a place the arm cannot
    reach (the robot was pushed off its node) lines up and tries once more, then fails."""
    d = Driver(Execution(programs, "place"))
    t = d.tick(0, features=AT_TABLE_B)
    assert [(c.skill, dict(c.params)) for c in t.commands] == [("DriveToPos", {"target": "table_b"})]
    t = d.tick(1 * S, ("to_table/drive/bounded/go", "succeeded"), features=AT_TABLE_B)
    assert [(c.skill, dict(c.params)) for c in t.commands] == [("PlaceObject", {"location": "table_b"})]
    t = d.tick(2 * S, ("deliver/steps/put", "failed", "no surface within reach"), features=AT_TABLE_B)
    assert [(c.skill, dict(c.params)) for c in t.commands] == [("DriveToPos", {"target": "table_b"})]
    d.tick(3 * S, ("to_table/drive/bounded/go", "succeeded"), features=AT_TABLE_B)
    t = d.tick(4 * S, ("deliver/steps/put", "failed", "no surface within reach"), features=AT_TABLE_B)
    assert t.state is State.FAILED and "no surface within reach" in t.reason
    assert [c.skill for c in d.started] == ["DriveToPos", "PlaceObject"] * 2


def test_the_state_machine_serves_a_cup_and_starts_again(programs):
    d = Driver(Execution(programs, "fsm", max_depth=4))
    # program   | what runs                       | outcome scripted
    # fsm       | DriveToPos wait                 | succeeded
    # fsm_watch | MonitorHumanActivity            | succeeded, nobody there: watch again
    # fsm_watch | MonitorHumanActivity            | succeeded, a person stands there
    # fsm_offer | SpeakText + Monitor (parallel)  | both succeeded, the person wants a cup for A
    # fsm_fetch | drive counter, grasp, drive wait| succeeded
    # fsm_where | SpeakText + Monitor             | succeeded, dialogue cup_a
    # fsm_deliver(table_a) | drive table_a, place | succeeded
    # fsm       | DriveToPos wait                 | (running: the machine goes on)
    d.tick(0, features=NOBODY)
    d.tick(1 * S, ("go/drive/bounded/go", "succeeded"), features=NOBODY)
    assert d.ex.program == "fsm_watch"
    d.tick(4 * S, ("watch/monitor_activity/watch", "succeeded"), features=NOBODY)
    assert d.ex.program == "fsm_watch"
    d.tick(7 * S, ("watch/monitor_activity/watch", "succeeded"), features=WANTS_A)
    assert d.ex.program == "fsm_offer"
    d.tick(9 * S, ("talk/both/say", "succeeded"), features=WANTS_A)
    d.tick(12 * S, ("talk/both/watch", "succeeded"), features=WANTS_A)
    assert d.ex.program == "fsm_fetch"
    for k, node in enumerate(["to_counter/drive/bounded/go", "pick/bounded/grasp", "back/drive/bounded/go"]):
        d.tick((20 + k) * S, (node, "succeeded"), features=WANTS_A)
    assert d.ex.program == "fsm_where"
    d.tick(30 * S, ("talk/both/say", "succeeded"), ("talk/both/watch", "succeeded"), features=WANTS_A)
    assert d.ex.program == "fsm_deliver"
    d.tick(40 * S, ("to_table/drive/bounded/go", "succeeded"), features=WANTS_A)
    d.tick(41 * S, ("steps/put/deliver/steps/put", "succeeded"), features=NOBODY)
    assert d.ex.program == "fsm" and d.ex.state is State.RUNNING
    skills = [(c.skill, c.params.get("target") or c.params.get("utterance") or c.params.get("location")
               or c.params.get("object")) for c in d.started]
    assert skills == [
        ("DriveToPos", "wait"), ("MonitorHumanActivity", None), ("MonitorHumanActivity", None),
        ("SpeakText", "ask"), ("MonitorHumanActivity", None),
        ("DriveToPos", "counter"), ("GraspObject", "cup"), ("DriveToPos", "wait"),
        ("SpeakText", "ask_where"), ("MonitorHumanActivity", None),
        ("DriveToPos", "table_a"), ("PlaceObject", "table_a"), ("DriveToPos", "wait"),
    ]
    # the tree never grew: the deepest path is that of fsm_fetch's grasp
    assert max(len(p.split("/")) for p in d.goals) == len("fsm_fetch/steps/fetch/fetch_cup/steps/grasp/grasp_once/pick/bounded/grasp".split("/"))
