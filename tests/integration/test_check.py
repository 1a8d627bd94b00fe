"""``layers replay --check`` without processes: the filter's result does not depend on the
order in which messages of different processes arrive, so a recording whose inputs came in
another order is reproduced; and a changed belief or decision is reported where it diverges."""

from __future__ import annotations

import json
import random

import pytest
from hypothesis import given, settings, strategies as st

from layers.filter import node as filter_node
from layers.runtime import check
from layers.transport import codec
from layers.transport.bus import MemoryBus
from layers.transport.messages import (Activity, Belief, Clock, Decision, Executed, ForceTorque, Localization,
                                       Speech)

TICK = 50_000_000
TICKS = 24
COV = ((0.01, 0.0, 0.0), (0.0, 0.01, 0.0), (0.0, 0.0, 0.01))


def _groups(seed: int) -> list[list[tuple[str, object]]]:
    """Per tick T, what the processes publish for it: the simulator's measurements and clock, the
    speech and activity reports stamped T, and sporadic executed actions stamped T."""
    rng = random.Random(seed)
    out = []
    for k in range(1, TICKS + 1):
        t = k * TICK
        p = rng.uniform(0.2, 0.9)
        g = [("control/localization", Localization(stamp_ns=t, x_m=1.5 + 0.2 * k, y_m=2.5, yaw_rad=0.0,
                                                   covariance=COV)),
             ("control/force_torque", ForceTorque(stamp_ns=t, force_n=(0.0, 0.0, -rng.uniform(0.0, 3.0)),
                                                  torque_nm=(0.0, 0.0, 0.0), frame=filter_node.GRAVITY_FRAME)),
             ("control/speech", Speech(stamp_ns=t, utterances=("silence", "want"), probs=(1.0 - p, p))),
             ("clock", Clock(stamp_ns=t, rate=0.0))]
        if k % 3 == 0:
            q = rng.uniform(0.5, 0.95)
            g.append(("control/activity", Activity(stamp_ns=t, activities=("idle", "leave"), probs=(q, 1.0 - q))))
        else:  # the camera did not look: the recogniser's prior, every tick
            g.append(("control/activity", Activity(stamp_ns=t, activities=("idle", "leave"), probs=(0.5, 0.5),
                                                   seen=False)))
        if k % 8 == 0:
            g.append(("sequencer/executed", Executed(stamp_ns=t, action="ask_want_cup", start_ns=t - 4 * TICK,
                                                     end_ns=t, outcome="succeeded")))
        out.append(g)
    return out


def _arrival(groups, seed: int | None) -> list[tuple[str, object]]:
    """The messages in one arrival order: each tick's messages in any order (None: as published)."""
    rng = random.Random(seed)
    order = []
    for g in groups:
        g = list(g)
        if seed is not None:
            rng.shuffle(g)
        order += g
    return order


def _overtaken(groups) -> list[tuple[str, object]]:
    """What a busy subscriber may see: each speech report after the next tick's clock (Zenoh's
    higher-priority clock overtakes it in the router's queue)."""
    order, late = [], []
    for g in groups:
        order += [m for m in g if m[0] != "control/speech"] + late
        late = [m for m in g if m[0] == "control/speech"]
    return order + late


def _run(order, mode: str = "fpomdp") -> list[tuple[int, str, bytes]]:
    """Run a fresh filter on ``order``; the rows a recorder beside it would write (inputs in
    ``order``, the filter's outputs as they came)."""
    bus = MemoryBus(process="recorder")
    rows: list[tuple[int, str, bytes]] = []
    clock = {"ns": 0}

    def record(key: str, data: bytes) -> None:
        if key == "clock":
            clock["ns"] = codec.decode(data, Clock).stamp_ns
        rows.append((clock["ns"], key, bytes(data)))

    bus.subscribe_raw("**", record)
    node = filter_node.build_node("waiter", mode)
    node.start(bus.peer("filter"))
    world = bus.peer("world")
    for key, msg in order:
        world.publish(key, msg)
    node.close()
    return rows


def _beliefs(rows):
    return [codec.decode(d, Belief) for _, k, d in rows if k == "filter/belief"]


@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 2**16))
def test_the_beliefs_do_not_depend_on_the_arrival_order(seed):
    groups = _groups(seed)
    reference = _beliefs(_run(_arrival(groups, None)))
    shuffled = _beliefs(_run(_arrival(groups, seed)))
    assert [b.stamp_ns for b in reference] == [k * TICK for k in range(1, TICKS + 1)]
    assert [b.probs for b in shuffled] == [b.probs for b in reference]


@pytest.mark.parametrize("mode,overtaken", [("fpomdp", False), ("pomdp", False), ("fpomdp", True)])
def test_a_recording_whose_inputs_came_in_another_order_is_reproduced(mode, overtaken):
    groups = _groups(1)
    live = _run(_arrival(groups, 2), mode)  # what the filter saw and published
    recorder_view = _run(_overtaken(groups) if overtaken else _arrival(groups, 3), mode)
    rows = [r for r in recorder_view if not r[1].startswith("filter/")]
    rows += [r for r in live if r[1].startswith("filter/")]
    rows.sort(key=lambda r: r[0])  # by log time (stable: arrival order within a tick)
    result = check.check(rows, "robot", filter_node.build_node("waiter", mode), None)
    assert result.ok, result.format()
    assert result.compared == {"filter/features": TICKS, "filter/belief": TICKS}


def _with(rows, key: str, index: int, change):
    """``rows`` with the ``index``-th message on ``key`` replaced by ``change(message)``."""
    out, seen = [], 0
    for t, k, data in rows:
        if k == key:
            if seen == index:
                kind = Belief if key == "filter/belief" else Decision
                data = codec.encode(change(codec.decode(data, kind)))
            seen += 1
        out.append((t, k, data))
    return out


def test_a_changed_belief_is_the_divergence_reported():
    rows = _run(_arrival(_groups(4), 5))
    b = _beliefs(rows)[10]
    probs = list(b.probs)
    i = max(range(len(probs)), key=probs.__getitem__)
    j = (i + 1) % len(probs)
    probs[i], probs[j] = probs[i] - 1e-6, probs[j] + 1e-6
    bad = _with(rows, "filter/belief", 10, lambda m: Belief(stamp_ns=m.stamp_ns, states=m.states, probs=tuple(probs)))
    result = check.check(bad, "robot", filter_node.build_node("waiter"), None)
    assert not result.ok
    d = result.divergence
    assert (d.key, d.stamp_ns) == ("filter/belief", b.stamp_ns)
    assert d.max_diff == pytest.approx(1e-6, rel=1e-3)
    text = d.format()
    assert "filter/belief" in text and "largest difference: 1e-06" in text and "recorded:" in text
    assert result.compared["filter/belief"] == 10
    # below the tolerance it is not a divergence
    probs[i], probs[j] = b.probs[i] - 1e-12, b.probs[j] + 1e-12
    fine = _with(rows, "filter/belief", 10, lambda m: Belief(stamp_ns=m.stamp_ns, states=m.states, probs=tuple(probs)))
    assert check.check(fine, "robot", filter_node.build_node("waiter"), None).ok


def test_a_missing_belief_is_a_divergence():
    rows = _run(_arrival(_groups(4), 5))
    stamp = _beliefs(rows)[5].stamp_ns
    cut = [r for r in rows if not (r[1] == "filter/belief" and codec.decode(r[2], Belief).stamp_ns == stamp)]
    result = check.check(cut, "robot", filter_node.build_node("waiter"), None)
    assert (result.divergence.key, result.divergence.stamp_ns) == ("filter/belief", stamp)
    assert "the recording has 0" in result.divergence.problem
    # a recording that stops early is not one: what comes after its last belief is not compared
    early = [r for r in rows if not (r[1].startswith("filter/") and json.loads(r[2])["stamp_ns"] > stamp)]
    result = check.check(early, "robot", filter_node.build_node("waiter"), None)
    assert result.ok and result.extra == {"filter/features": TICKS - 6, "filter/belief": TICKS - 6}


def _decide(states, probs):
    """A stand-in policy: the most likely state's index decides, its probability is the value."""
    i = max(range(len(probs)), key=probs.__getitem__)
    return ("serve" if i % 2 else "wait"), float(probs[i])


def test_decisions_are_recomputed_from_the_belief_they_name():
    rows = _run(_arrival(_groups(6), 7))
    beliefs = _beliefs(rows)
    decisions = []
    for b in (beliefs[3], beliefs[12]):
        action, value = _decide(b.states, b.probs)
        decisions.append((b.stamp_ns + TICK, "reasoner/decision",
                          codec.encode(Decision(stamp_ns=b.stamp_ns, action=action, value=value,
                                                belief_stamp_ns=b.stamp_ns))))
    good = sorted(rows + decisions, key=lambda r: r[0])
    result = check.check(good, "robot", filter_node.build_node("waiter"), _decide)
    assert result.ok and result.compared["reasoner/decision"] == 2, result.format()
    bad = _with(good, "reasoner/decision", 1, lambda m: Decision(
        stamp_ns=m.stamp_ns, action=m.action, value=m.value + 1e-6, belief_stamp_ns=m.belief_stamp_ns))
    result = check.check(bad, "robot", filter_node.build_node("waiter"), _decide)
    assert result.divergence.key == "reasoner/decision" and "value differs" in result.divergence.problem
    other = _with(good, "reasoner/decision", 0, lambda m: Decision(stamp_ns=m.stamp_ns, action="fly", value=m.value,
                                                                   belief_stamp_ns=m.belief_stamp_ns))
    result = check.check(other, "robot", filter_node.build_node("waiter"), _decide)
    assert "action differs" in result.divergence.problem and "fly" in result.divergence.recorded
    orphan = _with(good, "reasoner/decision", 0, lambda m: Decision(stamp_ns=m.stamp_ns, action=m.action,
                                                                    value=m.value, belief_stamp_ns=1))
    result = check.check(orphan, "robot", filter_node.build_node("waiter"), _decide)
    assert "no recorded belief stamped 1" in result.divergence.problem
