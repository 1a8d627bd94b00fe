"""Every kb error names file, line and key and suggests the closest valid name.

Each test breaks one thing in a copy of kb/waiter and checks the whole message, including the
line number, which the test finds in the broken text itself.
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from tests.kb.kbfixtures import waiter_copy  # noqa: F401 (fixtures)
from layers.kb import KbError, compile_model, load


def line_of(root: Path, file: str, text: str, after: str | None = None) -> int:
    """1-based number of the first line containing ``text`` (after the line containing ``after``)."""
    lines = (root / file).read_text(encoding="utf-8").splitlines()
    start = next(i for i, ln in enumerate(lines) if after in ln) if after else 0
    return next(i for i, ln in enumerate(lines) if i >= start and text in ln) + 1


def rule_index(root: Path, name: str) -> int:
    """Index of the [[rules]] entry with this name."""
    text = (root / "model.toml").read_text(encoding="utf-8")
    names = re.findall(r'^\[\[rules\]\]\nname = "([^"]*)"', text, flags=re.M)
    return names.index(name)


def expect(root: Path, file: str, line: int, message: str) -> None:
    with pytest.raises(KbError) as info:
        compile_model(load(root))
    text = str(info.value)
    assert text.endswith(message), text
    assert re.match(rf".*{re.escape(file)}:{line}: ", text), text


def test_unknown_operation(waiter_copy):
    root = waiter_copy("model.toml", 'op = "stuck"', 'op = "scal"')
    i = rule_index(root, "drive: stuck at the origin")
    expect(root, "model.toml", line_of(root, "model.toml", 'op = "scal"'),
           f"[rules.{i}.op] unknown operation 'scal'; did you mean 'scale'?; expected one of "
           "['set', 'add', 'scale', 'move', 'normalise', 'copy', 'stuck', 'reach']")


def test_unknown_category_in_a_state(waiter_copy):
    root = waiter_copy("scenario.toml", 'wait_nocup         = { location = "wait"', 'wait_nocup         = { location = "wiat"')
    expect(root, "scenario.toml", line_of(root, "scenario.toml", "wait_nocup "),
           "[states.wait_nocup.location] category 'wiat' is not a category of feature 'location'; did you mean 'wait'?")


def test_unknown_category_in_a_rule(waiter_copy):
    root = waiter_copy("model.toml", 'to = { holding = "cup" }', 'to = { holding = "cups" }')
    i = rule_index(root, "grasp the cup at the counter")
    expect(root, "model.toml", line_of(root, "model.toml", 'holding = "cups"'),
           f"[rules.{i}.to.holding] category 'cups' is not a category of feature 'holding'; did you mean 'cup'?")


def test_state_without_a_category_of_some_feature(waiter_copy):
    root = waiter_copy("scenario.toml", 'dialogue = "absent", activity = "none" }', 'dialogue = "absent" }')
    expect(root, "scenario.toml", line_of(root, "scenario.toml", "wait_absent ", after="[states]"),
           "[states.wait_absent] no category of feature 'activity' (every state needs at least one category of each feature)")


def test_probability_outside_0_1(waiter_copy):
    root = waiter_copy("model.toml", "p_stuck = 0.05", "p_stuck = 1.5")
    i = rule_index(root, "drive: stuck at the origin")
    expect(root, "model.toml", line_of(root, "model.toml", 'p = "p_stuck"'),
           f"[rules.{i}.p] 1.5 is outside [0, 1] (a probability)")


def test_probability_outside_0_1_in_a_set(waiter_copy):
    root = waiter_copy("model.toml", 'op = "set"\nvalue = 0.0', 'op = "set"\nvalue = -0.2')
    i = rule_index(root, "while the robot grasps, a person who wants a cup idles and wants it at A or B")
    expect(root, "model.toml", line_of(root, "model.toml", "value = -0.2"), f"[rules.{i}.value] -0.2 is outside [0, 1] (a probability)")


def test_expression_with_an_unknown_name(waiter_copy):
    root = waiter_copy("model.toml", 'value = "1 - p_arrive"', 'value = "1 - p_arive"')
    i = rule_index(root, "nobody there: maybe somebody arrives")
    expect(root, "model.toml", line_of(root, "model.toml", 'value = "1 - p_arive"'),
           f"[rules.{i}.value] '1 - p_arive' names unknown parameter 'p_arive'; did you mean 'p_arrive'? "
           "(expected a number, a name in [params] or an expression over them)")
    root = waiter_copy("model.toml", 'step_s = 5.0 ', 'step_s = "p_arrive * 10" ')
    expect(root, "model.toml", line_of(root, "model.toml", "step_s = "),
           "[params.step_s] parameters refer to each other in a cycle: step_s -> p_arrive -> step_s")


def test_state_pattern_that_matches_nothing(waiter_copy):
    root = waiter_copy("model.toml", 'from = { holding = "cup" }', 'from = "holding_*"')
    i = rule_index(root, "place the cup wherever the robot is")
    expect(root, "model.toml", line_of(root, "model.toml", 'from = "holding_*"'),
           f"[rules.{i}.from] pattern 'holding_*' matches no state")


def test_feature_pattern_that_matches_nothing(waiter_copy):
    # valid categories, but no state lies within them: the merged 'wants' states are not within cup_a
    root = waiter_copy("model.toml", 'state = { location = "counter", holding = "none", dialogue = ["cup_a", "cup_b"] }',
                       'state = { location = "counter", holding = "none", dialogue = "cup_a" }')
    i = rule_index(root, "fetching a wanted cup")
    expect(root, "model.toml", line_of(root, "model.toml", 'dialogue = "cup_a" }', after="fetching a wanted cup"),
           f"""[rules.{i}.state] pattern {{'location': 'counter', 'holding': 'none', 'dialogue': 'cup_a'}} matches no state""")


def test_action_pattern_that_matches_nothing(waiter_copy):
    root = waiter_copy("model.toml", 'action = "pick"', 'action = "pik"')
    i = rule_index(root, "while the robot grasps, a person who wants no cup idles")
    expect(root, "model.toml", line_of(root, "model.toml", 'action = "pik"'),
           f"[rules.{i}.action] pattern 'pik' matches no action; did you mean 'pick'?")


def test_region_with_min_above_max(waiter_copy):
    root = waiter_copy("regions.toml", 'x = [2.8, 5.2], y = [3.6', 'x = [5.2, 2.8], y = [3.6')
    expect(root, "regions.toml", line_of(root, "regions.toml", "x = [5.2, 2.8], y = [3.6"),
           "[regions.cells.2.x] min 5.2 >= max 2.8: a region cell needs min < max")


def test_toml_syntax_error_has_the_parser_line(waiter_copy):
    root = waiter_copy("model.toml", 'p_stuck = 0.05', 'p_stuck = = 0.05')
    line = line_of(root, "model.toml", "p_stuck = = 0.05")
    with pytest.raises(KbError, match=rf"model\.toml:{line}: TOML syntax error: .*\(column \d+\)"):
        load(root)


def test_states_that_overlap(waiter_copy):
    root = waiter_copy("scenario.toml", 'wait_nocup         = { location = "wait", holding = "none", dialogue = "no_cup"',
                       'wait_nocup         = { location = "wait", holding = "none", dialogue = ["no_cup", "cup_a"]')
    expect(root, "scenario.toml", line_of(root, "scenario.toml", "wait_wants "),
           "[states.wait_wants] overlaps state 'wait_nocup' at location=wait, holding=none, dialogue=cup_a, "
           "activity=idle; states must partition the space")


def test_states_that_leave_a_hole(waiter_copy):
    root = waiter_copy("scenario.toml", 'dialogue = "cup_b", activity = ["idle", "wave", "point_b"] }',
                       'dialogue = "cup_b", activity = "point_b" }')
    expect(root, "scenario.toml", line_of(root, "scenario.toml", "[states]"),
           "[states] no state covers location=wait, holding=cup, dialogue=cup_b, activity=idle (2 combinations "
           "uncovered); add a state or exclude them in [coverage]")


def test_state_that_covers_an_excluded_combination(waiter_copy):
    root = waiter_copy("scenario.toml", 'dialogue = "cup_a", activity = ["idle", "wave", "point_a"] }',
                       'dialogue = "cup_a", activity = "!none" }')
    expect(root, "scenario.toml", line_of(root, "scenario.toml", "wait_cup_for_a "),
           "[states.wait_cup_for_a] covers location=wait, holding=cup, dialogue=cup_a, activity=point_b, which [coverage] excludes")


def test_unknown_key_and_table(waiter_copy):
    root = waiter_copy("model.toml", 'features = ["holding"]\nto = { holding = "cup" }', 'feature = ["holding"]\nto = { holding = "cup" }')
    i = rule_index(root, "grasp the cup at the counter")
    expect(root, "model.toml", line_of(root, "model.toml", 'feature = ["holding"]'),
           f"[rules.{i}.feature] unknown key 'feature' for a T rule with op 'move'; did you mean 'features'?")
    root = waiter_copy("regions.toml", "[regions]", "[region]")
    expect(root, "regions.toml", line_of(root, "regions.toml", "[region]"), "[region] unknown table 'region'; did you mean 'regions'?")


def test_unknown_source_and_goal(waiter_copy):
    root = waiter_copy("model.toml", 'source = "speech"', 'source = "speach"')
    i = rule_index(root, "unasked, nobody says anything")
    expect(root, "model.toml", line_of(root, "model.toml", 'source = "speach"'),
           f"[rules.{i}.source] 'speach' is not an observation source; did you mean 'speech'?")
    root = waiter_copy("scenario.toml", 'params = { target = "table_b" }', 'params = { target = "table_c" }')
    i = rule_index(root, "drive: reach the goal, or stop short on the shortest path")
    expect(root, "model.toml", line_of(root, "model.toml", 'action = "goto_*"', after="drive: reach"),
           f"[rules.{i}.action] goal 'table_c' (action 'goto_table_b') is not a navigation node; did you mean 'table_b'?")


def test_hmm_row_that_does_not_sum_to_one(waiter_copy):
    root = waiter_copy("hmm.toml", "wave = { idle = 0.025, wave = 0.975 }", "wave = { idle = 0.025, wave = 0.9 }")
    expect(root, "hmm.toml", line_of(root, "hmm.toml", "wave = 0.9 }"),
           "[hmm.activity.transition.idle.wave] probabilities sum to 0.925, expected 1")


def test_holding_errors_name_the_key(waiter_copy):
    root = waiter_copy("holding.toml", 'held = "cup"', 'held = "cups"')
    expect(root, "holding.toml", line_of(root, "holding.toml", "held ="), "[holding.held] 'cups' is not a category of feature 'holding'; did you mean 'cup'?")
    root = waiter_copy("holding.toml", "force_sigma_n = 0.5", "force_sigma_n = -0.5")
    expect(root, "holding.toml", line_of(root, "holding.toml", "force_sigma_n ="), "[holding.force_sigma_n] -0.5 is outside [1e-09, inf] (force_sigma_n)")
    root = waiter_copy("holding.toml", "slip = 0.001", "slipp = 0.001")
    expect(root, "holding.toml", line_of(root, "holding.toml", "slipp ="), "[holding.slipp] unknown key 'slipp'; did you mean 'slip'?; expected one of "
           "['feature', 'held', 'empty', 'description', 'cup_mass_kg', 'force_sigma_n', 'tare_n', 'slip', "
           "'pickup', 'attempt_success', 'reliability', 'grasp', 'place']")
    root = waiter_copy("holding.toml", "cup_mass_kg = 0.25", "")
    expect(root, "holding.toml", line_of(root, "holding.toml", "[holding]"), "[holding.cup_mass_kg] 'cup_mass_kg' is required: the mass of what is held, in kg")
    root = waiter_copy("holding.toml", 'place = ["place"]', 'place = ["pick"]')
    expect(root, "holding.toml", line_of(root, "holding.toml", 'place = ["pick"]'), "[holding.place] program 'pick' is listed under both grasp and place")
