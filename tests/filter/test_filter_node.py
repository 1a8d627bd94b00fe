"""The filter node on MemoryBus: features and belief at every clock tick, rejection, staleness."""

from __future__ import annotations


import numpy as np
import pytest

from layers.filter import node as filter_node
from layers.filter.modes import FpomdpMode, MdpMode, PomdpMode, TimeConfig
from layers.transport import codec, registry
from layers.transport.bus import MemoryBus
from layers.transport.fault_injector import FaultInjector, inject_key
from layers.transport.link_faults import LinkFault
from layers.runtime import processes
from layers.transport.messages import (
    Activity, Belief, Clock, Executed, Features, ForceTorque, Localization, SkillGoal, SkillStatus, Speech,
)

TICK = 50_000_000
COV = ((0.01, 0.0, 0.0), (0.0, 0.01, 0.0), (0.0, 0.0, 0.01))


@pytest.fixture(scope="module")
def nodes() -> dict[str, filter_node.FilterNode]:
    """One node per mode, built once (compiling the kb takes a moment); tests restart them."""
    return {m: filter_node.build_node("waiter", m) for m in ("fpomdp", "pomdp", "mdp")}


def _fresh(mode: str = "fpomdp", config: TimeConfig = TimeConfig()) -> filter_node.FilterNode:
    return filter_node.build_node("waiter", mode, config)


class World:
    """A simulator stand-in on its own peer: measurements of tick ``t``, then the clock."""

    def __init__(self, bus: MemoryBus) -> None:
        self.bus = bus

    def measure(self, t: int, speech=("want", 0.6), activity=("idle", 0.9), loc=(1.5, 2.5), load_n=0.0) -> None:
        ns = t * TICK
        if loc is not None:
            self.bus.publish("control/localization", Localization(stamp_ns=ns, x_m=loc[0], y_m=loc[1], yaw_rad=0.0,
                                                                  covariance=COV))
        if speech is not None:
            self.bus.publish("control/speech", Speech(stamp_ns=ns, utterances=("silence", speech[0]),
                                                      probs=(1.0 - speech[1], speech[1])))
        if activity is not None:
            self.bus.publish("control/activity", Activity(stamp_ns=ns, activities=(activity[0], "leave"),
                                                          probs=(activity[1], 1.0 - activity[1])))
        if load_n is not None:
            self.bus.publish("control/force_torque", ForceTorque(stamp_ns=ns, force_n=(0.0, 0.0, -load_n),
                                                                 torque_nm=(0.0, 0.0, 0.0), frame="wrist_gravity"))

    def clock(self, t: int) -> None:
        self.bus.publish("clock", Clock(stamp_ns=t * TICK))

    def step(self, t: int, **kw) -> None:
        self.measure(t, **kw)
        self.clock(t)


def _system(node: filter_node.FilterNode) -> tuple[MemoryBus, World, list[Belief], list[Features]]:
    bus = MemoryBus()
    node.start(bus.peer("filter"))
    beliefs: list[Belief] = []
    feats: list[Features] = []
    listener = bus.peer("reasoner")
    listener.subscribe("filter/belief", Belief, beliefs.append)
    listener.subscribe("filter/features", Features, feats.append)
    return bus, World(bus.peer("sim")), beliefs, feats


@pytest.mark.parametrize("mode", ["fpomdp", "pomdp", "mdp"])
def test_a_belief_for_every_clock_tick_with_its_stamp(nodes, mode):
    node = nodes[mode]
    bus, world, beliefs, feats = _system(node)
    try:
        for t in range(30):
            world.step(t)
            assert [b.stamp_ns for b in beliefs] == [k * TICK for k in range(t + 1)]
        assert [f.stamp_ns for f in feats] == [k * TICK for k in range(30)]
        b = beliefs[-1]
        assert b.states[0] == "wait_absent" and len(b.states) == 28
        assert abs(sum(b.probs) - 1.0) < 1e-9
        assert set(feats[-1].features) == {"location", "holding", "dialogue", "activity"}
        assert feats[-1].features["location"]["wait"] > 0.99
        expected = {"fpomdp": FpomdpMode, "pomdp": PomdpMode, "mdp": MdpMode}[mode]
        assert type(node.mode) is expected
    finally:
        node.close()


def test_the_fused_belief_follows_the_measurements():
    node = _fresh("fpomdp")
    bus, world, beliefs, _ = _system(node)
    for t in range(40):
        world.step(t)
    top = beliefs[-1].states[int(np.argmax(beliefs[-1].probs))]
    assert top == "wait_wants"  # somebody idles there and says 'want'
    for t in range(40, 80):  # the robot drives to table A and picks nothing up
        world.step(t, loc=(6.3, 1.5), speech=("want", 0.6))
    assert beliefs[-1].states[int(np.argmax(beliefs[-1].probs))] == "table_a_wants"
    node.close()


@pytest.mark.parametrize("outcome", ["succeeded", "failed"])
def test_a_cup_placed_on_table_b_serves_the_person_who_wanted_it_there(outcome):
    """The node reads the act off PlaceObject's goal (location table_b: ``serve_b``) when the
    goal succeeds: the person who wanted the cup at B is gone from the dialogue feature. A
    failed place serves nobody."""
    node = _fresh("fpomdp")
    bus, world, _, feats = _system(node)
    robot = bus.peer("skills")
    try:
        for t in range(60):
            world.step(t, loc=(6.3, 4.0), speech=("b", 0.8))
        before = dict(feats[-1].features["dialogue"])
        assert before["cup_b"] > 0.5
        robot.publish("control/skill/PlaceObject/goal", SkillGoal(stamp_ns=59 * TICK, goal_id="g1", skill="PlaceObject",
                                                                   params={"location": "table_b"}))
        robot.publish("control/skill/PlaceObject/status", SkillStatus(stamp_ns=60 * TICK, goal_id="g1",
                                                                      skill="PlaceObject", state=outcome))
        for t in (60, 61):      # the person, gone, is neither heard nor seen
            world.step(t, loc=(6.3, 4.0), speech=None, activity=None)
        after = feats[-1].features["dialogue"]
        if outcome == "succeeded":
            assert after["cup_b"] < 0.01 and after["absent"] > before["absent"] + before["cup_b"] - 0.02
        else:
            assert after["cup_b"] > before["cup_b"] - 0.02
    finally:
        node.close()


def test_pomdp_belief_changes_only_at_decision_steps():
    node = _fresh("pomdp")
    bus, world, beliefs, _ = _system(node)
    seq = bus.peer("sequencer")
    for t in range(20):
        world.step(t, speech=("want", 0.9))
    assert len({b.probs for b in beliefs}) == 1  # no executed action yet
    seq.publish("sequencer/executed", Executed(stamp_ns=19 * TICK, action="ask_want_cup", start_ns=0,
                                               end_ns=19 * TICK, outcome="succeeded"))
    world.step(20)
    assert beliefs[-1].probs != beliefs[-2].probs
    assert node.mode.last_observation == ("wait", "want", "idle")
    node.close()


def _bad(bus: MemoryBus, t: int) -> list[str]:
    """Publish one of each bad input at tick ``t``; returns the reasons expected to be counted."""
    ns = t * TICK
    good = b'{"stamp_ns":%d,"x_m":1.5,"y_m":2.5,"yaw_rad":0.0,"covariance":[[0.01,0,0],[0,0.01,0],[0,0,0.01]],"frame":"map"}' % ns
    bus.publish_raw("control/localization", good.replace(b'"x_m":1.5', b'"x_m":NaN'))
    bus.publish_raw("control/localization", good.replace(b"[[0.01,0,0],[0,0.01,0]", b"[[0.01,0.5,0],[0.5,0.01,0]"))
    bus.publish_raw("control/speech", b'{"stamp_ns":%d,"utterances":["silence","want"],"probs":[0.5,0.6]}' % ns)
    bus.publish_raw("control/activity", b"\x00garbage")
    # a second report of the tick, as a duplicating link would deliver it (with other evidence)
    bus.publish("control/speech", Speech(stamp_ns=ns, utterances=("silence", "want"), probs=(0.1, 0.9)))
    # semantic errors, each in a report of its own (stamped just after the tick's good one)
    bus.publish("control/speech", Speech(stamp_ns=ns + 1, utterances=("silence", "wnat"), probs=(0.5, 0.5)))
    bus.publish("control/activity", Activity(stamp_ns=ns + 1, activities=("idle", "dance"), probs=(0.5, 0.5)))
    bus.publish("control/localization", Localization(stamp_ns=ns + 1, x_m=-50.0, y_m=-50.0, yaw_rad=0.0,
                                                     covariance=COV))
    bus.publish("sequencer/executed", Executed(stamp_ns=ns, action="fly", start_ns=0, end_ns=ns, outcome="succeeded"))
    return [
        "control/localization: Localization.$: invalid JSON",
        "control/localization: Localization.covariance: must be positive semi-definite",
        "control/speech: Speech.probs: must sum to 1",
        "control/speech: duplicate or out of order",
        "control/speech: unknown utterance",
        "control/activity: unknown activity",
        "control/localization: outside every region",
        "sequencer/executed: unknown action",
    ]


@pytest.mark.parametrize("mode", ["fpomdp", "pomdp"])
def test_bad_measurements_are_counted_by_reason_and_change_nothing(mode):
    """Two systems get the same good inputs; one also gets every kind of bad input. Their
    beliefs and features agree at every tick, and the bad ones are counted by reason."""
    ref_node, bad_node = _fresh(mode), _fresh(mode)
    _, ref_world, ref_beliefs, ref_feats = _system(ref_node)
    bad_bus, bad_world, bad_beliefs, bad_feats = _system(bad_node)
    expected: list[str] = []
    for t in range(30):
        for w in (ref_world, bad_world):
            w.measure(t, speech=("want", 0.3 + 0.02 * t))
        if t % 10 == 5:
            expected = _bad(bad_world.bus, t)
        if t == 20:
            for w in (ref_world, bad_world):
                w.bus.publish("sequencer/executed", Executed(stamp_ns=t * TICK, action="ask_want_cup", start_ns=0,
                                                             end_ns=t * TICK, outcome="succeeded"))
        for w in (ref_world, bad_world):
            w.clock(t)
    assert [b.probs for b in bad_beliefs] == [b.probs for b in ref_beliefs]
    assert [f.features for f in bad_feats] == [f.features for f in ref_feats]
    rejected = bad_node.bus.diagnostics.rejected
    for reason in expected:
        assert rejected.get(reason) == 3, (reason, rejected)
    assert not ref_node.bus.diagnostics.rejected
    bad_bus.peer("sim").publish("clock", Clock(stamp_ns=TICK))  # back in time
    assert bad_node.bus.diagnostics.rejected.get("clock: clock went backwards") == 1
    assert len(bad_beliefs) == 30
    ref_node.close()
    bad_node.close()


def test_a_silent_sensor_is_reported_stale():
    node = _fresh("fpomdp", TimeConfig(stale_after_ns=500_000_000))
    bus, world, beliefs, feats = _system(node)
    for t in range(10):
        world.step(t)
    assert node.stale == ()
    for t in range(10, 30):  # the speech recogniser falls silent after tick 9
        world.step(t, speech=None)
        assert node.stale == (() if (t - 9) * TICK <= 500_000_000 else ("dialogue",)), t
    if "stale" in Features.__struct_fields__:
        assert tuple(feats[-1].stale) == ("dialogue",)
    world.step(30)
    assert node.stale == ()
    assert abs(sum(beliefs[-1].probs) - 1.0) < 1e-9
    node.close()


@pytest.mark.parametrize("kind", ["delay", "blackout", "drop"])
def test_in_lockstep_a_stream_under_a_fault_is_not_waited_for_while_the_fault_lasts(kind):
    """The simulator in lockstep publishes tick t + 1 only after tick t's belief: a fault that loses
    or holds back speech must not stall the filter's tick (it would until the watchdog)."""
    node = _fresh()
    bus, world, beliefs, _ = _system(node)
    speech = bus.peer("speech")
    FaultInjector(speech).attach()
    extra = {"delay_ns": 5 * TICK} if kind == "delay" else {"p": 1.0} if kind == "drop" else {}
    fault = LinkFault("f1", kind, "control/speech", start_ns=10 * TICK, end_ns=20 * TICK, **extra)
    bus.publish(inject_key("f1"), fault.event(0))
    for t in range(30):
        world.measure(t, speech=None)
        speech.publish("control/speech", Speech(stamp_ns=t * TICK, utterances=("silence", "want"), probs=(0.4, 0.6)))
        world.clock(t)
        assert beliefs[-1].stamp_ns == t * TICK, f"tick {t} waits ({kind})"
    assert node.schedule.unwaited == frozenset()
    world.measure(30, speech=None)                # the fault is over: speech is waited for again
    world.clock(30)
    assert beliefs[-1].stamp_ns == 29 * TICK
    speech.publish("control/speech", Speech(stamp_ns=30 * TICK, utterances=("silence",), probs=(1.0,)))
    assert beliefs[-1].stamp_ns == 30 * TICK
    node.close()


def test_a_filter_started_while_two_faults_are_active_waits_for_neither_faults_stream():
    """Both faults touched the simulator's payloads and reported it (latched), neither is over; a
    filter (re)started then learns of both and does not wait for localization or force-torque.
    With one latched report per process it would learn only of the later one and wait for the
    other's stream at every tick (until the fault ended, or the watchdog in lockstep)."""
    bus = MemoryBus()
    sim = bus.peer("sim")
    FaultInjector(sim).attach()
    world = World(sim)
    for fault in (LinkFault("f1", "blackout", "control/localization", start_ns=0),
                  LinkFault("f2", "blackout", "control/force_torque", start_ns=0)):
        bus.publish(inject_key(fault.fault_id), fault.event(0))
    world.measure(0, speech=None, activity=None)     # both faults touch a payload: both report it
    node = _fresh()
    node.start(bus.peer("filter"))
    beliefs: list[Belief] = []
    bus.peer("reasoner").subscribe("filter/belief", Belief, beliefs.append)
    for t in range(6):   # in lockstep: the belief of tick t comes before the clock of t + 1
        world.step(t)
        assert beliefs and beliefs[-1].stamp_ns == t * TICK, f"tick {t} waits"
    assert node.schedule.unwaited == frozenset({"control/localization", "control/force_torque"})
    node.close()


def test_an_oversized_measurement_is_refused_unread_and_the_belief_is_unaffected():
    """A localization of tick 5 that puts the robot at table A, padded past its stream's bound
    with whitespace (valid JSON, only longer): refused before it is decoded, counted with its
    size and the bound, and every belief is that of the run without it. The same message
    unpadded does move the belief (so the comparison can fail)."""
    far = codec.encode(Localization(stamp_ns=5 * TICK, x_m=6.5, y_m=1.0, yaw_rad=0.0, covariance=COV))
    oversized = far[:-1] + b" " * registry.MAX_BYTES + b"}"
    runs = {}
    for extra in (None, oversized, far):
        node = _fresh()
        bus, world, beliefs, _ = _system(node)
        for t in range(10):
            if t == 5 and extra is not None:
                world.bus.publish_raw("control/localization", extra)
            world.step(t)
        runs[extra] = [b.probs for b in beliefs]
        if extra is oversized:
            diagnostics = node.bus.diagnostics
            assert diagnostics.rejected == {"control/localization: Localization.$: payload too large": 1}
            assert diagnostics.snapshot(0).last_rejection == (
                f"control/localization: Localization.$: payload too large ({len(oversized)} bytes > 65536, "
                "the bound of its stream)")
        node.close()
    assert len(runs[None]) == 10 and runs[oversized] == runs[None] != runs[far]


def test_close_unsubscribes():
    node = _fresh("fpomdp")
    bus, world, beliefs, _ = _system(node)
    world.step(0)
    node.close()
    world.step(1)
    assert len(beliefs) == 1


def test_the_controller_picks_the_mode_and_filter_mode_overrides_it():
    from layers.filter.modes import FpomdpMode, PomdpMode

    parser = processes.parser("filter")
    args = parser.parse_args(["--scenario", "waiter", "--controller", "mdp", "--stale-after-s", "2.5"])
    node = filter_node.make_node(args)
    assert isinstance(node, filter_node.FilterNode) and node.name == "filter"
    assert type(node.mode) is MdpMode
    assert node.mode.tracker.config.stale_after_ns == 2_500_000_000
    assert type(filter_node.make_node(parser.parse_args(["--controller", "fsm"])).mode) is FpomdpMode
    assert type(filter_node.make_node(parser.parse_args(["--controller", "fpomdp", "--filter-mode", "pomdp"])).mode) is PomdpMode
    with pytest.raises(SystemExit):
        parser.parse_args(["--filter-mode", "fsm"])


def test_arguments_beside_the_transport_flags():
    parser = processes.parser("filter")
    args = parser.parse_args(["--mode", "client", "--controller", "pomdp"])
    assert (args.mode, args.controller) == ("client", "pomdp")


def test_an_unknown_scenario_is_named():
    with pytest.raises(ValueError, match="no such scenario directory"):
        filter_node.build_node("nowhere")


def test_a_wrench_in_the_sensor_frame_is_rejected_not_misread():
    bus = MemoryBus()
    node = filter_node.build_node("waiter")
    node.start(bus.peer("filter"))
    sim = bus.peer("sim")
    sim.publish("control/force_torque", ForceTorque(stamp_ns=0, force_n=(0.0, 0.0, -2.0), torque_nm=(0.0, 0.0, 0.0)))
    assert node.bus.diagnostics.rejected == {"control/force_torque: wrench frame": 1}
