"""Controllers: hand-computed decisions on tiny policies, belief checks, names."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tests.conftest import tiger_model

from layers.pomdp import solvers
from layers.reasoner.controller import (
    BeliefError, Controller, ControllerError, check_belief, check_controller, make_controller,
)

STATES = ("tiger-left", "tiger-right")
ACTIONS = ("listen", "open-left", "open-right")


def alpha() -> Controller:
    # alpha_0 = (1, 1) listen; alpha_1 = (-10, 4) open-left; alpha_2 = (4, -10) open-right
    V = np.array([[1.0, 1.0], [-10.0, 4.0], [4.0, -10.0]])
    return Controller("fpomdp", STATES, ACTIONS, vectors=V, vector_actions=np.array([0, 1, 2]))


def test_alpha_vector_decision_and_value_by_hand():
    c = alpha()
    # b = (0.5, 0.5): scores 1, -3, -3 -> listen, value 1
    assert c.decide(STATES, (0.5, 0.5)) == (c.decide_array(np.array([0.5, 0.5])))
    ch = c.decide(STATES, (0.5, 0.5))
    assert (ch.action, ch.name, ch.value) == (0, "listen", 1.0)
    # b = (0.1, 0.9): scores 1, -1 + 3.6 = 2.6, 0.4 - 9 = -8.6 -> open-left, 2.6
    ch = c.decide(STATES, (0.1, 0.9))
    assert ch.name == "open-left" and ch.value == pytest.approx(2.6)


def test_ties_go_to_the_first_vector():
    V = np.array([[1.0, 0.0], [0.0, 1.0]])
    c = Controller("pomdp", STATES, ACTIONS, vectors=V, vector_actions=np.array([2, 1]))
    assert c.decide(STATES, (0.5, 0.5)).name == "open-right"


def test_mdp_controller_acts_on_the_most_likely_state():
    tiger = tiger_model()
    p = solvers.solve(tiger, "mdp", solvers.Limits()).policy
    c = make_controller("mdp", p, tiger)
    # the MDP knows where the tiger is: open the other door, value Q[open-right, left]
    ch = c.decide(STATES, (0.6, 0.4))
    Q = np.zeros((3, 2))
    Q[p.actions] = p.vectors
    assert ch.name == "open-right" and ch.value == pytest.approx(Q[2, 0])
    assert c.decide(STATES, (0.4, 0.6)).name == "open-left"


def test_pomdp_and_fpomdp_use_the_alpha_vectors():
    tiger = tiger_model()
    p = solvers.solve(tiger, "qmdp", solvers.Limits()).policy
    for name in ("pomdp", "fpomdp"):
        c = make_controller(name, p, tiger)
        b = np.array([0.3, 0.7])
        assert c.decide(STATES, b).value == pytest.approx(p.value(b))
        assert c.decide(STATES, b).action == p.action(b)


def test_controller_names_and_kinds_of_policy():
    tiger = tiger_model()
    assert check_controller("hpomdp") == "hpomdp"
    with pytest.raises(ControllerError, match="controller 'fsm' needs no reasoner"):
        check_controller("fsm")
    with pytest.raises(ControllerError, match="unknown controller 'fpomdb'; did you mean 'fpomdp'"):
        check_controller("fpomdb")
    fib = solvers.solve(tiger, "qmdp", solvers.Limits()).policy
    with pytest.raises(ControllerError, match="controller 'mdp' needs the MDP's Q-values .* solver 'qmdp'"):
        make_controller("mdp", fib, tiger)
    with pytest.raises(ControllerError, match="give alpha vectors, Q or a hierarchical policy"):
        Controller("x", STATES, ACTIONS)


@pytest.mark.parametrize("states, probs, match", [
    (("tiger-right", "tiger-left"), (0.5, 0.5), "belief has the states in another order: state 0 is 'tiger-right'"),
    (("tiger-left", "tiger-rihgt"), (0.5, 0.5), "'tiger-rihgt' is not a state of the model; did you mean 'tiger-right'"),
    (("tiger-left",), (1.0,), "belief has the wrong states: 1 states, the model has 2"),
    (STATES, (0.5, 0.6), "belief is not a distribution: probabilities sum to 1.1"),
    (STATES, (1.5, -0.5), "probability of 'tiger-right' is -0.5 < 0"),
    (STATES, (float("nan"), 1.0), "probability of 'tiger-left' is not finite"),
    (STATES, (1.0,), "1 probabilities for 2 states"),
])
def test_a_malformed_belief_is_refused_with_the_first_problem(states, probs, match):
    with pytest.raises(BeliefError, match=match):
        alpha().decide(states, probs)


@settings(max_examples=50, deadline=None)
@given(st.lists(st.floats(0.0, 1.0), min_size=2, max_size=2).filter(lambda x: sum(x) > 1e-3))
def test_the_decision_maximises_alpha_dot_b(raw):
    b = np.array(raw) / sum(raw)
    c = alpha()
    ch = c.decide_array(check_belief(STATES, STATES, b))
    V = np.array([[1.0, 1.0], [-10.0, 4.0], [4.0, -10.0]])
    assert ch.value == pytest.approx((V @ b).max()) and ch.value == pytest.approx(V[ch.action] @ b)


def test_hpomdp_decides_top_down_and_says_the_tasks_it_went_through():
    """The hierarchical policy's primitive action at b, the root's value, and the abstract tasks
    traversed (root first) in ``Choice.path``; each kind of policy only with its controller."""
    from layers.pomdp import hpomdp
    from layers.pomdp.hierarchy import Task, build
    from tests.pomdp.test_mdp import random_model

    m = random_model(2, 4, 4, 2, 0.9)
    h = build([Task("root", ("g", m.actions[3])), Task("g", ("h", m.actions[2])), Task("h", m.actions[:2])], m.actions)
    p = hpomdp.solve(m, h, hpomdp.Settings(solver="qmdp"))
    c = make_controller("hpomdp", p, m)
    for b in np.random.default_rng(1).dirichlet(np.ones(m.n_states), 50):
        choice = c.decide(m.states, b)
        a, path, value = p.decide(b)
        assert (choice.action, choice.name, choice.path, choice.value) == (a, m.actions[a], path, value)
        assert path[0] == "root" and (m.actions[a] in m.actions[:2]) == (path[-1:] == ("h",))
    with pytest.raises(ControllerError, match="controller 'hpomdp' needs a hierarchical policy"):
        make_controller("hpomdp", p.local["root"].policy, m)
    with pytest.raises(ControllerError, match="controller 'fpomdp' needs a flat policy"):
        make_controller("fpomdp", p, m)
