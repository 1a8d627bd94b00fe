"""ZenohBus over a real router on the loopback (in-process router session, free ports)."""

from __future__ import annotations

import argparse
import json
import logging
import threading
import time

import pytest
import zenoh

from layers.transport import codec, messages as m
from layers.transport.bus import QueryError, QueryTimeout
from layers.transport.registry import MAX_BYTES, STREAMS as ALL_STREAMS
from layers.transport.zenoh_bus import (
    ConfigError, SessionError, ZenohBus, add_arguments, free_port, is_loopback, open_bus, open_router, run_router,
    wait_for, zenoh_config,
)

STREAMS = [s for s in ALL_STREAMS if s.reply is None]  # pub/sub streams, not the queryable

BELIEF = m.Belief(stamp_ns=1, states=("a", "b"), probs=(0.25, 0.75))


@pytest.fixture
def endpoint():
    ep = f"tcp/127.0.0.1:{free_port()}"
    router = open_router([ep])
    try:
        yield ep
    finally:
        router.close()


@pytest.fixture
def buses(endpoint):
    opened = []
    try:
        opened.append(ZenohBus("alpha", namespace="t", connect=[endpoint]))
        opened.append(ZenohBus("beta", namespace="t", connect=[endpoint]))
        yield opened
    finally:
        for bus in opened:
            bus.close()


def settle(pub: ZenohBus, sub: ZenohBus) -> None:
    """Wait until ``sub``'s subscriptions are routed: publish a probe until it arrives."""
    seen = []
    handle = sub.subscribe("faults/probe", m.FaultEvent, seen.append)
    probe = m.FaultEvent(stamp_ns=0, kind="probe", target="none")
    assert wait_for(lambda: pub.publish("faults/probe", probe) or bool(seen), timeout_s=5.0, poll_s=0.02)
    handle.close()


def test_round_trip_every_type(buses, samples, example_key):
    a, b = buses
    got: dict[type, list] = {s.kind: [] for s in STREAMS}
    for s in STREAMS:
        b.subscribe(s.pattern, s.kind, got[s.kind].append)
    settle(a, b)
    for s in STREAMS:
        a.publish(example_key(s.pattern), samples[s.kind])
    assert wait_for(lambda: all(got[s.kind] for s in STREAMS))
    for s in STREAMS:
        assert samples[s.kind] in got[s.kind]
    assert b.diagnostics.rejected_total == 0
    diag = b.diagnostics.snapshot(0)
    assert diag.latency_samples >= len(STREAMS) and diag.latency_max_ns > 0


def test_garbage_is_rejected_with_reason_and_subscriber_keeps_working(buses):
    a, b = buses
    got = []
    b.subscribe("control/speech", m.Speech, got.append)
    settle(a, b)
    a.publish_raw("control/speech", b'{"stamp_ns":1,"utterances":["tea"],"probs":[1.0]}')
    a.publish_raw("control/speech", b"\x00garbage")
    good = m.Speech(stamp_ns=2, utterances=("tea", m.SILENCE), probs=(0.5, 0.5))
    a.publish("control/speech", good)
    assert wait_for(lambda: got == [good] and b.diagnostics.rejected_total == 2)
    assert b.diagnostics.rejected == {
        "control/speech: Speech.utterances: must include 'silence'": 1,
        "control/speech: Speech.$: invalid JSON": 1,
    }


def test_a_payload_over_its_bound_is_refused_unread_by_a_zenoh_subscriber(buses, samples):
    """The bound is checked where ZenohBus hands a payload to a typed subscriber, as on MemoryBus
    (on a reliable stream, so that the oversized payload surely arrives)."""
    a, b = buses
    got = []
    b.subscribe("reasoner/decision", m.Decision, got.append)
    settle(a, b)
    good = samples[m.Decision]
    data = codec.encode(good)
    a.publish_raw("reasoner/decision", data[:-1] + b" " * (MAX_BYTES + 1 - len(data)) + b"}")
    a.publish("reasoner/decision", good)
    assert wait_for(lambda: got == [good] and b.diagnostics.rejected_total == 1)
    assert b.diagnostics.rejected == {"reasoner/decision: Decision.$: payload too large": 1}


def test_query_reply_timeout_and_error(buses):
    a, b = buses
    request = m.DecideRequest(stamp_ns=5, belief=BELIEF)
    with pytest.raises(QueryTimeout, match=r"query 'reasoner/decide' got no reply within 0.2 s"):
        a.query("reasoner/decide", request, m.Decision, timeout_s=0.2)
    handle = b.queryable(
        "reasoner/decide", m.DecideRequest,
        lambda r: m.Decision(stamp_ns=r.stamp_ns, action="serve", value=2.0, belief_stamp_ns=r.belief.stamp_ns),
    )
    assert wait_for(lambda: _try_query(a, request) is not None)
    assert a.query("reasoner/decide", request, m.Decision, 2.0) == m.Decision(
        stamp_ns=5, action="serve", value=2.0, belief_stamp_ns=1)
    handle.close()

    def broken(_: m.DecideRequest) -> m.Decision:
        raise RuntimeError("policy file missing")

    b.queryable("reasoner/decide", m.DecideRequest, broken)
    assert wait_for(lambda: _query_error(a, request) is not None)
    assert "queryable failed: RuntimeError: policy file missing" in _query_error(a, request)


def _try_query(bus, request):
    try:
        return bus.query("reasoner/decide", request, m.Decision, 0.5)
    except QueryTimeout:
        return None


def _query_error(bus, request):
    try:
        bus.query("reasoner/decide", request, m.Decision, 0.5)
    except QueryError as e:
        return str(e)
    except QueryTimeout:
        return None
    return None


def test_callback_may_query_its_own_process(buses):
    a, b = buses
    b.queryable("reasoner/decide", m.DecideRequest,
                lambda r: m.Decision(stamp_ns=r.stamp_ns, action="x", value=0.0, belief_stamp_ns=0))
    decisions = []
    b.subscribe("filter/belief", m.Belief,
                lambda bel: decisions.append(b.query("reasoner/decide", m.DecideRequest(stamp_ns=9, belief=bel), m.Decision, 1.0)))
    settle(a, b)
    a.publish("filter/belief", BELIEF)
    assert wait_for(lambda: len(decisions) == 1)
    assert decisions[0].action == "x"


def test_callbacks_never_run_concurrently(buses):
    a, b = buses
    active, overlaps, count = [0], [0], [0]
    lock = threading.Lock()

    def slow(_: m.Message) -> None:
        with lock:
            active[0] += 1
            overlaps[0] = max(overlaps[0], active[0])
        threading.Event().wait(0.002)
        with lock:
            active[0] -= 1
            count[0] += 1

    b.subscribe("control/localization", m.Localization, slow)
    b.subscribe("control/force_torque", m.ForceTorque, slow)
    settle(a, b)
    cov = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))
    for i in range(20):
        a.publish("control/localization", m.Localization(stamp_ns=i, x_m=0, y_m=0, yaw_rad=0, covariance=cov))
        a.publish("control/force_torque", m.ForceTorque(stamp_ns=i, force_n=(0, 0, 0), torque_nm=(0, 0, 0)))
    assert wait_for(lambda: count[0] == 40)
    assert overlaps[0] == 1


@pytest.mark.parametrize("ordered", [True, False])
def test_messages_on_different_keys_are_delivered_in_the_order_published(endpoint, ordered):
    """One publisher, one priority, two keys, two subscriptions: the ordered bus delivers in the
    published order (zenoh-python alone runs each subscription on its own thread, and does not)."""
    a = ZenohBus("alpha", namespace="t", connect=[endpoint])
    b = ZenohBus("beta", namespace="t", connect=[endpoint], ordered=ordered)
    try:
        seen: list[tuple[str, int]] = []
        b.subscribe("sim/truth/utterance", m.TruthUtterance, lambda u: seen.append(("u", u.stamp_ns)))
        b.subscribe("sim/truth/robot_pose", m.TruthRobotPose, lambda p: seen.append(("p", p.stamp_ns)))
        settle(a, b)
        sent = []
        for i in range(1, 401):
            a.publish("sim/truth/utterance", m.TruthUtterance(stamp_ns=i, human="person", utterance="yes"))
            a.publish("sim/truth/robot_pose", m.TruthRobotPose(stamp_ns=i, x_m=0.0, y_m=0.0, yaw_rad=0.0))
            sent += [("u", i), ("p", i)]
        assert wait_for(lambda: len(seen) == len(sent), 10.0)
        if ordered:
            assert seen == sent
        else:
            assert sorted(seen) == sorted(sent)  # all there; the order is the threads' (often not sent)
    finally:
        b.close()
        a.close()


def test_late_joiner_receives_latched_belief(endpoint):
    with ZenohBus("filter", namespace="t", connect=[endpoint]) as filt, \
            ZenohBus("witness", namespace="t", connect=[endpoint]) as witness:
        seen = []
        witness.subscribe("filter/belief", m.Belief, seen.append)
        witness.subscribe("control/activity", m.Activity, seen.append)
        settle(filt, witness)
        filt.publish("filter/belief", m.Belief(stamp_ns=1, states=("a", "b"), probs=(1.0, 0.0)))
        filt.publish("filter/belief", BELIEF)
        filt.publish("control/activity", m.Activity(stamp_ns=1, activities=("idle",), probs=(1.0,)))
        # once the witness has all three, none is still in flight to a subscriber declared later
        assert wait_for(lambda: len(seen) == 3)
        with ZenohBus("late", namespace="t", connect=[endpoint]) as late:
            beliefs, activities = [], []
            late.subscribe("filter/belief", m.Belief, beliefs.append)
            late.subscribe("control/activity", m.Activity, activities.append)
            assert wait_for(lambda: bool(beliefs))
            assert beliefs == [BELIEF] and activities == []  # only the last, and only latched keys


def test_wildcard_late_joiner_gets_every_latched_key_once(endpoint):
    with ZenohBus("sim", namespace="t", connect=[endpoint]) as sim:
        sim.publish("clock", m.Clock(stamp_ns=5))
        sim.publish("sequencer/status", m.SequencerStatus(stamp_ns=5, program="", node_path=(), state="idle"))
        own = []
        sim.subscribe_raw("**", lambda key, data: own.append(key))
        assert own == ["clock", "sequencer/status"]  # this bus's own values, delivered at once
        with ZenohBus("late", namespace="t", connect=[endpoint]) as late:
            keys = []
            late.subscribe_raw("**", lambda key, data: keys.append(key))
            assert wait_for(lambda: len(keys) == 2)
            assert sorted(keys) == ["clock", "sequencer/status"]
            sim.publish("clock", m.Clock(stamp_ns=6))
            assert wait_for(lambda: len(keys) == 3)
            assert keys.count("clock") == 2


def test_liveliness_token_visible_and_gone_after_close(endpoint):
    with ZenohBus("launcher", namespace="t", connect=[endpoint]) as watcher:
        events = []
        watcher.watch_alive(lambda name, alive: events.append((name, alive)))
        sim = ZenohBus("sim", namespace="t", connect=[endpoint])
        try:
            sim.declare_alive()
            assert wait_for(lambda: watcher.alive() == {"sim"})
        finally:
            sim.close()
        assert wait_for(lambda: watcher.alive() == set())
        assert wait_for(lambda: events == [("sim", True), ("sim", False)])


def test_namespaces_are_isolated(endpoint):
    with ZenohBus("a", namespace="r1", connect=[endpoint]) as a, \
            ZenohBus("b", namespace="r2", connect=[endpoint]) as b, \
            ZenohBus("c", namespace="r1", connect=[endpoint]) as c:
        in_b, in_c = [], []
        b.subscribe("clock", m.Clock, in_b.append)
        c.subscribe("clock", m.Clock, in_c.append)
        settle(a, c)
        a.publish("clock", m.Clock(stamp_ns=3))
        assert wait_for(lambda: m.Clock(stamp_ns=3) in in_c)
        assert in_b == []


def test_closed_bus_refuses_work(endpoint):
    bus = ZenohBus("x", connect=[endpoint])
    bus.close()
    bus.close()
    with pytest.raises(RuntimeError, match="bus of process 'x' is closed"):
        bus.publish("clock", m.Clock(stamp_ns=0))


# -- configuration ------------------------------------------------------------------------------


def _get(config: zenoh.Config, key: str):
    return json.loads(config.get_json(key))


@pytest.mark.parametrize(
    "mode, listen, connect",
    [
        ("client", [], ["tcp/127.0.0.1:7447"]),
        ("peer", ["tcp/127.0.0.1:0"], ["tcp/127.0.0.1:7447"]),
        ("router", ["tcp/127.0.0.1:7447"], []),
    ],
)
def test_defaults_are_loopback_without_multicast(mode, listen, connect):
    c = zenoh_config(mode)
    assert _get(c, "mode") == mode
    assert _get(c, "listen/endpoints") == listen and _get(c, "connect/endpoints") == connect
    assert _get(c, "scouting/multicast/enabled") is False
    assert all(is_loopback(e) for e in listen + connect)


def test_config_file_is_read_then_overridden(tmp_path):
    path = tmp_path / "z.json5"
    path.write_text('{ mode: "peer", connect: { endpoints: ["tcp/127.0.0.1:9999"] },'
                    ' scouting: { multicast: { enabled: true } } }')
    c = zenoh_config(config_file=path)
    assert _get(c, "mode") == "peer" and _get(c, "connect/endpoints") == ["tcp/127.0.0.1:9999"]
    assert _get(c, "listen/endpoints") == ["tcp/127.0.0.1:0"]  # not Zenoh's every-interface default
    assert _get(c, "scouting/multicast/enabled") is False  # forced off whatever the file says
    c = zenoh_config("client", connect=["tcp/127.0.0.1:1234"], config_file=path)
    assert _get(c, "mode") == "client" and _get(c, "connect/endpoints") == ["tcp/127.0.0.1:1234"]


def test_config_errors(tmp_path, caplog):
    with pytest.raises(ConfigError, match=r"--zenoh-config: file '.*nope.json5' does not exist"):
        zenoh_config(config_file=tmp_path / "nope.json5")
    bad = tmp_path / "bad.json5"
    bad.write_text("{ nonsense_key: 3 }")
    with pytest.raises(ConfigError, match=r"bad.json5: not a valid Zenoh configuration: unknown field `nonsense_key`"):
        zenoh_config(config_file=bad)
    with pytest.raises(ConfigError, match="mode: 'server' is not one of"):
        zenoh_config("server")
    with pytest.raises(ConfigError, match=r"connect: endpoint '127.0.0.1:7447' is not of the form"):
        zenoh_config(connect=["127.0.0.1:7447"])
    with caplog.at_level(logging.WARNING):
        zenoh_config(connect=["tcp/192.0.2.1:7447"])
    assert "not on the loopback interface" in caplog.text


def test_loopback_detection():
    assert is_loopback("tcp/127.0.0.1:7447") and is_loopback("tcp/[::1]:7447") and is_loopback("udp/localhost:1")
    assert not is_loopback("tcp/0.0.0.0:7447") and not is_loopback("tcp/[::]:7447") and not is_loopback("tcp/10.0.0.1:1")


def test_cli_flags_open_a_bus(endpoint):
    parser = argparse.ArgumentParser()
    add_arguments(parser)
    args = parser.parse_args(["--connect", endpoint, "--namespace", "lab/r2"])
    with open_bus(args, "sim") as bus:
        assert bus.namespace == "lab/r2" and bus.process == "sim"


def test_recorder_over_zenoh_writes_every_stream(buses, samples, example_key, tmp_path):
    from mcap.reader import make_reader

    from layers.transport.recording import Recorder

    a, b = buses
    path = tmp_path / "z.mcap"
    with Recorder(path, b.namespace) as rec:
        rec.attach(b)
        settle(a, b)
        for s in STREAMS:
            a.publish(example_key(s.pattern), samples[s.kind])
        expected = {example_key(s.pattern) for s in STREAMS}
        assert wait_for(lambda: expected <= set(rec.counts))
    assert rec.drops == {}
    with open(path, "rb") as f:
        topics = {c.topic for _, c, _ in make_reader(f).iter_messages()}
    assert {f"t/{example_key(s.pattern)}" for s in STREAMS} <= topics


def test_no_router_gives_a_clear_error():
    port = free_port()
    with pytest.raises(SessionError, match=rf"process 'sim': cannot open a Zenoh client session "
                                           rf"\(connect \[\"tcp/127.0.0.1:{port}\"\]\): Unable to connect.*is the router running"):
        ZenohBus("sim", connect=[f"tcp/127.0.0.1:{port}"])


def test_router_in_a_subprocess(tmp_path):
    import subprocess
    import sys

    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    code = ("import logging, sys; logging.basicConfig(level=logging.INFO);"
            "from layers.transport.zenoh_bus import run_router; run_router([sys.argv[1]])")
    proc = subprocess.Popen([sys.executable, "-c", code, ep], stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    try:
        buses = []
        assert wait_for(lambda: _try_open(ep, buses), timeout_s=10.0, poll_s=0.1)
        with buses[0] as a, ZenohBus("b", connect=[ep]) as b:
            got = []
            b.subscribe("control/activity", m.Activity, got.append)
            msg = m.Activity(stamp_ns=1, activities=("idle",), probs=(1.0,))
            assert wait_for(lambda: a.publish("control/activity", msg) or bool(got))
    finally:
        proc.terminate()
        proc.wait(timeout=10)
        proc.stdout.close()


def _try_open(ep, out):
    try:
        out.append(ZenohBus("a", connect=[ep]))
        return True
    except SessionError:
        return False


def test_run_router_stops_on_event():
    port = free_port()
    stop = threading.Event()
    thread = threading.Thread(target=run_router, args=([f"tcp/127.0.0.1:{port}"],), kwargs={"stop": stop})
    thread.start()
    try:
        buses = []
        assert wait_for(lambda: _try_open(f"tcp/127.0.0.1:{port}", buses), timeout_s=10.0, poll_s=0.05)
        buses[0].close()
    finally:
        stop.set()
        thread.join(timeout=10)
    assert not thread.is_alive()


def _echo_scenario(sim, node, settle_fn, wait) -> tuple[list, dict]:
    """The same node on any bus: it turns each clock tick into a belief; garbage is rejected."""
    node.subscribe("clock", m.Clock, lambda c: node.publish(
        "filter/belief", m.Belief(stamp_ns=c.stamp_ns, states=("a", "b"), probs=(0.5, 0.5))))
    beliefs = []
    sim.subscribe("filter/belief", m.Belief, beliefs.append)
    settle_fn()
    for t in (1, 2, 3):
        sim.publish("clock", m.Clock(stamp_ns=t))
        wait(lambda: len(beliefs) == t)
    sim.publish_raw("clock", b'{"stamp_ns": -1}')
    sim.publish("clock", m.Clock(stamp_ns=4))
    wait(lambda: len(beliefs) == 4)
    return [b.stamp_ns for b in beliefs], node.diagnostics.rejected


def test_a_node_cannot_tell_memory_from_zenoh(endpoint):
    from layers.transport.bus import MemoryBus

    mem_sim = MemoryBus(namespace="t", process="sim")
    on_memory = _echo_scenario(mem_sim, mem_sim.peer("node"), lambda: None, lambda p: p())
    with ZenohBus("sim", namespace="t", connect=[endpoint]) as sim, \
            ZenohBus("node", namespace="t", connect=[endpoint]) as node:
        on_zenoh = _echo_scenario(sim, node, lambda: (settle(sim, node), settle(node, sim)), wait_for)
    assert on_memory == on_zenoh == ([1, 2, 3, 4], {"clock: Clock.stamp_ns: must be >= 0": 1})


def test_a_tap_sees_every_payload_with_its_send_and_receive_times(buses):
    """benchmarks/tick.py follows a tick by the send time each publisher attaches: the tap gives
    the payload as published, and a send time (the publisher's wall clock) at or before its own."""
    a, b = buses
    rows: list[tuple[str, bytes, int | None, int]] = []
    b.tap("control/**", lambda *row: rows.append(row))
    settle(a, b)
    before = time.time_ns()
    msg = m.ForceTorque(stamp_ns=7, force_n=(0.0, 0.0, -1.0), torque_nm=(0.0, 0.0, 0.0))
    a.publish("control/force_torque", msg)
    assert wait_for(lambda: any(k == "control/force_torque" for k, *_ in rows))
    (key, data, sent, received), = [r for r in rows if r[0] == "control/force_torque"]
    assert data == codec.encode(msg)
    assert before <= sent <= received <= time.time_ns()
