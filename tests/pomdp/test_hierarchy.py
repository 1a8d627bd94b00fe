"""Action hierarchies and H-POMDP (seed 000, 3.1-3.4): checks, eqs. 5-7 by hand, flat equivalence,
top-down execution."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from layers.pomdp import hpomdp, solvers
from layers.pomdp.anytime import Stop
from layers.pomdp.hierarchy import HierarchyError, Task, build, flat
from layers.pomdp.model import ModelError, Pomdp
from tests.conftest import tiger_model
from tests.pomdp.test_mdp import random_model

ACTIONS = ("a", "b", "c", "d")


def expect(message: str, tasks, **kw) -> None:
    with pytest.raises(HierarchyError) as info:
        build(tasks, ACTIONS, solvers=list(solvers.SOLVERS), **kw)
    assert str(info.value) == message


def test_each_problem_is_named_by_its_key():
    ok = [Task("root", ("g1", "g2")), Task("g1", ("a", "b")), Task("g2", ("c", "d"))]
    h = build(ok, ACTIONS)
    assert h.root == "root" and h.bottom_up() == ("g1", "g2", "root")
    assert h.primitives("g1") == ("a", "b") and h.path_to("d") == ("root", "g2")
    expect("[tasks.g2.children.1] 'dd' is neither a task nor an action of the model; did you mean 'd'?",
           [Task("root", ("g1", "g2")), Task("g1", ("a", "b")), Task("g2", ("c", "dd"))])
    expect("[tasks] primitive action 'd' of the model under no task; every primitive action must be attached "
           "to at least one leaf (seed 000, 3.1)", [Task("root", ("g1", "c")), Task("g1", ("a", "b"))])
    expect("[tasks.g2.children.2] tasks form a cycle: g1 -> g2 -> g1",
           [Task("root", ("g1", "d")), Task("g1", ("a", "g2")), Task("g2", ("b", "c", "g1"))])
    expect("[tasks.a] 'a' names both a task and a primitive action of the model", [Task("a", ("b", "c", "d"))])
    expect("[tasks.g1.children.2] 'a' appears twice", [Task("root", ("g1", "c", "d")), Task("g1", ("a", "b", "a"))])
    expect("[tasks.g1.children] no children: expected the names of the actions and tasks below it",
           [Task("root", ("a", "b", "c", "d", "g1")), Task("g1", ())])
    expect("[root] 'rot' is not a task; did you mean 'root'?", ok, root="rot")
    expect("[root] tasks 'root', 'other' are nobody's child; name the root with root = \"...\"",
           ok + [Task("other", ("a",))])
    expect("[tasks.other] task 'other' is not under the root 'root'", ok + [Task("other", ("a",))], root="root")
    expect("[tasks.g1.solver] unknown solver 'sarsp'; did you mean 'sarsop'?; expected one of "
           + ", ".join(solvers.SOLVERS), [Task("root", ("g1", "g2")), Task("g1", ("a", "b"), solver="sarsp"),
                                          Task("g2", ("c", "d"))])
    expect("[precision] -1, expected a number > 0", ok, precision=-1)
    expect("[tasks] no tasks: expected at least one abstract action and its children", [])


def test_a_task_under_two_parents_is_one_subtask():
    h = build([Task("root", ("x", "y")), Task("x", ("nav", "a")), Task("y", ("nav", "b")), Task("nav", ("c", "d"))],
              ACTIONS)
    assert h.bottom_up().count("nav") == 1 and h.bottom_up()[0] == "nav"


def two_level() -> Pomdp:
    """Two states, three actions. With γ = 0.1 the immediate reward decides: in s0 'a' (+10
    against −10), in s1 'b'; 'c' earns 0. T, Z of a and b differ, so eqs. 5-7 can be read off."""
    T = np.array([[[0.9, 0.1], [0.3, 0.7]],
                  [[0.2, 0.8], [0.6, 0.4]],
                  [[0.5, 0.5], [0.5, 0.5]]])
    Z = np.array([[[0.8, 0.2], [0.3, 0.7]],
                  [[0.5, 0.5], [0.1, 0.9]],
                  [[0.5, 0.5], [0.5, 0.5]]])
    R = np.array([[10.0, -10.0], [-10.0, 10.0], [0.0, 0.0]])
    return Pomdp(("s0", "s1"), ("a", "b", "c"), ("o0", "o1"), T, Z, R, 0.1, np.array([0.5, 0.5]), name="two")


def test_eqs_5_to_7_by_hand():
    m = two_level()
    h = build([Task("root", ("c", "sub")), Task("sub", ("a", "b"))], m.actions)
    p = hpomdp.solve(m, h, hpomdp.Settings(solver="exact", stop=Stop(precision=1e-6)))
    # the child's policy at the point beliefs: a at e_s0, b at e_s1
    np.testing.assert_array_equal(p.descend("sub", np.eye(2)), [0, 1])
    sub = hpomdp.subtask_model(m, h, "root", {"sub": p.local["sub"]})
    assert sub.actions == ("c", "sub")
    # eq. 5: T(s'|s, sub) = T(s'|s, π(s)): row s0 of a, row s1 of b
    np.testing.assert_array_equal(sub.T[1], [[0.9, 0.1], [0.6, 0.4]])
    # eq. 6: O(o|s, sub) = O(o|s, π(s)), s the state observed in: row s0 of a's O, row s1 of b's
    np.testing.assert_array_equal(sub.Z[1], [[0.8, 0.2], [0.1, 0.9]])
    # eq. 7: R(s, sub) = R(s, π(s)) = 10 in both
    np.testing.assert_array_equal(sub.R[1], [10.0, 10.0])
    np.testing.assert_array_equal(sub.T[0], m.T[2])  # the primitive child keeps its rows
    # the root prefers the abstract action everywhere (10 against 0), so execution gives a or b
    assert p.decide(np.array([0.9, 0.1])) == (0, ("root", "sub"), pytest.approx(p.value(np.array([0.9, 0.1]))))
    assert p.decide(np.array([0.2, 0.8])).action == 1
    # the value of always earning 10: 10 / (1 − γ)
    assert p.value(np.array([0.5, 0.5])) == pytest.approx(10 / 0.9, abs=1e-6)
    reports = p.meta["subtasks"]
    assert [r["task"] for r in reports] == ["sub", "root"]
    assert all({"states", "reduced_states", "observations", "reduced_observations"} <= set(r) for r in reports)


def test_a_done_state_is_absorbing_and_free_in_its_subtask_only():
    m = two_level()
    h = build([Task("root", ("c", "sub")), Task("sub", ("a", "b"), done=("s1",))], m.actions, states=m.states)
    assert h.done_states("sub", m.states) == (1,) and h.done_states("root", m.states) == ()
    sub = hpomdp.subtask_model(m, h, "sub", {})
    # in the subtask, s1 is absorbing with reward 0 under every action; s0 keeps the model's rows
    np.testing.assert_array_equal(sub.T[:, 1], [[0.0, 1.0], [0.0, 1.0]])
    np.testing.assert_array_equal(sub.R[:, 1], [0.0, 0.0])
    np.testing.assert_array_equal(sub.T[:, 0], m.T[:2, 0])
    np.testing.assert_array_equal(sub.R[:, 0], m.R[:2, 0])
    np.testing.assert_array_equal(sub.Z, m.Z[:2])
    # the parent's abstract action is parameterised from the full model (eqs. 5-7), done or not
    p = hpomdp.solve(m, h, hpomdp.Settings(solver="exact", stop=Stop(precision=1e-6)))
    pi = p.descend("sub", np.eye(2))
    root = hpomdp.subtask_model(m, h, "root", {"sub": p.local["sub"]})
    np.testing.assert_array_equal(root.T[1], m.T[pi, [0, 1], :])
    np.testing.assert_array_equal(root.R[1], m.R[pi, [0, 1]])
    assert m.T[1, 1, 1] == 0.4  # the model itself is untouched


def test_done_is_checked_against_the_states():
    tasks = [Task("root", ("c", "sub")), Task("sub", ("a", "b"), done=("s?", "s1_done"))]
    with pytest.raises(HierarchyError, match=r"^\[tasks\.sub\.done\.1\] 's1_done' matches no state of the model; "
                                             r"did you mean 's1_dne'\?"):
        build(tasks, ("a", "b", "c"), states=("s0", "s1_dne"))
    with pytest.raises(HierarchyError, match=r"^\[tasks\.root\.done\] the root 'root' is never done"):
        build([Task("root", ("a", "b", "c"), done=("s0",))], ("a", "b", "c"))
    h = build(tasks, ("a", "b", "c"))   # without states the patterns are checked when solved
    m = two_level()
    with pytest.raises(ModelError, match="task 'sub' is done in 's1_done', which matches no state of model 'two'"):
        hpomdp.solve(m, h, hpomdp.Settings(solver="exact"))


@pytest.mark.parametrize("abstraction", [False, True])
def test_one_subtask_with_every_action_is_the_flat_policy(abstraction):
    for m, solver in ((tiger_model(), "fib"), (random_model(5, 4, 3, 2, 0.9), "qmdp"), (random_model(6, 3, 3, 2, 0.9), "pbvi")):
        h = flat(m.actions, solver=solver)
        h = build(list(h.tasks.values()), m.actions, abstraction=abstraction)
        lim = solvers.Limits(Stop(precision=solvers.default_precision(solver)), seed=0)
        ref = solvers.solve(m, solver, lim).policy
        hp = hpomdp.solve(m, h, hpomdp.Settings(solver=solver, start="initial"))
        B = np.random.default_rng(1).dirichlet(np.ones(m.n_states), 200)
        np.testing.assert_array_equal(hp.act(B), ref.act(B))
        np.testing.assert_allclose(hp.values(B), ref.values(B), atol=1e-9)
        assert all(d.path == ("root",) for d in map(hp.decide, B[:5]))


def random_hierarchy(m: Pomdp, rng: np.random.Generator):
    """Two or three groups of the shuffled actions under the root, one of them split once more."""
    acts = list(rng.permutation(m.actions))
    cut = sorted(rng.choice(np.arange(1, len(acts)), size=min(2, len(acts) - 1), replace=False))
    groups = [g for g in np.split(np.array(acts), cut) if len(g)]
    tasks = [Task("root", tuple(f"g{i}" for i in range(len(groups))))]
    for i, g in enumerate(groups):
        if len(g) >= 3:
            tasks.append(Task(f"g{i}", (f"g{i}x", *g[2:])))
            tasks.append(Task(f"g{i}x", tuple(g[:2])))
        else:
            tasks.append(Task(f"g{i}", tuple(g)))
    return build(tasks, m.actions)


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 10_000), nS=st.integers(2, 5), nA=st.integers(2, 6), nO=st.integers(1, 3))
def test_top_down_execution_always_ends_in_a_primitive_action(seed, nS, nA, nO):
    m = random_model(seed, nS, nA, nO, 0.9)
    rng = np.random.default_rng(seed)
    h = random_hierarchy(m, rng)
    p = hpomdp.solve(m, h, hpomdp.Settings(solver="qmdp"))
    B = rng.dirichlet(np.ones(nS) * 0.5, 50)
    a = p.act(B)
    assert a.shape == (50,) and a.dtype.kind == "i" and np.all((0 <= a) & (a < nA))
    for b, ab in zip(B, a):
        d = p.decide(b)
        assert d.action == ab and d.path[0] == "root"
        for parent, child in zip(d.path, d.path[1:]):
            assert child in h.tasks[parent].children
        assert m.actions[d.action] in h.tasks[d.path[-1]].children
