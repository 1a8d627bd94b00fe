"""The waiter scenario (seed 001, VI.A) loads, compiles with its sizes, and is a sensible POMDP.

"Sensible" is checked with the underlying MDP (value iteration) state by state, and on
beliefs with a one-step lookahead over observations whose leaves are valued by QMDP:
Q(b, a) = b·R[a] + γ Σ_o P(o | b, a) max_a' b'_{a,o} · Q_MDP[a'].
(The lookahead sees the value of information only where the next decision depends on it, so
the checks are placed where it does: before picking, before driving to a table.)
"""

from __future__ import annotations

import numpy as np
import pytest

from tests.kb.kbfixtures import waiter_dir  # noqa: F401 (fixtures)
from layers.kb import compile_model, load
from layers.pomdp import cassandra, mdp
from layers.pomdp.anytime import Stop
from layers.pomdp.belief import observation_probability, update

INFO = {"ask_want_cup", "ask_where", "verify_a", "verify_b", "monitor_activity"}


@pytest.fixture(scope="module")
def waiter(waiter_dir):
    sc = load(waiter_dir)
    m, report = compile_model(sc)
    return sc, m, report


@pytest.fixture(scope="module")
def shipped(waiter_dir):
    """The alpha vectors of kb/waiter/policy.npz (tests/reasoner checks it fits the model)."""
    from layers.pomdp import policy_file

    return policy_file.load(waiter_dir / "policy.npz").vectors


@pytest.fixture(scope="module")
def Q(waiter):
    return mdp.value_iteration(waiter[1], Stop(precision=1e-8)).Q


def test_sizes(waiter):
    sc, m, report = waiter
    assert (m.n_states, m.n_actions, m.n_observations) == (28, 12, 120)
    assert report.sizes == {"states": 28, "actions": 12, "observations": 120, "rules": len(sc.rules),
                            "features": 4, "sources": 3}
    assert report.nnz == m.nnz() and 0 < report.nnz["T"] < 12 * 28 * 28
    assert len(report.rules) == len(sc.rules) and all(r.rows > 0 and r.entries > 0 for r in report.rules)
    assert all(r.line is not None for r in report.rules)
    assert sc.feature_names == ("location", "holding", "dialogue", "activity")
    assert m.discount == 0.95 and m.initial[m.states.index("wait_absent")] == 1.0
    assert "programs" in sc.reserved  # programs.toml is kept raw for layers/sequencer


def test_slices_for_the_other_layers(waiter):
    sc, _, _ = waiter
    # eq. 2: every state takes at least one category of every feature
    for f in sc.feature_names:
        assert sc.membership(f).sum(axis=1).min() >= 1
    assert {c.category for c in sc.regions.cells} == {"wait", "counter", "table_a", "table_b"}
    assert sc.regions.outside == "renormalise"
    assert {n.name for n in sc.navigation.nodes} == set(sc.feature("location").categories)
    d = sc.hmms["dialogue"]
    assert d.T.shape == (7, 4, 4) and d.O.shape == (4, 6)
    np.testing.assert_allclose(d.T.sum(axis=2), 1)
    np.testing.assert_allclose(sc.hmms["activity"].O.sum(axis=1), 1)
    assert d.utterances[d.utterance("ask_want_cup")] == "ask" and d.utterance("goto_wait") == 0
    # the HMM's arrival per 50 ms tick is the simulator's rate (an expression over [params])
    rate = sc.params["arrival_rate_per_s"]
    assert d.T[0, 0, 0] == pytest.approx(np.exp(-rate * 0.05))
    assert sc.action("goto_table_a").params["target"] == "table_a"


def test_human_behaviour_factor_for_the_simulator(waiter):
    sc, m, report = waiter
    person = next(f for f in report.transition["idle"] if f.features == ("dialogue", "activity"))
    row = person.P[m.states.index("wait_absent")].reshape(person.shape)
    p = 1 - np.exp(-sc.params["arrival_rate_per_s"] * sc.params["step_s"])
    assert sc.params["p_arrive"] == pytest.approx(p)
    assert row[0, 0] == pytest.approx(1 - p)                      # still nobody
    wants, where_a = sc.params["p_wants_cup"], sc.params["p_where_a"]
    dialogue, idle = sc.feature("dialogue"), sc.feature("activity").index("idle")
    assert row[dialogue.index("no_cup"), idle] == pytest.approx(p * (1 - wants))
    assert row[dialogue.index("cup_a"), idle] == pytest.approx(p * wants * where_a)
    # a present person: changes their mind, then may leave (as sim/people.py: leave, else change)
    row = person.P[m.states.index("wait_cup_for_a")].reshape(person.shape)
    leave, change = sc.params["p_leave"], sc.params["p_change"]
    assert row[0, 0] == pytest.approx(leave)
    assert row[dialogue.index("cup_b"), idle] == pytest.approx((1 - leave) * change * wants * (1 - where_a))


def test_drive_rows(waiter):
    sc, m, _ = waiter
    t = m.T[m.actions.index("goto_table_a"), m.states.index("counter_absent")]
    get = lambda s: t[m.states.index(s)]  # noqa: E731
    # counter -> table_b (2.38 m) -> table_a (2.5 m): stuck .05, table_b max(0, .9 - .3*2.5) = .15, goal .9
    total = 0.05 + 0.15 + 0.9
    stay = 1 - sc.params["p_arrive"]
    assert get("table_a_absent") == pytest.approx(0.9 / total * stay)
    assert get("table_b_absent") == pytest.approx(0.15 / total * stay)
    assert get("counter_absent") == pytest.approx(0.05 / total * stay)
    assert get("wait_absent") == 0.0


def test_mdp_policy_serves(waiter, Q):
    _, m, _ = waiter
    best = {s: m.actions[int(np.argmax(Q[:, i]))] for i, s in enumerate(m.states)}
    assert best["wait_wants"] == "goto_counter"
    assert best["counter_wants"] == "pick"
    assert best["counter_cup_for_a"] == "goto_table_a"
    assert best["counter_cup_for_b"] == "goto_table_b"
    assert best["table_a_cup_for_a"] == "place"
    assert best["table_b_cup_for_a"] == "goto_table_a"  # never put it on the wrong table
    assert best["table_b_cup_for_b"] == "place"
    assert all(best[f"{loc}_{h}"] != "place" for loc in ("wait", "counter", "table_a", "table_b")
               for h in ("cup_absent", "cup_nocup"))
    assert all(best[f"{loc}_{h}"] != "pick" for loc in ("wait", "counter", "table_a", "table_b")
               for h in ("absent", "nocup"))


def lookahead(m, V, b: np.ndarray) -> dict[str, float]:
    """One step ahead, every observation, with the value ``max_k V[k] . b'`` at the leaves (V: Q
    of the MDP, or a policy's alpha vectors)."""
    out = {}
    for a in range(m.n_actions):
        po = observation_probability(m, b, a)
        v = float(b @ m.R[a])
        for o in np.flatnonzero(po > 1e-12):
            v += m.discount * po[o] * float((V @ update(m, b, a, int(o))).max())
        out[m.actions[a]] = v
    return out


def belief(m, **probs: float) -> np.ndarray:
    b = np.zeros(m.n_states)
    for s, p in probs.items():
        b[m.states.index(s)] = p
    return b


def choose(m, Q, b) -> str:
    values = lookahead(m, Q, b)
    return max(values, key=values.get)


def test_asks_when_unsure_fetches_when_asked_delivers_where_asked(waiter, shipped):
    """A one-step lookahead with the shipped policy's value at the leaves (what the reasoner
    acts on; QMDP at the leaves would price information as free and prefer waiting to asking)."""
    _, m, _ = waiter
    Q = shipped
    step = lambda b, a, o: update(m, b, m.actions.index(a), m.observations.index(o))  # noqa: E731
    # at the counter, unsure whether the person wants a cup: ask rather than pick; sure: pick
    # (the robot gambles on a pick from about two to one on: from there a question is heard 0.42
    # of the time, and a person asked may walk away)
    assert choose(m, Q, belief(m, counter_wants=0.6, counter_nocup=0.4)) in INFO
    assert choose(m, Q, belief(m, counter_wants=0.97, counter_nocup=0.03)) == "pick"
    # asked at the waiting spot: fetch when the answer is "want", not when it is "no"
    unsure = belief(m, wait_wants=0.5, wait_nocup=0.5)
    assert choose(m, Q, step(unsure, "ask_want_cup", "wait-want-idle")) == "goto_counter"
    assert choose(m, Q, step(unsure, "ask_want_cup", "wait-no-idle")) not in ("goto_counter", "pick")
    # holding the cup, destination unknown: ask; told (said and pointed): drive there and put it down
    where = belief(m, wait_cup_for_a=0.5, wait_cup_for_b=0.5)
    assert choose(m, Q, where) in INFO
    for table in ("a", "b"):
        told = step(where, "ask_where", f"wait-{table}-point_{table}")
        assert choose(m, Q, told) == f"goto_table_{table}"
        there = step(told, f"goto_table_{table}", f"table_{table}-silence-idle")
        assert choose(m, Q, there) == "place"
    # said A but pointed at B (seed 001, VI.C.2): gather more information instead of guessing
    assert choose(m, Q, step(where, "ask_where", "wait-a-point_b")) in INFO


def test_cassandra_round_trip(waiter, tmp_path):
    _, m, _ = waiter
    path = tmp_path / "waiter.pomdp"
    cassandra.write(m, path)
    back = cassandra.read(path, sparse=False)
    assert (back.states, back.actions, back.observations) == (m.states, m.actions, m.observations)
    for name in ("T", "Z", "R", "initial"):
        np.testing.assert_array_equal(getattr(back, name), getattr(m, name))
    assert back.discount == m.discount
