"""Loading Flexible Programs: every check by its message (file, line, key, node path, suggestion)."""

from __future__ import annotations

import re
import textwrap

import pytest

from layers.control.skills import SKILLS
from layers.sequencer.loader import ProgramError, load
from layers.sequencer.condition import (
    Arith, BoolOp, Compare, ConditionError, Const, Name, Names as _Names, Not, check_condition, parse_condition,
)
from layers.sequencer.program import Expand, Parallel, Retry, Select, Sequence, Skill, Timeout, Wait

GOOD = """\
[programs.drive]
params = ["target"]
root = "bounded"
[programs.drive.nodes]
bounded = {timeout_s = 1.5, child = "go"}
go = {skill = "DriveToPos", target = "$target"}

[programs.fetch]
description = "get the cup"
root = "steps"
[programs.fetch.nodes]
steps = {sequence = ["there", "tries", "both", "which"]}
there = {expand = "drive", target = "counter"}
tries = {retry = 3, child = "grasp"}
grasp = {skill = "GraspObject", object = "cup"}
both = {parallel = ["say", "pause"], policy = "any"}
say = {skill = "SpeakText", utterance = "ask", text = "Got it"}
pause = {wait_ns = 5}
which = {select = [
    {when = "feature.dialogue.want_cup > 0.6 and not belief_max == 's_idle'", then = "ok"},
    {else = "back"},
]}
ok = {check = 'result.grasp == "succeeded"'}
back = {expand = "drive", target = "wait"}
"""


def write(tmp_path, text: str):
    path = tmp_path / "programs.toml"
    path.write_text(textwrap.dedent(text))
    return path


def test_a_good_file_loads_into_the_expected_tree(tmp_path):
    programs = load(write(tmp_path, GOOD))
    assert list(programs) == ["drive", "fetch"]
    drive = programs["drive"]
    assert drive.params == ("target",) and drive.source.endswith("programs.toml")
    assert drive.root == Timeout("bounded", Skill("go", "DriveToPos", {"target": "$target"}), 1_500_000_000)
    steps = programs["fetch"].root
    assert isinstance(steps, Sequence) and [c.name for c in steps.children] == ["there", "tries", "both", "which"]
    there, tries, both, which = steps.children
    assert there == Expand("there", "drive", {"target": "counter"}, False)
    assert tries == Retry("tries", Skill("grasp", "GraspObject", {"object": "cup"}), 3)
    assert both == Parallel("both", (Skill("say", "SpeakText", {"utterance": "ask", "text": "Got it"}), Wait("pause", 5)), "any")
    assert isinstance(which, Select) and which.branches[1].condition is None
    assert which.branches[0].condition.expr == BoolOp("and", (
        Compare(">", Name(("feature", "dialogue", "want_cup")), Const(0.6)),
        Not(Compare("==", Name(("belief_max",)), Const("s_idle"))),
    ))


def test_a_parsed_dict_loads_the_same(tmp_path):
    import tomllib
    from_dict, from_file = load(tomllib.loads(GOOD)), load(write(tmp_path, GOOD))
    assert {p.name: (p.root, p.params) for p in from_dict.values()} == \
        {p.name: (p.root, p.params) for p in from_file.values()}
    assert from_dict["fetch"].source == ""


def test_an_unknown_skill_without_a_close_name_lists_the_skills():
    raw = {"programs": {"p": {"root": "a", "nodes": {"a": {"skill": "Fly"}}}}}
    with pytest.raises(ProgramError, match=r"node p/a: unknown skill 'Fly'; the skills are DriveToPos, GraspObject, "):
        load(raw)


def test_skills_may_be_given_as_required_parameter_lists():
    raw = {"programs": {"p": {"root": "a", "nodes": {"a": {"skill": "Beep", "volume": 3}}}}}
    assert load(raw, {"Beep": ["volume"]})["p"].root == Skill("a", "Beep", {"volume": 3})


def broken(tmp_path, old: str, new: str, **kw):
    assert old in GOOD
    return lambda: load(write(tmp_path, GOOD.replace(old, new)), **kw)


@pytest.mark.parametrize("old, new, message", [
    ('skill = "GraspObject"', 'skill = "GraspObjet"',
     r"programs.toml:15: \[programs.fetch.nodes.grasp\] node fetch/steps/tries/grasp: unknown skill 'GraspObjet'; "
     r"did you mean 'GraspObject'\?"),
    ('object = "cup"', 'thing = "cup"',
     r":15: \[programs.fetch.nodes.grasp\] node fetch/steps/tries/grasp: skill 'GraspObject' has no parameter 'thing'"),
    ('text = "Got it"', 'txt = "Got it"', r"skill 'SpeakText' has no parameter 'txt'; did you mean 'text'\?"),
    ('{skill = "SpeakText", utterance = "ask", text = "Got it"}', '{skill = "SpeakText"}', r"skill 'SpeakText' needs parameter 'utterance'"),
    ('"tries", "both"', '"tries", "bth"',
     r":12: \[programs.fetch.nodes.steps\] node fetch/steps: 'sequence' names node 'bth', which is not defined; "
     r"did you mean 'both'\?"),
    ('"tries", "both", "which"]', '"tries", "which"]',
     r":16: \[programs.fetch.nodes.both\] node 'both' is unreachable: no node of program 'fetch' refers to it"),
    ('child = "grasp"', 'child = "steps"', r"node 'steps' is already in the tree at fetch/steps; a node has one parent"),
    ('["say", "pause"]', '["say", "say"]', r"node 'say' is already in the tree at fetch/steps/both/say"),
    ('sequence = ["there"', 'sequense = ["there"',
     r"node fetch/steps: no node kind among keys \['sequense'\]; did you mean 'sequence'\?"),
    ('{retry = 3, child = "grasp"}', '{retry = 3, child = "grasp", sequence = ["x"]}',
     r"keys 'retry' and 'sequence' both give a kind"),
    ('policy = "any"', 'policy = "anyone"', r"policy 'anyone'; did you mean 'any'\?"),
    ('policy = "any"', 'polcy = "any"', r"'parallel' node takes no key 'polcy'; did you mean 'policy'\?"),
    ("retry = 3", "retry = 0", r"retry = 0: expected the number of attempts, an integer >= 1"),
    ("timeout_s = 1.5", "timeout_s = -1", r"timeout_s = -1: expected a number of seconds, > 0"),
    ("wait_ns = 5", "wait_ns = 5.0", r"wait_ns = 5.0: expected an integer number of nanoseconds, >= 0"),
    ('expand = "drive", target = "counter"', 'expand = "drvie", target = "counter"',
     r"expand names unknown program 'drvie'; did you mean 'drive'\?"),
    ('expand = "drive", target = "counter"', 'expand = "drive"', r"program 'drive' needs argument 'target'"),
    ('expand = "drive", target = "counter"', 'expand = "drive", targe = "counter"',
     r"program 'drive' has no parameter 'targe'; did you mean 'target'\? \(params = \['target'\]\)"),
    ('target = "$target"', 'target = "$tagret"',
     r"parameter 'target' = '\$tagret': program 'drive' has no parameter 'tagret'; did you mean 'target'\?"),
    ('expand = "drive", target = "counter"', 'expand = "drive", target = "counter", tail = true',
     r"node fetch/steps/there: a tail expansion must be the program's last step"),
    ('{else = "back"}', '{else = "back"}, {when = "belief.s > 0", then = "ok"}',
     r"branch 3 is unreachable: it follows the 'else' branch"),
    ("{when = \"feature.dialogue.want_cup > 0.6 and not belief_max == 's_idle'\", then = \"ok\"}",
     '{when = "true", then = "ok"}', r"branch 1: condition 'true' is constant; use else"),
    ('{else = "back"}', '{otherwise = "back"}', r"branch 2: expected \{when = \"condition\", then = \"node\"\}"),
    ('root = "steps"', 'root = "step"', r"\[programs.fetch.root\] no node 'step'; did you mean 'steps'\?"),
    ('description = "get the cup"', 'descripton = "get the cup"',
     r"\[programs.fetch.descripton\] unknown key 'descripton'; did you mean 'description'\?"),
    ('params = ["target"]', 'params = "target"', r"\[programs.drive.params\] expected a list of names"),
    ('text = "Got it"', 'text = {a = 1}', r"parameter 'text' = \{'a': 1\}: expected a string, number"),
    ("result.grasp", "result.grsp", r"condition 'result.grsp == \"succeeded\"': no node named 'grsp'; did you mean 'grasp'\?"),
    ('"succeeded"', '"succeded"', r"'succeded' can never match; did you mean 'succeeded'\?"),
    ("> 0.6 and", "> 0.6 an", r"condition '.*': unexpected 'an' at column 33"),
])
def test_load_errors_name_file_line_node_and_the_closest_name(tmp_path, old, new, message):
    with pytest.raises(ProgramError, match=message):
        broken(tmp_path, old, new)()


def test_condition_names_are_checked_against_the_scenario_when_given(tmp_path):
    features = {"dialogue": ["want_cup", "no_cup"]}
    states = ["s_idle", "s_wants_a"]
    load(write(tmp_path, GOOD), features=features, states=states)
    with pytest.raises(ProgramError, match=r"unknown feature 'dialog'; did you mean 'dialogue'\?"):
        broken(tmp_path, "feature.dialogue.", "feature.dialog.", features=features)()
    with pytest.raises(ProgramError, match=r"feature 'dialogue' has no category 'want_cups'; did you mean 'want_cup'\?"):
        broken(tmp_path, "want_cup >", "want_cups >", features=features)()
    with pytest.raises(ProgramError, match=r"'s_idel' can never match; did you mean 's_idle'\?"):
        broken(tmp_path, "'s_idle'", "'s_idel'", states=states)()


def test_actions_must_name_programs_that_take_their_arguments(tmp_path):
    path = write(tmp_path, GOOD)
    load(path, actions={"fetch_cup": "fetch", "goto_counter": ("drive", {"target": "counter"})})
    with pytest.raises(ProgramError, match=r"action 'fetch_cup' runs program 'fetc', which is not defined; did you mean 'fetch'\?"):
        load(path, actions={"fetch_cup": "fetc"})
    with pytest.raises(ProgramError, match=r"action 'go' gives program 'drive' arguments \[\], it takes \['target'\]"):
        load(path, actions={"go": "drive"})


def test_file_level_errors(tmp_path):
    with pytest.raises(ProgramError, match=r"programs.toml:2: not valid TOML"):
        load(write(tmp_path, "[programs.p]\nroot = \n"))
    with pytest.raises(ProgramError, match=r"cannot read"):
        load(tmp_path / "missing.toml")
    with pytest.raises(ProgramError, match=r"unknown top-level key 'program'; did you mean 'programs'\?"):
        load({"program": {}})
    with pytest.raises(ProgramError, match=r"<kb>: \[programs.p.nodes\] expected a table"):
        load({"programs": {"p": {"root": "a"}}})


def known(**kw) -> _Names:
    return _Names(kw.get("nodes", ("grasp",)), kw.get("states"), kw.get("features"))


@pytest.mark.parametrize("text, message", [
    ("belief.a >", r"expected a value, a name or '\(', got 'the end' at column 11"),
    ("(belief.a > 1", r"expected '\)', got 'the end' at column 14"),
    ("belief.a > 1 ! 2", r"unexpected character '!' at column 14"),
    ("belief.a < 1 < 2", r"unexpected '<' at column 14"),
    ("beleif.a > 1", r"unknown name 'beleif.a'; did you mean 'belief'\?"),
    ("feature.dialogue > 1", r"'feature.dialogue' should look like feature.FEATURE.CATEGORY"),
    ("belief_max > 1", r"'>' compares a str with a num"),
    ('belief_max < "a"', r"'<' needs numbers, got strs"),
    ("belief.a", r"a condition must be a comparison or true/false"),
    ("belief.a > 1 and 2", r"'and' needs true/false operands"),
    ("belief_max + 1 > 2", r"'\+' needs numbers"),
])
def test_condition_errors(text, message):
    with pytest.raises(ConditionError, match=f"condition '{re.escape(text)}': {message}"):
        check_condition(text, known())


def test_condition_literals_parse_to_numbers_strings_and_booleans():
    assert parse_condition("belief.a >= -1.5e-1").expr == Compare(">=", Name(("belief", "a")), Const(-0.15))
    assert parse_condition("feature.x.y == 3").expr.right == Const(3)
    assert parse_condition("(true)").expr == Const(True)
    assert parse_condition("feature_max.loc == 'table-a'").expr.right == Const("table-a")
    assert parse_condition("1 - belief.a - belief.b").expr == Arith(
        "-", Arith("-", Const(1), Name(("belief", "a"))), Name(("belief", "b")))    # left associative
    assert parse_condition("a or b or c").expr == BoolOp("or", (Name(("a",)), Name(("b",)), Name(("c",))))


def test_programs_are_checked_against_the_control_layers_five_skills():
    assert sorted(SKILLS) == ["DriveToPos", "GraspObject", "MonitorHumanActivity", "PlaceObject", "SpeakText"]
    assert (SKILLS["SpeakText"].required, SKILLS["SpeakText"].optional) == (("utterance",), ("text", "duration_s"))
    raw = {"programs": {"p": {"root": "a", "nodes": {"a": {"skill": "SpeakText", "utterance": "ask",
                                                           "duration_s": 2.0}}}}}
    assert load(raw)["p"].root == Skill("a", "SpeakText", {"utterance": "ask", "duration_s": 2.0})
    raw["programs"]["p"]["nodes"]["a"] = {"skill": "SpeakText", "duration_s": 2.0}
    with pytest.raises(ProgramError, match="node p/a: skill 'SpeakText' needs parameter 'utterance'"):
        load(raw)
