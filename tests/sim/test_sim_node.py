"""The sim process on MemoryBus (PyBullet DIRECT): streams, determinism, skills over the bus, pacing;
and sim.scenario, which builds the world from the kb."""

import argparse
import dataclasses
import threading

import numpy as np
import pytest

from layers.kb import KbError
from layers.transport.bus import MemoryBus
from layers.transport.messages import (Belief, Clock, FaultEvent, Localization, SequencerStatus, SkillGoal, SkillStatus, Speech,
                                       TruthGesture, TruthUtterance)
from layers.runtime.vocabulary import parse_rate
from layers.runtime import processes
from sim.node import SimNode, load_scenario, make_node
from sim.recognizer_node import ActivityNode, SpeechNode
from sim.scenario import check_vocabulary, layout_for
from sim.worlds import world_for

TICK = 50_000_000


@pytest.fixture(scope="module")
def waiter():
    return load_scenario("waiter")


def chatty(scenario):
    """The kb's person, but there at once and staying: every tick of a short run has something to say."""
    return dataclasses.replace(world_for(scenario).behaviour, arrival_rate_per_s=20.0, leave_rate_per_s=0.0,
                               change_rate_per_s=0.0, p_leave_per_utterance=0.0, p_answer=1.0)


class System:
    """sim, speech and activity nodes, each on its own peer; a tap on every key."""

    def __init__(self, scenario, seed=0, behaviour=None, recognizers=True, **kw):
        self.bus = MemoryBus()
        self.raw: list[tuple[str, bytes]] = []
        self.bus.subscribe_raw("**", lambda k, d: self.raw.append((k, d)))
        self.sim = SimNode(layout_for(scenario), behaviour or world_for(scenario).behaviour, seed=seed, **kw)
        self.nodes = [self.sim] + ([SpeechNode(seed), ActivityNode(seed)] if recognizers else [])
        for n in self.nodes:
            n.start(self.bus.peer(n.name))
        self.seq = self.bus.peer("sequencer")

    def goal(self, skill, gid, cancel=False, timeout_ns=0, **params):
        self.seq.publish(f"control/skill/{skill}/goal", SkillGoal(stamp_ns=self.sim.clock_ns, goal_id=gid, skill=skill,
                                                                  params=params, cancel=cancel, timeout_ns=timeout_ns))

    def run(self, ticks):
        for _ in range(ticks):
            if not self.sim.step():
                return False
        return True

    def decoded(self, key, kind):
        from layers.transport import codec
        return [codec.decode(d, kind) for k, d in self.raw if k == key]

    def statuses(self, skill):
        return [(s.goal_id, s.state, s.reason) for s in self.decoded(f"control/skill/{skill}/status", SkillStatus)]

    def close(self):
        for n in reversed(self.nodes):
            n.close()


def conversation(scenario, seed, ticks=70):
    s = System(scenario, seed, chatty(scenario))
    s.goal("MonitorHumanActivity", "m", duration_s=10.0)
    s.goal("DriveToPos", "d", target="counter")
    for k in range(3):
        s.goal("SpeakText", f"s{k}", utterance="ask", duration_s=0.1)
        s.run(ticks // 3)
    s.close()
    return s.raw


def test_same_seed_same_streams_byte_for_byte(waiter):
    a, b, c = conversation(waiter, 5), conversation(waiter, 5), conversation(waiter, 6)
    assert a == b
    assert a != c
    keys = {k for k, _ in a}
    assert {"clock", "control/localization", "control/force_torque", "control/speech", "control/activity",
            "sim/truth/robot_pose", "sim/truth/intent", "sim/truth/utterance", "sim/truth/gesture", "sim/truth/cup",
            "control/skill/DriveToPos/status", "control/skill/SpeakText/status"} <= keys


def test_clock_at_20_hz_the_tick_published_before_its_clock_and_minutes_end_the_run(waiter, capfd):
    s = System(waiter, recognizers=False, minutes=0.05)           # 3 s: 60 ticks
    steps = 0
    while s.sim.step():
        steps += 1
    assert steps + 1 == 60 and s.sim.step() is False
    n = len(s.raw)
    s.sim.step()
    assert len(s.raw) == n                                          # done: nothing more
    clocks = s.decoded("clock", Clock)
    assert [c.stamp_ns for c in clocks] == [k * TICK for k in range(1, 61)]
    assert {c.rate for c in clocks} == {1.0}
    assert [m.stamp_ns for m in s.decoded("control/localization", Localization)] == [c.stamp_ns for c in clocks]
    # every tick: truth (closed by the robot pose) and measurements, then the clock last
    first = [k for k, _ in s.raw][: [k for k, _ in s.raw].index("clock") + 1]
    truth = [k for k in first if k.startswith("sim/truth/")]
    assert truth[:2] == ["sim/truth/intent", "sim/truth/gesture"] and truth[-1] == "sim/truth/robot_pose"
    assert "sim/truth/cup" in truth and first.index("sim/truth/robot_pose") < first.index("control/localization")
    assert first[-3:] == ["control/localization", "control/force_torque", "clock"]
    loc = s.decoded("control/localization", Localization)[-1]
    assert np.linalg.eigvalsh(np.array(loc.covariance)).min() > 0       # a full 3x3 Gaussian
    s.close()
    assert capfd.readouterr().out == ""


def test_a_drive_goal_on_the_bus_runs_to_success_and_the_robot_arrives(waiter):
    s = System(waiter, recognizers=False)
    s.goal("DriveToPos", "d1", target="counter")
    s.goal("FlyTo", "f1")
    s.goal("DriveToPos", "d0", target="kitchen")                     # refused: d1 keeps running
    for _ in range(600):
        s.sim.step()
        if s.statuses("DriveToPos")[-1][1] == "succeeded":
            break
    st = s.statuses("DriveToPos")
    assert st[0] == ("d1", "accepted", "")
    assert st[1][:2] == ("d0", "failed") and "'kitchen' is not one of" in st[1][2]
    assert {x[1] for x in st[2:-1]} == {"running"} and st[-1] == ("d1", "succeeded", "")
    assert s.statuses("FlyTo") == [("f1", "failed", "unknown skill 'FlyTo'")]
    loc = s.decoded("control/localization", Localization)
    counter = waiter.navigation.node("counter")
    assert np.hypot(loc[-1].x_m - counter.x_m, loc[-1].y_m - counter.y_m) < 0.15
    assert np.hypot(loc[0].x_m - counter.x_m, loc[0].y_m - counter.y_m) > 2.5
    s.close()


def test_cancel_and_an_exhausted_budget_abort_the_goal(waiter):
    s = System(waiter, recognizers=False)
    s.goal("DriveToPos", "d1", target="table_a")
    s.run(10)
    s.goal("DriveToPos", "d1", cancel=True, reason="halted by the sequencer")
    s.run(1)
    assert s.statuses("DriveToPos")[-1] == ("d1", "aborted", "halted by the sequencer")
    assert s.sim.world.state.drive == (0.0, 0.0)                    # motors stopped
    s.goal("DriveToPos", "d1", cancel=True)                          # no longer running: nothing
    s.goal("DriveToPos", "d2", target="table_a", timeout_ns=500_000_000)
    s.run(12)
    st = [x for x in s.statuses("DriveToPos") if x[0] == "d2"]
    assert st[0][1] == "accepted" and st[-1] == ("d2", "aborted", "timeout: goal budget spent")
    assert sum(x[1] == "running" for x in st) == 10                  # 0.5 s of running ticks
    assert len([x for x in s.statuses("DriveToPos") if x[0] == "d1"]) == 12
    s.close()
    assert s.statuses("DriveToPos")[-1][0] == "d2"                   # nothing left to halt at shutdown


def test_speech_each_tick_with_the_true_word_ranked_high(waiter):
    s = System(waiter, 2, chatty(waiter))
    for k in range(6):
        s.goal("SpeakText", f"s{k}", utterance="ask_where", duration_s=0.1)
        s.run(30)
    speech = s.decoded("control/speech", Speech)
    clocks = s.decoded("clock", Clock)
    assert [x.stamp_ns for x in speech] == [c.stamp_ns for c in clocks]
    said = {u.stamp_ns: u.utterance for u in s.decoded("sim/truth/utterance", TruthUtterance)}
    words = {t: w for t, w in said.items() if w != "silence"}
    assert len(words) >= 5
    by_t = {x.stamp_ns: x for x in speech}
    ranks = [by_t[t].utterances.index(w) for t, w in words.items()]
    # 1.3 m from the person in mild noise, ~80 % right ('a' and 'b' sound alike): first or second
    assert sum(r == 0 for r in ranks) > len(ranks) / 2 and max(ranks) <= 1
    assert np.mean([dict(zip(by_t[t].utterances, by_t[t].probs))[w] for t, w in words.items()]) > 0.5
    quiet = [x for x in speech if x.stamp_ns not in said]
    assert all(x.utterances[0] == "silence" for x in quiet)
    gestures = s.decoded("sim/truth/gesture", TruthGesture)
    assert all(0 <= g.occlusion <= 1 and g.distance_m > 0 for g in gestures)
    s.close()


def fake_filter(bus, answer):
    peer = bus.peer("filter")
    peer.declare_alive()
    if answer:
        peer.subscribe("clock", Clock, lambda c: peer.publish(
            "filter/belief", Belief(stamp_ns=c.stamp_ns, states=("a",), probs=(1.0,))))
    return peer


def test_rate_max_waits_for_the_sequencer_s_status_of_the_tick_too(waiter):
    bus = MemoryBus()
    fake_filter(bus, True)
    seq = bus.peer("sequencer")                     # alive, and ends some ticks with a status
    clocks = []
    bus.subscribe("clock", Clock, lambda c: (clocks.append(c), len(clocks) % 2 and seq.publish(
        "sequencer/status", SequencerStatus(stamp_ns=c.stamp_ns, program="", node_path=(), state="idle"))))
    seq.declare_alive()
    node = SimNode(layout_for(waiter), world_for(waiter).behaviour, rate=None, minutes=0.01, belief_timeout_s=0.02)
    sim_bus = bus.peer("sim")
    node.run(sim_bus, threading.Event())
    assert len(clocks) == 12
    assert node.belief_timeouts == 6                # ticks 2, 4, ... 12 had no status (the last is waited for too)
    assert sim_bus.diagnostics.rejected.get("sequencer/status: sequencer wait timeout", 0) == 6


@pytest.mark.parametrize("target", ["sequencer/status", "clock"])
def test_rate_max_does_not_wait_for_an_output_a_fault_loses(waiter, target):
    """A blackout on the sequencer's status (or on the clock it answers) reported by its fault
    effect: the simulator does not wait for the sequencer while it lasts, and no watchdog fires."""
    bus = MemoryBus()
    fake_filter(bus, True)
    bus.peer("sequencer").declare_alive()           # alive, but its statuses are lost
    process = "sequencer" if target != "clock" else "sim"
    bus.publish(f"faults/effect/{process}/b1", FaultEvent(stamp_ns=0, kind="blackout", target=target,
                                                       params={"id": "b1", "process": process}))
    clocks = []
    bus.subscribe("clock", Clock, clocks.append)
    node = SimNode(layout_for(waiter), world_for(waiter).behaviour, rate=None, minutes=0.01, belief_timeout_s=0.5)
    node.run(bus.peer("sim"), threading.Event())
    assert len(clocks) == 12 and node.belief_timeouts == 0


@pytest.mark.parametrize("filter_, timeouts", [("answers", 0), ("silent", 12), ("none", 0)])
def test_rate_max_waits_for_the_belief_of_the_previous_tick(waiter, filter_, timeouts):
    bus = MemoryBus()
    if filter_ != "none":
        fake_filter(bus, filter_ == "answers")
    clocks = []
    bus.subscribe("clock", Clock, clocks.append)
    node = SimNode(layout_for(waiter), world_for(waiter).behaviour, rate=None, minutes=0.01, belief_timeout_s=0.02)
    sim_bus = bus.peer("sim")
    node.run(sim_bus, threading.Event())                            # 12 ticks, then it returns by itself
    assert len(clocks) == 12 and {c.rate for c in clocks} == {0.0}
    assert node.belief_timeouts == timeouts
    assert sim_bus.diagnostics.rejected.get("filter/belief: belief wait timeout", 0) == timeouts
    assert node.world is None                                       # closed


def test_paced_run_stops_on_the_stop_event(waiter):
    bus = MemoryBus()
    stop = threading.Event()
    clocks = []
    bus.subscribe("clock", Clock, lambda c: (clocks.append(c), len(clocks) == 3 and stop.set()))
    node = SimNode(layout_for(waiter), world_for(waiter).behaviour, rate=20.0)
    node.run(bus.peer("sim"), stop)
    assert len(clocks) == 3 and clocks[-1].rate == 20.0


def test_flags_make_the_node(waiter):
    parser = processes.parser("sim")                                # what `layers run sim` parses
    args = parser.parse_args(["--scenario", "waiter", "--rate", "max", "--seed", "3", "--minutes", "0.5"])
    node = make_node(args)
    assert node.rate is None and node.seed == 3 and node.end_ns == 30 * 10 ** 9
    assert node.config.behaviour == world_for(waiter).behaviour and node.config.recognizers is False
    assert parse_rate("20") == 20.0 and parse_rate("max") is None
    with pytest.raises(argparse.ArgumentTypeError, match="rate must be > 0"):
        parse_rate("0")
    with pytest.raises(argparse.ArgumentTypeError, match="'fast' is not a number or 'max'"):
        parse_rate("fast")
    with pytest.raises(ValueError, match="minutes must be > 0"):
        SimNode(minutes=0)


# ---- sim.scenario -----------------------------------------------------------------------------

def test_the_filter_s_holding_model_describes_the_simulated_cup(waiter):
    from layers.filter.features import build
    from sim.world import WorldConfig
    assert build(waiter).holding.model.cup_mass_kg == WorldConfig().cup_mass_kg


def test_gui_without_a_display_is_a_clear_error(monkeypatch):
    import sys as _sys
    from sim.node import check_display
    monkeypatch.setattr(_sys, "platform", "linux")
    with pytest.raises(ValueError, match="--gui needs a display, and neither DISPLAY nor WAYLAND_DISPLAY is set"):
        check_display({})
    check_display({"DISPLAY": ":0"})       # a display: PyBullet's window can open
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    with pytest.raises(ValueError, match="needs a display"):
        SimNode(gui=True)


def test_truth_maps_to_kb_categories(waiter):
    from sim.scenario import GESTURE_CATEGORY, INTENT_CATEGORY, true_categories
    cats = {f.name: f.categories for f in waiter.features}
    assert set(INTENT_CATEGORY.values()) == set(cats["dialogue"])
    assert set(GESTURE_CATEGORY.values()) <= set(cats["activity"])
    assert true_categories("table_a", True, "cup_b", "point_b") == {
        "location": "table_a", "holding": "cup", "dialogue": "cup_b", "activity": "point_b"}
    assert true_categories("wait", False, "absent", "idle")["activity"] == "none"  # nobody: no activity
    with pytest.raises(ValueError, match="intent 'maybe'"):
        true_categories("wait", False, "maybe", "idle")


def test_the_robot_drives_the_kb_graph(waiter):
    L = layout_for(waiter)
    nav = waiter.navigation
    assert {n: (L.nodes[n].x_m, L.nodes[n].y_m) for n in L.nodes} == {n.name: (n.x_m, n.y_m) for n in nav.nodes}
    assert set(map(frozenset, L.edges)) == {frozenset((e.a, e.b)) for e in nav.edges}
    moved = dataclasses.replace(nav, nodes=tuple(dataclasses.replace(n, x_m=2.0) if n.name == "wait" else n
                                                 for n in nav.nodes),
                                edges=tuple(e for e in nav.edges if "table_a" not in (e.a, e.b)))
    L2 = layout_for(dataclasses.replace(waiter, navigation=moved))
    assert L2.nodes["wait"].x_m == 2.0 and L2.neighbours("table_a") == []


def test_vocabulary_mismatch_is_named(waiter):
    check_vocabulary(waiter)

    def with_source(name, categories):
        return dataclasses.replace(waiter, sources=tuple(
            dataclasses.replace(s, categories=categories) if s.name == name else s for s in waiter.sources))

    with pytest.raises(KbError, match=r"scenario.toml:\d+: \[sources.speech.categories\] categories .* differ from "
                                      r"the simulated speech recogniser's labels .*unknown to the recogniser: "
                                      r"\['yse'\]; did you mean 'yes'\?; missing: \['yes'\]"):
        check_vocabulary(with_source("speech", ("silence", "want", "no", "a", "b", "yse")))
    with pytest.raises(KbError, match=r"\[sources.activity.categories\] .*missing: \['leave'\]"):
        check_vocabulary(with_source("activity", ("point_a", "point_b", "wave", "idle")))
    no_speech = dataclasses.replace(waiter, sources=tuple(s for s in waiter.sources if s.name != "speech"))
    with pytest.raises(KbError, match=r"\[sources\] no observation source 'speech'"):
        check_vocabulary(no_speech)


@pytest.mark.parametrize("answered_ns", [5_020_000_000, 5_000_000_000])
def test_a_restarted_simulator_goes_on_after_the_systems_latest_tick(waiter, answered_ns):
    """The latched belief says the run is at 5 s: a simulator started now goes on after it, so
    that simulated time never goes back for its consumers, nor repeats a tick (the filter answered
    5.00 s; the killed simulator may already have published 5.05 s). Its first clock is 5.10 s."""
    bus = MemoryBus()
    bus.peer("filter").publish("filter/belief", Belief(stamp_ns=answered_ns, states=("s",), probs=(1.0,)))
    clocks = []
    bus.subscribe("clock", Clock, clocks.append)
    sim = SimNode(layout_for(waiter), world_for(waiter).behaviour, seed=0, rate=None)
    sim.start(bus.peer("sim"))
    try:
        sim.step()
    finally:
        sim.close()
    assert [c.stamp_ns for c in clocks] == [5_100_000_000]


@pytest.mark.parametrize("rate, timeouts", [(50.0, 12), (1.0, 0)])
def test_every_rate_but_real_time_waits_for_the_consumers_and_real_time_counts_what_they_missed(
        waiter, rate, timeouts):
    """``--rate 50`` is at most 50x and in lockstep: a silent filter is waited for each tick (the
    watchdog); ``--rate 1`` runs free and counts each tick the filter had not answered when the
    next was due (the last tick is not waited for)."""
    bus = MemoryBus()
    fake_filter(bus, False)
    clocks = []
    bus.subscribe("clock", Clock, clocks.append)
    minutes = 0.01 if rate > 1.0 else 0.002          # 12 ticks; 3 at real time
    node = SimNode(layout_for(waiter), world_for(waiter).behaviour, rate=rate, minutes=minutes,
                   belief_timeout_s=0.02)
    sim_bus = bus.peer("sim")
    node.run(sim_bus, threading.Event())
    assert {c.rate for c in clocks} == {rate}
    assert node.belief_timeouts == timeouts
    missed = len(clocks) - 1 if rate == 1.0 else 0
    assert len(clocks) >= 3
    assert node.missed == {"filter": missed, "sequencer": 0}
    assert sim_bus.diagnostics.rejected.get("filter/belief: missed a tick", 0) == missed
