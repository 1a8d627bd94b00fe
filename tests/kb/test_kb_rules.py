"""Rule compilation on a small model: wildcard scoping, per-feature factors, merged states, ops.

The small scenario (tests/kb/conftest.py): f1 in {a, b}, f2 in {x, y}; states ax, bx and the
merged y = {a, b} x {y}; actions act1, act2; sources s1 {u, v}, s2 {m, n, o}.
"""

from __future__ import annotations

import numpy as np
import pytest

from tests.kb.kbfixtures import small, small_text  # noqa: F401 (fixtures)
from layers.kb import KbError, compile_model, load

S = ("ax", "bx", "y")


def T(m, a):
    return m.T[m.actions.index(a)]


def rule(matrix="T", **kw) -> str:
    body = "\n".join(f"{k} = {v}" for k, v in kw.items())
    return f'[[rules]]\nmatrix = "{matrix}"\n{body}\n'


def test_no_rules_everything_stays_and_sensors_are_uninformative(small):
    m, report = compile_model(load(small("rules = []\n")))
    for a in m.actions:
        np.testing.assert_array_equal(T(m, a), np.eye(3))
    np.testing.assert_allclose(m.Z, 1 / 6)
    assert m.observations == ("u-m", "u-n", "u-o", "v-m", "v-n", "v-o")
    np.testing.assert_array_equal(m.R, 0)
    assert report.sizes["states"] == 3 and report.rules == ()


def test_row_scope(small):
    # one origin state, every target: only that row of act1 changes
    m, report = compile_model(load(small(rule(action='"act1"', **{"from": '"ax"'}, features='"f1"', to='{ f1 = "b" }', op='"move"', p=0.5))))
    np.testing.assert_allclose(T(m, "act1"), [[0.5, 0.5, 0], [0, 1, 0], [0, 0, 1]])
    np.testing.assert_array_equal(T(m, "act2"), np.eye(3))
    assert (report.rules[0].actions, report.rules[0].rows) == (1, 1)


def test_column_scope_then_normalise(small):
    # every origin, one target column (f1 = b) of act2 set to 0, then rows renormalised
    rules = rule(action='"act2"', features='"f1"', to='{ f1 = "b" }', op='"set"', value=0.0)
    rules += rule(action='"act2"', features='"f1"', op='"add"', to='{ f1 = "a" }', value=0.5)
    rules += rule(action='"act2"', features='"f1"', op='"normalise"')
    m, report = compile_model(load(small(rules)))
    # ax: a = 1 + 0.5 -> 1; bx: b = 0, a = 0.5 -> 1; y (f1 split 1/2, 1/2): b = 0, a = 1/2 + 1/2 -> 1
    np.testing.assert_allclose(T(m, "act2"), [[1, 0, 0], [1, 0, 0], [0, 0, 1]])
    assert report.rules[0].rows == 3 and report.rules[0].entries == 3  # one column of three rows


def test_matrix_and_model_scope_compose_per_feature(small):
    # act1 whole matrix on f1; the whole model (both actions) on f2
    rules = rule(action='"act1"', features='"f1"', to='{ f1 = "b" }', op='"move"', p=0.5)
    rules += rule(action='"*"', features='"f2"', to='{ f2 = "y" }', op='"move"', p=0.2)
    m, report = compile_model(load(small(rules)))
    # ax under act1: f1 -> a .5, b .5; f2 -> x .8, y .2: ax .4, bx .4, y .2 (y merges a and b)
    np.testing.assert_allclose(T(m, "act1")[0], [0.4, 0.4, 0.2])
    # act2 only moves f2
    np.testing.assert_allclose(T(m, "act2"), [[0.8, 0, 0.2], [0, 0.8, 0.2], [0, 0, 1]])
    assert [(r.actions, r.rows) for r in report.rules] == [(1, 3), (2, 6)]
    groups = {f.features for f in report.transition["act1"]}
    assert groups == {("f1",), ("f2",)}


def test_merged_origin_splits_uniformly_and_keep(small):
    # from the merged state y back to f2 = x: f1 is uniform over the origin's {a, b}
    rules = rule(**{"from": '"y"'}, features='["f1", "f2"]', to='{ f1 = "=", f2 = "x" }', op='"move"', p=1.0)
    m, _ = compile_model(load(small(rules)))
    np.testing.assert_allclose(T(m, "act1")[2], [0.5, 0.5, 0.0])
    # '=' on a single-category origin keeps it
    rules = rule(**{"from": '"bx"'}, features='["f1", "f2"]', to='{ f1 = "=", f2 = "y" }', op='"move"', p=0.3)
    m, _ = compile_model(load(small(rules)))
    np.testing.assert_allclose(T(m, "act2")[1], [0.0, 0.7, 0.3])


def test_state_pattern_lies_within(small):
    # { f1 = "a" } matches ax only: the merged y (f1 in {a, b}) is not within it
    rules = rule(**{"from": '{ f1 = "a" }'}, features='"f2"', to='{ f2 = "y" }', op='"move"', p=1.0)
    m, report = compile_model(load(small(rules)))
    assert report.rules[0].rows == 2  # ax under 2 actions
    np.testing.assert_allclose(T(m, "act1"), [[0, 0, 1], [0, 1, 0], [0, 0, 1]])


def test_scale_and_copy(small):
    rules = rule(action='"act1"', features='"f2"', to='{ f2 = "y" }', op='"move"', p=0.5)
    rules += rule(action='"act1"', features='"f2"', to='{ f2 = "y" }', op='"scale"', factor=0.5)
    rules += rule(action='"act1"', features='"f2"', op='"normalise"')
    rules += rule(action='"act2"', features='"f2"', op='"copy"', from_action='"act1"')
    rules += rule("R", action='"act1"', op='"set"', value=-2.0)
    rules += rule("R", action='"act1"', state='"y"', op='"scale"', factor=3)
    rules += rule("R", action='"act2"', op='"copy"', from_action='"act1"', from_state='"y"')
    m, _ = compile_model(load(small(rules)))
    # ax: x .5, y .25 -> normalised x 2/3, y 1/3
    np.testing.assert_allclose(T(m, "act1")[0], [2 / 3, 0, 1 / 3])
    np.testing.assert_allclose(T(m, "act2"), T(m, "act1"))
    np.testing.assert_allclose(m.R, [[-2, -2, -6], [-6, -6, -6]])


def test_observation_sources_are_independent(small):
    rules = rule("O", state='"ax"', source='"s1"', obs='"u"', op='"move"', p=0.8)
    rules += rule("O", action='"act2"', source='"s2"', obs='["m", "n"]', op='"move"', p=0.6)
    m, report = compile_model(load(small(rules)))
    s1 = np.array([0.9, 0.1])                 # 0.2 * 1/2 + 0.8
    s2 = np.array([0.6 / 2 + 0.4 / 3, 0.6 / 2 + 0.4 / 3, 0.4 / 3])  # 0.4 * uniform + 0.6 split over m, n
    np.testing.assert_allclose(m.Z[m.actions.index("act2"), 0], np.outer(s1, s2).ravel())
    np.testing.assert_allclose(m.Z[m.actions.index("act1"), 0], np.outer(s1, np.full(3, 1 / 3)).ravel())
    np.testing.assert_allclose(report.observation["act1"]["s1"][1], [0.5, 0.5])


def test_row_that_does_not_sum_to_one_names_action_state_and_rules(small):
    rules = rule(name='"too much"', action='"act1"', features='"f1"', to='{ f1 = "b" }', op='"set"', value=0.5)
    with pytest.raises(KbError, match=r"model\.toml:\d+: \[rules\.0\] T row for action 'act1', state 'ax' "
                                      r"\(features \['f1'\]\) sums to 1\.5, expected 1 \(touched by rules\.0 'too much'\)"):
        compile_model(load(small(rules)))


def test_mass_on_an_excluded_combination_is_an_error(small, small_text):
    scenario = small_text.replace('y = { f1 = ["a", "b"], f2 = "y" }', 'y = { f1 = "a", f2 = "y" }')
    scenario += '\n[coverage]\nexclude = [{ f1 = "b", f2 = "y" }]\n'
    rules = rule(action='"act1"', **{"from": '"bx"'}, features='"f2"', to='{ f2 = "y" }', op='"move"', p=0.5)
    with pytest.raises(KbError, match=r"T row for action 'act1', state 'bx' sums to 0\.5, expected 1: 0\.5 goes to "
                                      r"combinations no state covers \(most: f1=b, f2=y\) \(touched by rules\.0\)"):
        compile_model(load(small(rules, scenario=scenario)))


def test_overlapping_feature_groups_are_an_error(small):
    rules = rule(features='"f1"', op='"normalise"') + rule(features='["f1", "f2"]', op='"normalise"')
    with pytest.raises(KbError, match=r"\[rules\.1\.features\] features \['f1', 'f2'\] overlap \['f1'\] of rules\.0 "
                                      r"for action 'act1'"):
        compile_model(load(small(rules)))


def test_normalising_a_zero_row(small):
    rules = rule(features='"f1"', op='"set"', value=0.0) + rule(features='"f1"', op='"normalise"')
    with pytest.raises(KbError, match=r"\[rules\.1\.op\] cannot normalise: T row for action 'act1', state 'ax' sums to 0"):
        compile_model(load(small(rules)))


def test_params_by_name(small):
    rules = "[params]\nleave = 0.25\n" + rule(features='"f2"', to='{ f2 = "y" }', op='"move"', p='"leave"')
    m, _ = compile_model(load(small(rules)))
    np.testing.assert_allclose(T(m, "act1")[0], [0.75, 0, 0.25])
    with pytest.raises(KbError, match=r"\[rules\.0\.p\] 'leve' names unknown parameter 'leve'; did you mean 'leave'\?"):
        load(small(rules.replace('p = "leave"', 'p = "leve"')))


def test_set_values_and_negated_action_pattern(small):
    rules = rule("O", action='"!act1"', source='"s2"', op='"set"', values='{ m = 0.5, n = "0.25 * 2", o = 0.0 }')
    rules += rule(action='"!act2"', features='"f2"', op='"set"', values='{ x = 0.0, y = 1.0 }')
    m, _ = compile_model(load(small(rules)))
    np.testing.assert_allclose(m.Z[m.actions.index("act2"), 0], np.outer([0.5, 0.5], [0.5, 0.5, 0.0]).ravel())
    np.testing.assert_allclose(T(m, "act1"), [[0, 0, 1], [0, 0, 1], [0, 0, 1]])
    np.testing.assert_array_equal(T(m, "act2"), np.eye(3))
    bad = rule(features='["f1", "f2"]', op='"set"', values='{ x = 1.0 }')
    with pytest.raises(KbError, match=r"\[rules\.0\.values\] values = \{\.\.\.\} needs a rule over one feature"):
        load(small(bad))


def test_copy_joins_singleton_groups(small):
    # act1 moves f1 and f2 separately; act2 copies both as one joint group
    rules = rule(action='"act1"', features='"f1"', to='{ f1 = "b" }', op='"move"', p=0.5)
    rules += rule(action='"act1"', features='"f2"', to='{ f2 = "y" }', op='"move"', p=0.5)
    rules += rule(action='"act2"', features='["f1", "f2"]', op='"copy"', from_action='"act1"')
    m, _ = compile_model(load(small(rules)))
    np.testing.assert_allclose(T(m, "act2"), T(m, "act1"))
    np.testing.assert_allclose(T(m, "act1")[0], [0.25, 0.25, 0.5])


def test_unknown_table_is_kept_raw_with_a_warning(small, caplog):
    root = small("rules = []\n", **{"extra.toml": "[experiment]\nduration_s = 1800\n"})
    with caplog.at_level("WARNING", logger="layers.kb.loader"):
        sc = load(root)
    assert sc.reserved["experiment"]["duration_s"] == 1800
    assert "table [experiment] is not part of the kb format" in caplog.text
