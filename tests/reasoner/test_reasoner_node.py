"""The reasoner node on a MemoryBus with the waiter model: decide, errors, cache, policy files."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

from tests.conftest import tiger_model

from layers import kb
from layers.pomdp import policy_file, solvers
from layers.pomdp.model import fingerprint
from layers.pomdp.policy import AlphaPolicy
from layers.reasoner import node as rnode
from layers.reasoner import policy_store as ps
from layers.reasoner.controller import ControllerError
from layers.transport import codec
from layers.transport.bus import MemoryBus, QueryError, QueryFailed
from layers.transport.messages import Belief, DecideRequest, Decision
from layers.runtime import processes

WAITER = Path(__file__).resolve().parents[2] / "kb" / "waiter"


class CountingSolve:
    def __init__(self) -> None:
        self.calls: list[str] = []

    def __call__(self, model, solver, limits):
        self.calls.append(solver)
        return solvers.solve(model, solver, limits)


@pytest.fixture
def scenario(tmp_path) -> Path:
    """The waiter's kb files without its shipped policy (so that nothing is found but what a test puts)."""
    root = tmp_path / "waiter"
    root.mkdir()
    for f in WAITER.glob("*.toml"):
        shutil.copy(f, root / f.name)
    return root


@pytest.fixture
def reasoner(scenario, tmp_path):
    n = rnode.build(scenario, "fpomdp", solver="qmdp", cache=tmp_path / "cache")
    bus = MemoryBus(process="reasoner")
    n.start(bus)
    yield n, bus.peer("sequencer")
    n.close()
    bus.close()


def ask(bus, states, probs, stamp_ns=7, asked_ns=9) -> Decision:
    belief = Belief(stamp_ns=stamp_ns, states=tuple(states), probs=tuple(float(p) for p in probs))
    return bus.query("reasoner/decide", DecideRequest(stamp_ns=asked_ns, belief=belief), Decision, 1.0)


def test_decide_round_trip_answers_and_publishes_the_policys_choice(reasoner):
    n, bus = reasoner
    published = []
    bus.subscribe("reasoner/decision", Decision, published.append)
    m = n.model
    # somebody at the waiting spot wants a cup: the QMDP policy, read off its vectors here
    b = np.zeros(m.n_states)
    b[m.states.index("wait_wants")] = 1.0
    d = ask(bus, m.states, b)
    p = n.loaded.policy
    assert d.action == m.actions[p.action(b)] and d.value == pytest.approx(p.value(b))
    assert (d.stamp_ns, d.belief_stamp_ns) == (9, 7)
    assert published == [d] and n.decisions == 1 and n.source == "solved"


def test_a_malformed_belief_gets_an_error_reply_and_is_counted(reasoner):
    n, bus = reasoner
    m = n.model
    states = list(m.states)
    states[0], states[1] = states[1], states[0]
    with pytest.raises(QueryError, match="belief has the states in another order: state 0 is 'wait_nocup'"):
        ask(bus, states, np.full(m.n_states, 1 / m.n_states))
    with pytest.raises(QueryError, match="names an unknown state"):
        ask(bus, [*m.states[:-1], "moon"], np.full(m.n_states, 1 / m.n_states))
    assert n.rejected == {"has the states in another order": 1, "names an unknown state": 1}
    # not a distribution: no Belief can be built so, so the bytes are sent as they are
    raw = codec.encode(DecideRequest(stamp_ns=1, belief=Belief(stamp_ns=1, states=("a", "b"), probs=(0.5, 0.5))))
    raw = raw.replace(b"[0.5,0.5]", b"[0.5,0.7]")
    with pytest.raises(QueryFailed, match="rejected request: .*must sum to 1"):
        bus.broker.get("robot/reasoner/decide", raw)
    # the reasoner goes on
    assert ask(bus, m.states, m.initial).action
    assert n.decisions == 1


def test_a_restart_finds_the_policy_in_the_cache_and_does_not_solve(scenario, tmp_path):
    solve = CountingSolve()
    first = rnode.build(scenario, "pomdp", solver="qmdp", cache=tmp_path / "c", solve=solve)
    second = rnode.build(scenario, "pomdp", solver="qmdp", cache=tmp_path / "c", solve=solve)
    assert (first.source, second.source, solve.calls) == ("solved", "cache", ["qmdp"])
    assert second.loaded.path.name == f"{fingerprint(second.model)[:16]}-qmdp.npz"


def test_the_shipped_kb_policy_is_used_when_it_matches(scenario, tmp_path):
    model, _ = kb.compile_model(kb.load(scenario))
    ps.save(solvers.solve(model, "qmdp", solvers.Limits()).policy, scenario / "policy.npz", model, "qmdp")
    solve = CountingSolve()
    n = rnode.build(scenario, "fpomdp", solver="fib", cache=tmp_path / "c", solve=solve)
    assert n.source == "kb" and solve.calls == []


def test_the_policy_shipped_in_kb_waiter_is_the_current_models():
    """kb/waiter/policy.npz must be re-solved when the waiter's kb changes, e.g.
    ``python -m layers.reasoner.policy_store kb/waiter --solver fib --time-limit 60``."""
    shipped = WAITER / "policy.npz"
    if not shipped.is_file():
        pytest.skip("no kb/waiter/policy.npz shipped")
    model, _ = kb.compile_model(kb.load(WAITER))
    p = ps.load_checked(shipped, model, fingerprint(model), require_fingerprint=True)
    assert p.meta["solver"] in solvers.SOLVERS or p.meta["solver"] in ps.POINT_BASED


def test_a_policy_file_of_another_model_is_refused(scenario, tmp_path):
    tiger = tiger_model()
    bad = tmp_path / "tiger.npz"
    policy_file.save(solvers.solve(tiger, "qmdp", solvers.Limits()).policy, bad, model=tiger)
    with pytest.raises(ps.PolicyMismatch, match="tiger.npz: does not fit model 'waiter': .*2 entries, model 'waiter' has 28 states"):
        rnode.build(scenario, "fpomdp", policy=bad, cache=tmp_path / "c")
    model, _ = kb.compile_model(kb.load(scenario))
    stale = ps.save(solvers.solve(model, "qmdp", solvers.Limits()).policy, tmp_path / "old.npz", model, "qmdp",
                    model_fingerprint="0" * 64)
    with pytest.raises(ps.PolicyMismatch, match="old.npz: was solved for a model with fingerprint 0000000000000000"):
        rnode.build(scenario, "fpomdp", policy=stale, cache=tmp_path / "c")


def test_the_mdp_controller_solves_the_mdp_and_acts_on_the_most_likely_state(scenario, tmp_path):
    solve = CountingSolve()
    n = rnode.build(scenario, "mdp", cache=tmp_path / "c", solve=solve)
    assert solve.calls == ["mdp"] and n.controller.kind == "mls"
    m = n.model
    b = np.full(m.n_states, 0.5 / (m.n_states - 1))
    b[m.states.index("counter_wants")] = 0.5
    Q = np.zeros((m.n_actions, m.n_states))
    Q[n.loaded.policy.actions] = n.loaded.policy.vectors
    s = m.states.index("counter_wants")
    assert n.controller.decide(m.states, b).name == m.actions[int(np.argmax(Q[:, s]))]
    with pytest.raises(ControllerError, match="controller 'mdp' runs the MDP policy; --solver fib"):
        rnode.build(scenario, "mdp", solver="fib", cache=tmp_path / "c")


def test_flags_make_the_node(scenario, tmp_path):
    parser = processes.parser("reasoner")
    args = parser.parse_args(["--scenario", str(scenario), "--controller", "pomdp", "--solver", "qmdp",
                              "--time-limit", "5", "--cache", str(tmp_path / "c")])
    n = rnode.make_node(args)
    assert n.name == "reasoner" and n.controller.name == "pomdp" and n.source == "solved"
    with pytest.raises(ControllerError, match="--solver: unknown solver 'qmpd'; did you mean 'qmdp'"):
        rnode.build(scenario, "fpomdp", solver="qmpd", cache=tmp_path / "c")
    with pytest.raises(ValueError, match="nowhere: no such scenario directory"):
        rnode.build("nowhere", "fpomdp")


def test_ship_writes_the_scenarios_policy_with_the_models_fingerprint(scenario, capsys):
    assert ps.main([str(scenario), "--solver", "qmdp", "--time-limit", "5"]) == 0
    assert f"{scenario / 'policy.npz'}: 12 vectors by qmdp" in capsys.readouterr().out
    n = rnode.build(scenario, "fpomdp", solver="fib", cache=scenario / "cache")
    assert n.source == "kb" and n.loaded.solver == "qmdp"
    parser = processes.parser("reasoner")
    with pytest.raises(ControllerError, match="controller 'fsm' needs no reasoner"):
        rnode.make_node(parser.parse_args(["--scenario", str(scenario), "--controller", "fsm"]))


def test_improve_swaps_in_a_policy_guaranteed_better_and_caches_it(scenario, tmp_path):
    model, _ = kb.compile_model(kb.load(scenario))
    blind = solvers.solve(model, "blind", solvers.Limits()).policy  # a lower bound: its value is guaranteed
    limits = []

    def solve(m, solver, lim):
        limits.append(lim.stop.time_limit_s)
        if solver == "qmdp" and not limits[:-1]:
            return solvers.solve(m, "qmdp", lim)  # the startup solve: an upper bound, no guarantee
        meta = {**blind.meta, "converged": len(limits) == 4}
        return solvers.Solved(AlphaPolicy(blind.vectors, blind.actions, meta), blind.value(m.initial), None)

    n = rnode.build(scenario, "fpomdp", solver="qmdp", time_limit_s=0.5, cache=tmp_path / "c",
                    improve=True, solve=solve)
    bus = MemoryBus(process="reasoner")
    n.start(bus)
    try:
        assert n.improver.done.wait(30.0)
    finally:
        n.close()
    # rounds 1-3 after the startup solve: twice the time limit each; the first swaps (-inf before),
    # the second and third are no better; the third says it converged, so it stops
    assert limits == [0.5, 1.0, 2.0, 4.0] and n.improver.rounds_done == 3 and n.improvements == 1
    assert n.source == "improved"
    np.testing.assert_array_equal(n.loaded.policy.vectors, blind.vectors)
    b = model.initial
    assert n.controller.decide(model.states, b).value == pytest.approx(blind.value(b))
    again = rnode.build(scenario, "fpomdp", solver="qmdp", cache=tmp_path / "c")
    assert again.source == "cache" and again.loaded.policy.meta["bound"] == "lower"
    with pytest.raises(ControllerError, match="--improve: the mdp controller's policy is exact"):
        rnode.build(scenario, "mdp", cache=tmp_path / "c", improve=True)



def test_hpomdp_solves_the_scenarios_hierarchy_caches_it_and_says_the_path(scenario, tmp_path):
    """No hierarchical policy shipped (the fixture copies no .npz): the reasoner solves the
    scenario's [hierarchy] (each subtask for at most the time limit), caches it, finds it in the
    cache next time, and publishes the tasks traversed with each decision."""
    n = rnode.build(scenario, "hpomdp", time_limit_s=1.0, cache=tmp_path / "c")
    assert n.source == "solved" and n.controller.kind == "hierarchical" and n.loaded.solver == "hpomdp"
    again = rnode.build(scenario, "hpomdp", time_limit_s=1.0, cache=tmp_path / "c")
    assert again.source == "cache"
    bus = MemoryBus()
    n.start(bus.peer("reasoner"))
    try:
        m = n.model
        b = np.zeros(m.n_states)
        b[m.states.index("wait_wants")] = 1.0
        d = bus.peer("sequencer").query(rnode.DECIDE, DecideRequest(stamp_ns=0, belief=Belief(
            stamp_ns=0, states=m.states, probs=tuple(b.tolist()))), Decision, 5.0)
        assert d.path[0] == "serve" and d.action in m.actions
    finally:
        n.close()
    with pytest.raises(ControllerError, match="controller 'hpomdp' runs a hierarchical policy; --solver fib"):
        rnode.build(scenario, "hpomdp", solver="fib", cache=tmp_path / "c")
    (scenario / "hierarchy.toml").unlink()
    with pytest.raises(ControllerError, match=r"has no \[hierarchy\] table"):
        rnode.build(scenario, "hpomdp", cache=tmp_path / "d")
