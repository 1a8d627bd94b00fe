"""MemoryBus: deterministic delivery, wildcards, latching, garbage, queries, liveliness."""

from __future__ import annotations

import pytest
from hypothesis import given, settings, strategies as st

from layers.transport import codec, messages as m, registry
from layers.transport.bus import (
    DiagnosticCounters, MemoryBus, QueryError, QueryTimeout, publish_diagnostics, MAX_REASONS,
)
from layers.transport.codec import decode
from layers.transport.keyexpr import KeyExprError
from layers.transport.registry import STREAMS as ALL_STREAMS, UnknownKey

STREAMS = [s for s in ALL_STREAMS if s.reply is None]  # pub/sub streams, not the queryable


def belief(stamp_ns: int, p: float = 0.5) -> m.Belief:
    return m.Belief(stamp_ns=stamp_ns, states=("a", "b"), probs=(p, 1.0 - p))


def test_round_trip_every_stream(samples, example_key):
    with MemoryBus() as bus:
        got = []
        for s in STREAMS:
            bus.subscribe(s.pattern, s.kind, got.append)
        for s in STREAMS:
            bus.publish(example_key(s.pattern), samples[s.kind])
        assert got == [samples[s.kind] for s in STREAMS]
        assert bus.diagnostics.rejected_total == 0


def test_delivery_is_breadth_first_fifo_without_recursion():
    bus = MemoryBus()
    order = []

    def on_clock(c: m.Clock) -> None:
        order.append(("clock", c.stamp_ns))
        if c.stamp_ns < 3:
            bus.publish("clock", m.Clock(stamp_ns=c.stamp_ns + 1))  # re-entrant publish
            order.append(("published", c.stamp_ns + 1))

    bus.subscribe("clock", m.Clock, on_clock)
    bus.subscribe("clock", m.Clock, lambda c: order.append(("second", c.stamp_ns)))
    bus.publish("clock", m.Clock(stamp_ns=1))
    assert order == [
        ("clock", 1), ("published", 2), ("second", 1),  # both subscribers see 1 before 2 starts
        ("clock", 2), ("published", 3), ("second", 2),
        ("clock", 3), ("second", 3),
    ]


def test_deep_chains_do_not_recurse():
    bus = MemoryBus()
    seen = []

    def on_clock(c: m.Clock) -> None:
        seen.append(c.stamp_ns)
        if c.stamp_ns < 5000:  # deeper than Python's recursion limit
            bus.publish("clock", m.Clock(stamp_ns=c.stamp_ns + 1))

    bus.subscribe("clock", m.Clock, on_clock)
    bus.publish("clock", m.Clock(stamp_ns=0))
    assert seen == list(range(5001))


def test_wildcard_subscription_sees_every_skill():
    bus = MemoryBus()
    goals = []
    bus.subscribe("control/skill/*/goal", m.SkillGoal, goals.append)
    for skill in ("drive", "grasp"):
        bus.publish(f"control/skill/{skill}/goal", m.SkillGoal(stamp_ns=0, goal_id=skill, skill=skill))
    bus.publish("control/skill/drive/status", m.SkillStatus(stamp_ns=0, goal_id="drive", skill="drive", state="running"))
    assert [g.skill for g in goals] == ["drive", "grasp"]


def test_peers_share_the_broker_but_not_the_namespace_or_counters():
    bus = MemoryBus(namespace="r1", process="sim")
    filt = bus.peer("filter")
    other = MemoryBus(namespace="r2", process="filter", broker=bus.broker)
    got, got_other = [], []
    filt.subscribe("clock", m.Clock, got.append)
    other.subscribe("clock", m.Clock, got_other.append)
    bus.publish("clock", m.Clock(stamp_ns=7))
    assert got == [m.Clock(stamp_ns=7)] and got_other == []
    assert bus.diagnostics.published == {"clock": 1} and filt.diagnostics.received == {"clock": 1}
    assert bus.diagnostics.received == {}


def test_latched_keys_reach_late_joiners_and_others_do_not():
    bus = MemoryBus()
    bus.publish("filter/belief", belief(1, 0.1))
    bus.publish("filter/belief", belief(2, 0.2))
    bus.publish("control/speech", m.Speech(stamp_ns=1, utterances=(m.SILENCE,), probs=(1.0,)))
    late = bus.peer("late")
    beliefs, speech = [], []
    late.subscribe("filter/belief", m.Belief, beliefs.append)
    late.subscribe("control/speech", m.Speech, speech.append)
    assert beliefs == [belief(2, 0.2)] and speech == []


def test_garbage_is_counted_with_its_reason_and_the_bus_keeps_working():
    bus = MemoryBus()
    got = []
    bus.subscribe("filter/belief", m.Belief, got.append)
    bus.publish_raw("filter/belief", b"{not json")
    bus.publish_raw("filter/belief", b'{"stamp_ns":1,"states":["a","b"],"probs":[0.9,0.9]}')
    bus.publish_raw("filter/belief", b'{"stamp_ns":1,"states":["a","b"],"probs":[0.9,0.9]}')
    bus.publish("filter/belief", belief(3))
    assert got == [belief(3)]
    d = bus.diagnostics
    assert d.received == {"filter/belief": 4}
    assert d.rejected == {
        "filter/belief: Belief.$: invalid JSON": 1,
        "filter/belief: Belief.probs: must sum to 1": 2,
    }
    snap = d.snapshot(10)
    assert snap.last_rejection.startswith("filter/belief: Belief.probs: must sum to 1 (sum is 1.8")


def padded(msg: m.Message, size: int) -> bytes:
    """``msg``'s JSON grown to ``size`` bytes with whitespace before its closing brace: still
    the same valid message (JSON allows the whitespace), only longer."""
    data = codec.encode(msg)
    return data[:-1] + b" " * (size - len(data)) + b"}"


def test_a_payload_over_its_streams_bound_is_refused_unread_and_one_at_the_bound_passes():
    bus = MemoryBus()
    got = []
    bus.subscribe("control/localization", m.Localization, got.append)
    loc = m.Localization(stamp_ns=1, x_m=1.0, y_m=2.0, yaw_rad=0.0, covariance=((0.1, 0, 0), (0, 0.1, 0), (0, 0, 0.1)))
    bound = registry.stream_for("control/localization").max_bytes
    assert bound == registry.MAX_BYTES == 65536
    bus.publish_raw("control/localization", padded(loc, bound))
    bus.publish_raw("control/localization", padded(loc, bound + 1))    # the same message, one byte more
    assert got == [loc]
    assert bus.diagnostics.rejected == {"control/localization: Localization.$: payload too large": 1}
    assert bus.diagnostics.snapshot(0).last_rejection == (
        "control/localization: Localization.$: payload too large (65537 bytes > 65536, the bound of its stream)")


def test_the_largest_legal_belief_passes_and_a_larger_one_is_refused_by_its_sender():
    """A belief of n states named with 16 characters, probabilities 0.5, 0.5, 0.0 ..., is
    ``{"stamp_ns":1,"states":[`` (24 bytes), 19 n - 1 of names and commas, ``],"probs":[`` (11),
    4 n - 1 of probabilities and commas, ``]}`` (2): 35 + 23 n bytes. The bound of the belief's
    stream (256 KiB, 262144 bytes) holds n = 11396 (262143 bytes), not 11397 (262166)."""
    bus = MemoryBus()
    got = []
    bus.subscribe("filter/belief", m.Belief, got.append)

    def uniform(n: int) -> m.Belief:
        return m.Belief(stamp_ns=1, states=tuple(f"s{i:015d}" for i in range(n)), probs=(0.5, 0.5) + (0.0,) * (n - 2))

    assert registry.stream_for("filter/belief").max_bytes == registry.BELIEF_BYTES == 262144
    assert len(codec.encode(uniform(11396))) == 262143
    bus.publish("filter/belief", uniform(11396))
    assert len(got) == 1 and len(got[0].states) == 11396 and bus.diagnostics.rejected == {}
    with pytest.raises(codec.EncodeError, match=r"cannot encode: Belief\.\$: payload too large \(262166 bytes > 262144"):
        bus.publish("filter/belief", uniform(11397))


def test_callback_errors_are_counted_and_raised_when_strict_only(caplog):
    def boom(_: m.Clock) -> None:
        raise ZeroDivisionError("bug in a node")

    strict = MemoryBus()
    strict.subscribe("clock", m.Clock, boom)
    with pytest.raises(ZeroDivisionError):
        strict.publish("clock", m.Clock(stamp_ns=1))
    lenient = MemoryBus(strict=False)
    got = []
    lenient.subscribe("clock", m.Clock, boom)
    lenient.subscribe("clock", m.Clock, got.append)
    lenient.publish("clock", m.Clock(stamp_ns=1))
    assert got == [m.Clock(stamp_ns=1)]
    assert lenient.diagnostics.rejected == {"clock: callback error: ZeroDivisionError": 1}


def test_publish_checks_key_and_type():
    bus = MemoryBus()
    with pytest.raises(TypeError, match="key 'filter/belief' carries Belief, got Clock"):
        bus.publish("filter/belief", m.Clock(stamp_ns=0))
    with pytest.raises(UnknownKey, match="did you mean 'filter/belief'"):
        bus.publish("filter/beleif", belief(0))
    with pytest.raises(KeyExprError, match="has no wildcards"):
        bus.publish("control/skill/*/goal", m.SkillGoal(stamp_ns=0, goal_id="g", skill="s"))
    with pytest.raises(TypeError, match=r"key 'reasoner/decide' is a queryable: call query\(\), not publish\(\)"):
        bus.publish("reasoner/decide", m.DecideRequest(stamp_ns=0, belief=belief(0)))
    with pytest.raises(TypeError, match="is a queryable"):
        bus.publish_raw("reasoner/decide", b"{}")
    with pytest.raises(TypeError, match="key 'clock' carries Clock, not Belief"):
        bus.subscribe("clock", m.Belief, print)


def test_query_reply_and_errors():
    reasoner, sequencer = MemoryBus(process="reasoner"), None
    sequencer = reasoner.peer("sequencer")
    with pytest.raises(QueryTimeout, match=r"query 'reasoner/decide' got no reply within 0.5 s"):
        sequencer.query("reasoner/decide", m.DecideRequest(stamp_ns=1, belief=belief(1)), m.Decision, 0.5)

    def decide(req: m.DecideRequest) -> m.Decision:
        best = req.belief.states[max(range(2), key=lambda i: req.belief.probs[i])]
        return m.Decision(stamp_ns=req.stamp_ns, action=f"go_{best}", value=1.0, belief_stamp_ns=req.belief.stamp_ns)

    handle = reasoner.queryable("reasoner/decide", m.DecideRequest, decide)
    d = sequencer.query("reasoner/decide", m.DecideRequest(stamp_ns=9, belief=belief(8, 0.2)), m.Decision, 0.5)
    assert d == m.Decision(stamp_ns=9, action="go_b", value=1.0, belief_stamp_ns=8)
    assert reasoner.diagnostics.received == {"reasoner/decide": 1}
    with pytest.raises(TypeError, match="replies with Decision, not Belief"):
        sequencer.query("reasoner/decide", m.DecideRequest(stamp_ns=9, belief=belief(8)), m.Belief, 0.5)
    handle.close()
    reasoner.queryable("reasoner/decide", m.DecideRequest, lambda req: m.Clock(stamp_ns=0))
    with pytest.raises(QueryError, match="handler returned Clock, expected Decision"):
        sequencer.query("reasoner/decide", m.DecideRequest(stamp_ns=9, belief=belief(8)), m.Decision, 0.5)


def test_liveliness_tokens_appear_and_vanish_on_close():
    bus = MemoryBus(process="launcher")
    events = []
    bus.watch_alive(lambda name, alive: events.append((name, alive)))
    sim = bus.peer("sim")
    sim.declare_alive()
    assert bus.alive() == {"sim"}
    sim.close()
    assert bus.alive() == set()
    assert events == [("sim", True), ("sim", False)]
    with pytest.raises(RuntimeError, match="bus of process 'sim' is closed"):
        sim.publish("clock", m.Clock(stamp_ns=0))


def test_close_undeclares_subscriptions():
    bus = MemoryBus()
    node = bus.peer("node")
    got = []
    node.subscribe("clock", m.Clock, got.append)
    node.close()
    node.close()  # idempotent
    bus.publish("clock", m.Clock(stamp_ns=1))
    assert got == []


def test_diagnostics_publish_and_decode():
    bus = MemoryBus(process="filter")
    seen = []
    bus.subscribe_raw("diagnostics/*", lambda key, data: seen.append((key, decode(data, m.Diagnostics))))
    bus.publish_raw("filter/belief", b"x")
    publish_diagnostics(bus, 123)
    key, diag = seen[0]
    assert key == "diagnostics/filter" and diag.stamp_ns == 123
    assert diag.rejected == {} and diag.published == {"filter/belief": 1}


def test_reason_count_is_bounded():
    d = DiagnosticCounters("p")
    for i in range(MAX_REASONS + 10):
        d.count_rejected("k", f"reason {i}", "x")
    assert len(d.rejected) == MAX_REASONS + 1 and d.rejected["other"] == 10


def test_same_run_twice_gives_the_same_trace():
    def run() -> list[str]:
        bus = MemoryBus()
        trace: list[str] = []
        bus.subscribe_raw("**", lambda k, d: trace.append(f"{k}:{len(d)}"))
        bus.subscribe("clock", m.Clock, lambda c: bus.publish("filter/belief", belief(c.stamp_ns)) if c.stamp_ns % 2 else None)
        for t in range(10):
            bus.publish("clock", m.Clock(stamp_ns=t))
        return trace

    assert run() == run()
    assert len(run()) == 15


def test_a_subscription_closed_during_delivery_gets_nothing_more():
    bus = MemoryBus()
    got = []
    handles = []

    def first(c: m.Clock) -> None:
        got.append(("first", c.stamp_ns))
        handles[1].close()  # closes the second subscriber before it sees this message

    handles.append(bus.subscribe("clock", m.Clock, first))
    handles.append(bus.subscribe("clock", m.Clock, lambda c: got.append(("second", c.stamp_ns))))
    bus.publish("clock", m.Clock(stamp_ns=1))
    assert got == [("first", 1)]


def test_subscribing_inside_a_callback_sees_latched_values_after_the_current_message():
    bus = MemoryBus()
    bus.publish("filter/belief", belief(1))
    order = []

    def on_clock(c: m.Clock) -> None:
        order.append("clock")
        bus.subscribe("filter/belief", m.Belief, lambda b: order.append(f"belief {b.stamp_ns}"))
        order.append("subscribed")

    bus.subscribe("clock", m.Clock, on_clock)
    bus.subscribe("clock", m.Clock, lambda c: order.append("clock 2"))
    bus.publish("clock", m.Clock(stamp_ns=2))
    assert order == ["clock", "subscribed", "clock 2", "belief 1"]


KEYS = ["clock", "control/skill/drive/goal", "control/skill/grasp/goal", "faults/drop/x", "faults/y"]
PATTERNS = ["**", "clock", "control/skill/*/goal", "control/**", "faults/**", "faults/*"]


@settings(max_examples=50, deadline=None)
@given(st.lists(st.sampled_from(KEYS), max_size=12), st.lists(st.sampled_from(PATTERNS), min_size=1, max_size=4))
def test_each_subscriber_gets_exactly_its_matching_keys_in_publish_order(keys, patterns):
    from layers.transport import keyexpr

    bus = MemoryBus()
    seen = [[] for _ in patterns]
    for i, p in enumerate(patterns):
        bus.subscribe_raw(p, lambda key, data, i=i: seen[i].append(key))
    for n, key in enumerate(keys):
        if key == "clock":
            msg = m.Clock(stamp_ns=n)
        elif key.startswith("faults"):
            msg = m.FaultEvent(stamp_ns=n, kind="drop", target="x")
        else:
            msg = m.SkillGoal(stamp_ns=n, goal_id=str(n), skill=key.split("/")[2])
        bus.publish(key, msg)
    for i, p in enumerate(patterns):
        # clock is latched but every subscriber existed before the first publish: no replays
        assert seen[i] == [k for k in keys if keyexpr.includes(p, k)]
