"""The two navigation rules of seed 001, section V, on a hand-built graph (hand-computed rows).

Graph (metres)::

    w(0,0) --1-- x(1,0) --1-- y(2,0) ----2---- g(4,0)
      \\                                        /
       ----5---- z(2,5) --------5.5-----------

Rules: stuck p = 0.1; reach p(g) = 0.8, phi(d) = 0.2 d; normalise.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tests.kb.kbfixtures import write_kb  # noqa: F401 (fixtures)
from layers.kb import compile_model, load
from layers.kb.navigation import shortest_path

GRAPH = """
[navigation]
feature = "location"
nodes = { w = { x = 0.0, y = 0.0 }, x = { x = 1.0, y = 0.0 }, y = { x = 2.0, y = 0.0 }, g = { x = 4.0, y = 0.0 }, z = { x = 2.0, y = 5.0 } }
edges = [
  { a = "w", b = "x" }, { a = "x", b = "y" }, { a = "y", b = "g" },
  { a = "w", b = "z", length = 5.0 }, { a = "z", b = "g", length = 5.5 },
]
"""

RULES = """
[[rules]]
matrix = "T"
action = "go_*"
features = "location"
op = "stuck"
p = 0.1

[[rules]]
matrix = "T"
action = "go_*"
features = "location"
op = "reach"
p = 0.8
phi = { k = PHI_K, power = PHI_POWER }

[[rules]]
matrix = "T"
action = "go_*"
features = "location"
op = "normalise"
"""


def scenario(states: str, features: str = 'location = ["w", "x", "y", "g", "z"]', extra_rules: str = "",
             phi_k: float = 0.2, phi_power: float = 1.0) -> str:
    return f"""
[scenario]
initial = "uniform"
[features]
{features}
[states]
{states}
[actions]
stay = {{ program = "idle" }}
go_g = {{ program = "drive", params = {{ target = "g" }} }}
go_z = {{ program = "drive", params = {{ target = "z" }} }}
[sources]
loc = {{ categories = ["w", "x", "y", "g", "z"] }}
""", RULES.replace("PHI_K", str(phi_k)).replace("PHI_POWER", str(phi_power)) + extra_rules


ONE_EACH = "\n".join(f'{c} = {{ location = "{c}" }}' for c in "wxygz")


@pytest.fixture
def build(tmp_path, write_kb):
    def make(states: str = ONE_EACH, **kw):
        head, rules = scenario(states, **kw)
        root = write_kb(tmp_path / "nav", {"scenario.toml": head, "navigation.toml": GRAPH, "model.toml": rules})
        return compile_model(load(root))

    return make


def row(m, action: str, state: str) -> dict[str, float]:
    t = m.T[m.actions.index(action), m.states.index(state)]
    return {m.states[i]: t[i] for i in range(m.n_states) if t[i] != 0}


def test_shortest_path_and_distances_to_goal(tmp_path, write_kb):
    head, rules = scenario(ONE_EACH)
    sc = load(write_kb(tmp_path / "nav", {"scenario.toml": head, "navigation.toml": GRAPH, "model.toml": rules}))
    path, d = shortest_path(sc.navigation, "w", "g")
    assert path == ["w", "x", "y", "g"]
    assert d == pytest.approx({"w": 4.0, "x": 3.0, "y": 2.0, "g": 0.0})
    assert shortest_path(sc.navigation, "z", "g")[0] == ["z", "g"]        # 5.5 < 5 + 4
    assert shortest_path(sc.navigation, "y", "z")[0] == ["y", "x", "w", "z"]  # 7 < 2 + 5.5


def test_goto_rows_by_hand(build):
    m, _ = build()
    # from w: stuck 0.1 at w; x: 0.8 - 0.2*3 = 0.2; y: 0.8 - 0.2*2 = 0.4; goal 0.8; sum 1.5
    assert row(m, "go_g", "w") == pytest.approx({"w": 0.1 / 1.5, "x": 0.2 / 1.5, "y": 0.4 / 1.5, "g": 0.8 / 1.5})
    # from x: stuck 0.1, y 0.4, goal 0.8; sum 1.3
    assert row(m, "go_g", "x") == pytest.approx({"x": 0.1 / 1.3, "y": 0.4 / 1.3, "g": 0.8 / 1.3})
    # already at the goal: reach adds p(g) to stuck's entry, normalise -> 1
    assert row(m, "go_g", "g") == pytest.approx({"g": 1.0})
    # from z the direct edge is shortest: no node in between
    assert row(m, "go_g", "z") == pytest.approx({"z": 0.1 / 0.9, "g": 0.8 / 0.9})
    # from y to z via x, w: both more than 4 m before the goal, so max(0, 0.8 - 0.2 d) = 0
    assert row(m, "go_z", "y") == pytest.approx({"y": 0.1 / 0.9, "z": 0.8 / 0.9})
    # no rule for stay: everything keeps its value
    np.testing.assert_array_equal(m.T[m.actions.index("stay")], np.eye(5))


def test_phi_power(build):
    m, _ = build(phi_k=0.05, phi_power=2.0)
    # x: 0.8 - 0.05*9 = 0.35; y: 0.8 - 0.05*4 = 0.6; sum 0.1 + 0.35 + 0.6 + 0.8 = 1.85
    assert row(m, "go_g", "w") == pytest.approx({"w": 0.1 / 1.85, "x": 0.35 / 1.85, "y": 0.6 / 1.85, "g": 0.8 / 1.85})


def test_merged_origin_averages_its_categories(build):
    states = 'wx = { location = ["w", "x"] }\n' + "\n".join(f'{c} = {{ location = "{c}" }}' for c in "ygz")
    m, report = build(states)
    # from w: w .1 | x .2, y .4, g .8 ; from x: x .1 | y .4, g .8 ; average: w .05, x .15, y .4, g .8 (sum 1.4)
    factor = report.transition["go_g"][0]
    assert factor.features == ("location",)
    np.testing.assert_allclose(factor.P[m.states.index("wx")], np.array([0.05, 0.15, 0.4, 0.8, 0.0]) / 1.4)
    assert row(m, "go_g", "wx") == pytest.approx({"wx": 0.2 / 1.4, "y": 0.4 / 1.4, "g": 0.8 / 1.4})


def test_goto_composes_with_another_feature(build):
    states = "\n".join(f'{c}_{h} = {{ location = "{c}", person = "{h}" }}' for c in "wxygz" for h in ("here", "gone"))
    leave = """
[[rules]]
matrix = "T"
from = { person = "here" }
features = ["person"]
to = { person = "gone" }
op = "move"
p = 0.25
"""
    m, _ = build(states, features='location = ["w", "x", "y", "g", "z"]\nperson = ["here", "gone"]', extra_rules=leave)
    r = row(m, "go_g", "w_here")
    assert r["g_gone"] == pytest.approx(0.8 / 1.5 * 0.25)
    assert r["y_here"] == pytest.approx(0.4 / 1.5 * 0.75)
    assert sum(r.values()) == pytest.approx(1.0)
    # a Goto changes the location, not the person: from w_gone the person stays gone
    assert set(row(m, "go_g", "w_gone")) == {"w_gone", "x_gone", "y_gone", "g_gone"}



@settings(max_examples=25, deadline=None)
@given(p_stuck=st.floats(0.0, 1.0), p_goal=st.floats(0.01, 1.0), k=st.floats(0.0, 2.0), power=st.floats(0.5, 3.0))
def test_goto_rows_are_distributions_peaked_at_the_goal(tmp_path_factory, write_kb, p_stuck, p_goal, k, power):
    head, rules = scenario(ONE_EACH, phi_k=k, phi_power=power)
    # whole lines, so that the first value written cannot be mistaken for the second's pattern
    rules = rules.replace("p = 0.1\n", f"p = {p_stuck!r}\n").replace("p = 0.8\n", f"p = {p_goal!r}\n")
    assert f"p = {p_stuck!r}\n" in rules and f"p = {p_goal!r}\n" in rules
    root = write_kb(tmp_path_factory.mktemp("nav"), {"scenario.toml": head, "navigation.toml": GRAPH, "model.toml": rules})
    m, _ = compile_model(load(root))
    for a in ("go_g", "go_z"):
        t = m.T[m.actions.index(a)]
        np.testing.assert_allclose(t.sum(axis=1), 1.0)
        assert np.all(t >= 0)
        goal = m.states.index(a[-1])
        for s in range(m.n_states):
            others = np.delete(t[s], [s, goal])
            assert np.all(others <= t[s, goal] + 1e-12)  # no node on the way beats the goal
