"""The sequencer node on a MemoryBus: a fake reasoner (answers, answers late, never answers,
answers with an error), scripted clock, beliefs, features and skill statuses."""

from __future__ import annotations

from pathlib import Path

import pytest

from layers import kb
from layers.sequencer import node as snode
from layers.transport import zenoh_bus as zb
from layers.transport.bus import MemoryBus, QueryTimeout
from layers.runtime import processes
from layers.transport.messages import (
    FaultEvent,
    Belief, Clock, DecideRequest, Decision, Executed, Features, SequencerStatus, SkillGoal, SkillStatus,
)

S = 1_000_000_000
MS = 1_000_000
WAITER = Path(__file__).resolve().parents[2] / "kb" / "waiter"
STATES = kb.load(WAITER).state_names


class LateBus(MemoryBus):
    """A session whose queries reach the queryable but whose replies come after the timeout
    (what Zenoh does with a late reply: the get ends empty)."""

    def query(self, key, request, reply_type, timeout_s):
        super().query(key, request, reply_type, timeout_s)
        raise QueryTimeout(key, timeout_s)


class World:
    """The test's side of the bus: clock, filter, a fake reasoner and a fake skill server."""

    def __init__(self, controller="fpomdp", answers=None, seq_bus=MemoryBus, auto_succeed=False, **kw) -> None:
        self.bus = MemoryBus(process="test")
        self.node = snode.build(WAITER, controller, stale_after_s=0.5, **kw)
        self.seq_bus = seq_bus(self.bus.namespace, "sequencer", self.bus.broker)
        self.node.start(self.seq_bus)
        self.asked: list[DecideRequest] = []
        self.answers = list(answers or [])
        if answers is not None:
            self.bus.peer("reasoner").queryable("reasoner/decide", DecideRequest, self._decide)
        self.goals: list[SkillGoal] = []
        self.status: list[SequencerStatus] = []
        self.executed: list[Executed] = []
        self.auto_succeed = auto_succeed
        self.bus.subscribe("control/skill/*/goal", SkillGoal, self._on_goal)
        self.bus.subscribe("sequencer/status", SequencerStatus, self.status.append)
        self.bus.subscribe("sequencer/executed", Executed, self.executed.append)

    def _decide(self, req: DecideRequest) -> Decision:
        self.asked.append(req)
        action = self.answers.pop(0)
        if action == "error":
            raise RuntimeError("the policy broke")
        return Decision(stamp_ns=req.stamp_ns, action=action, value=1.0, belief_stamp_ns=req.belief.stamp_ns)

    def _on_goal(self, g: SkillGoal) -> None:
        self.goals.append(g)
        if self.auto_succeed and not g.cancel:
            self.skill(g, "succeeded")

    def clock(self, t: int) -> None:
        self.bus.publish("clock", Clock(stamp_ns=t))

    def belief(self, t: int, top: str = "wait_wants") -> None:
        probs = tuple(0.9 if s == top else 0.1 / (len(STATES) - 1) for s in STATES)
        self.bus.publish("filter/belief", Belief(stamp_ns=t, states=STATES, probs=probs))

    def features(self, t: int, features: dict) -> None:
        self.bus.publish("filter/features", Features(stamp_ns=t, features=features))

    def skill(self, goal: SkillGoal, state: str, reason: str = "") -> None:
        self.bus.publish(f"control/skill/{goal.skill}/status",
                         SkillStatus(stamp_ns=goal.stamp_ns, goal_id=goal.goal_id, skill=goal.skill, state=state, reason=reason))

    def started(self) -> list[tuple[str, str]]:
        return [(g.skill, str(g.params.get("target") or g.params.get("utterance") or g.params.get("location") or "")) for g in self.goals
                if not g.cancel]


def test_each_finished_program_asks_the_reasoner_with_the_latest_belief():
    w = World(answers=["goto_counter", "pick"])
    # clock | belief | reasoner        | skills
    #  0.0  |  0.0   | asked: goto_counter | DriveToPos counter
    #  0.1  |  0.1   | -               | (drive succeeds)
    #  0.2  |  0.15  | asked: pick     | GraspObject
    w.belief(0)
    w.clock(0)
    assert [r.belief.stamp_ns for r in w.asked] == [0] and w.started() == [("DriveToPos", "counter")]
    w.belief(100 * MS)
    w.clock(100 * MS)
    w.skill(w.goals[0], "accepted")
    w.skill(w.goals[0], "succeeded")
    w.belief(150 * MS)
    w.clock(200 * MS)
    assert [r.belief.stamp_ns for r in w.asked] == [0, 150 * MS]
    assert [r.stamp_ns for r in w.asked] == [0, 200 * MS]
    assert w.started() == [("DriveToPos", "counter"), ("GraspObject", "")]
    (ex,) = w.executed
    assert (ex.action, ex.start_ns, ex.end_ns, ex.outcome) == ("goto_counter", 0, 200 * MS, "succeeded")
    running = [(s.program, s.node_path, s.state, s.action) for s in w.status]
    assert ("drive", (), "running", "goto_counter") in running
    assert ("drive", ("drive", "bounded", "go"), "succeeded", "goto_counter") in running
    assert ("pick", ("pick", "bounded", "grasp"), "running", "pick") in running


def test_every_tick_ends_with_a_status_stamped_with_it_after_its_goals():
    w = World(answers=["goto_counter"])
    order: list[str] = []
    w.bus.subscribe("control/skill/*/goal", SkillGoal, lambda g: order.append("goal"))
    w.bus.subscribe("sequencer/executed", Executed, lambda e: order.append("executed"))
    w.bus.subscribe("sequencer/status", SequencerStatus, lambda st: order.append("status"))
    w.belief(0)
    w.clock(0)                                         # decides: a goal, then the tick's statuses
    assert order[0] == "goal" and set(order[1:]) == {"status"}
    for t in (50 * MS, 100 * MS):                      # nothing changes: the executive's own state
        w.clock(t)
        assert (w.status[-1].stamp_ns, w.status[-1].node_path, w.status[-1].state,
                w.status[-1].action) == (t, (), "running", "goto_counter")
    assert sorted({st.stamp_ns for st in w.status}) == [0, 50 * MS, 100 * MS]


def test_a_clock_seen_again_is_no_second_tick():
    w = World(answers=["goto_counter", "pick"])
    w.belief(0)
    w.clock(0)
    n = len(w.status)
    w.clock(0)                          # the latched clock, delivered again to a late joiner
    assert len(w.asked) == 1 and len(w.status) == n and len(w.goals) == 1


def test_with_a_filter_alive_a_tick_decides_on_the_belief_of_its_own_stamp():
    w = World(answers=["goto_counter", "idle"])
    w.bus.peer("filter").declare_alive()
    w.belief(0)
    w.clock(50 * MS)                    # its belief is not there yet (it came behind the clock)
    assert w.asked == [] and w.status == []
    w.belief(50 * MS)                   # now the tick runs, on the belief of 50 ms
    assert [r.belief.stamp_ns for r in w.asked] == [50 * MS] and w.status[-1].stamp_ns == 50 * MS
    w.clock(100 * MS)                   # the filter stays silent: the next clock runs the tick
    w.clock(150 * MS)
    assert sorted({st.stamp_ns for st in w.status}) == [50 * MS, 100 * MS]


def test_a_tick_does_not_wait_for_a_belief_a_fault_holds_back_until_the_fault_is_over():
    w = World(answers=["goto_counter", "idle", "idle"])
    w.bus.peer("filter").declare_alive()
    w.belief(0)
    w.clock(50 * MS)                    # waits for the belief of 50 ms ...
    assert w.status == []
    effect = dict(kind="delay", target="filter/**", params={"id": "d1", "process": "filter"})
    w.bus.publish("faults/effect/filter/d1", FaultEvent(stamp_ns=50 * MS, **effect))
    assert w.status[-1].stamp_ns == 50 * MS          # ... until the fault says it is held back
    w.clock(100 * MS)                   # while the fault lasts a tick does not wait
    assert w.status[-1].stamp_ns == 100 * MS
    w.bus.publish("faults/effect/filter/d1", FaultEvent(stamp_ns=120 * MS, active=False, **effect))
    w.clock(150 * MS)                   # over: it waits again
    assert w.status[-1].stamp_ns == 100 * MS
    w.belief(150 * MS)
    assert w.status[-1].stamp_ns == 150 * MS


def test_a_reasoner_that_never_answers_gives_the_safe_action_then_a_retry():
    w = World(answers=None)  # no queryable: the query times out
    w.belief(0)
    w.clock(0)
    assert w.goals == [] and w.node.failed_queries == {"timeout": 1}
    assert w.status[0].action == "idle" and w.node.executive.action == "idle"
    # once the idle program (one second) is over, the sequencer asks again
    w.belief(1 * S)
    w.clock(1 * S)
    assert w.node.failed_queries == {"timeout": 2}
    assert [e.action for e in w.executed] == ["idle"]


def test_a_late_answer_is_dropped_and_the_safe_action_runs():
    w = World(answers=["goto_counter", "goto_wait"], seq_bus=LateBus)
    w.belief(0)
    w.clock(0)
    assert len(w.asked) == 1 and w.goals == []  # the reasoner decided, but too late
    assert w.node.failed_queries == {"timeout": 1} and w.node.executive.action == "idle"


def test_an_error_reply_gives_the_safe_action():
    w = World(answers=["error", "goto_wait"])
    w.belief(0)
    w.clock(0)
    assert w.goals == [] and w.node.failed_queries == {"error": 1}
    w.belief(1 * S)
    w.clock(1 * S)
    assert w.started() == [("DriveToPos", "wait")]


def test_no_query_and_no_goal_on_a_stale_belief():
    w = World(answers=["goto_counter"])
    w.belief(0)
    w.clock(2 * S)  # the belief is 2 s old, the bound 0.5 s
    assert w.asked == [] and w.goals == [] and w.node.executive.action == "idle"
    w.belief(3 * S)
    w.clock(3 * S)
    assert len(w.asked) == 1 and w.started() == [("DriveToPos", "counter")]
    # the filter goes silent while driving: the drive is cancelled
    w.clock(3600 * MS)
    cancel = w.goals[-1]
    assert cancel.cancel and cancel.goal_id == w.goals[0].goal_id and cancel.skill == "DriveToPos"
    assert "belief is stale" in cancel.params["reason"]
    assert [(e.action, e.outcome) for e in w.executed] == [("idle", "succeeded"), ("goto_counter", "aborted")]


def test_the_fsm_controller_serves_a_scripted_dialogue_without_a_reasoner():
    w = World("fsm", answers=None, auto_succeed=True)
    nobody = {"location": {"wait": 1.0}, "dialogue": {"absent": 1.0}, "activity": {"none": 1.0}}
    waves = {"location": {"wait": 1.0}, "dialogue": {"absent": 0.7, "cup_a": 0.3}, "activity": {"none": 0.1, "wave": 0.9}}
    wants_a = {"location": {"wait": 1.0}, "dialogue": {"absent": 0.1, "cup_a": 0.85, "cup_b": 0.05},
               "activity": {"none": 0.1, "point_a": 0.9}}
    # a skill's success is read at the next tick, whose features the branches see
    # tick | features | the robot (every skill succeeds at once)
    #  0   | nobody   | fsm: drives to the waiting spot
    #  1   | nobody   | fsm_watch: watches
    #  2   | nobody   | nobody there: fsm_watch again
    #  3   | waves    | someone waves: fsm_offer speaks and watches
    #  4   | wants A  | the answer: a cup (cup_a 0.85 > 0.6): fsm_fetch drives to the counter
    #  5-6 | wants A  | grasps, drives back
    #  7   | wants A  | fsm_where asks where to
    #  8   | wants A  | table A: fsm_deliver drives there
    #  9   | wants A  | puts the cup down
    #  10  | nobody   | fsm again: back to the waiting spot
    script = [nobody, nobody, nobody, waves, wants_a, wants_a, wants_a, wants_a, wants_a, wants_a, nobody]
    for k, f in enumerate(script):
        w.features(k * S, f)
        w.clock(k * S)
    assert w.started() == [
        ("DriveToPos", "wait"), ("MonitorHumanActivity", ""), ("MonitorHumanActivity", ""),
        ("SpeakText", "ask"), ("MonitorHumanActivity", ""),
        ("DriveToPos", "counter"), ("GraspObject", ""), ("DriveToPos", "wait"),
        ("SpeakText", "ask_where"), ("MonitorHumanActivity", ""),
        ("DriveToPos", "table_a"), ("PlaceObject", "table_a"), ("DriveToPos", "wait"),
    ]
    # reported as the kb's actions (the filter's HMMs need the robot's acts); the cup is put down
    # by deliver's own PlaceObject, not by the action place, so it is not among them
    assert [(e.action, e.start_ns // S, e.end_ns // S) for e in w.executed] == [
        ("goto_wait", 0, 1), ("monitor_activity", 1, 2), ("monitor_activity", 2, 3), ("ask_want_cup", 3, 4),
        ("goto_counter", 4, 5), ("pick", 5, 6), ("goto_wait", 6, 7), ("ask_where", 7, 8), ("goto_table_a", 8, 9)]
    assert all(e.outcome == "succeeded" for e in w.executed)


def test_flags_build_the_node():
    parser = processes.parser("sequencer")
    n = snode.make_node(parser.parse_args(["--controller", "fsm", "--stale-after", "0.25"]))
    assert n.executive.mode == "fsm" and n.executive.config.stale_ns == 250 * MS
    n = snode.make_node(parser.parse_args(["--scenario", str(WAITER), "--safe-action", "goto_wait"]))
    assert n.executive.config.safe_action == "goto_wait" and n.decide_timeout_s == 0.5
    n = snode.make_node(parser.parse_args(["--controller", "hpomdp"]))   # asks the reasoner, as fpomdp does
    assert n.executive.mode != "fsm"
    with pytest.raises(ValueError, match="safe action 'nap' is not an action of the scenario"):
        snode.make_node(parser.parse_args(["--safe-action", "nap"]))


def test_over_zenoh_the_sequencer_asks_the_reasoner_from_its_clock_callback(tmp_path):
    from layers.reasoner import node as rnode

    endpoint = f"tcp/127.0.0.1:{zb.free_port()}"
    reasoner = rnode.build(WAITER, "fpomdp", solver="qmdp", cache=tmp_path)
    seq = snode.build(WAITER, "fpomdp", stale_after_s=0.5)
    router = zb.open_router([endpoint])
    try:
        with zb.ZenohBus("reasoner", namespace="t", connect=[endpoint]) as rb, \
                zb.ZenohBus("sequencer", namespace="t", connect=[endpoint]) as sb, \
                zb.ZenohBus("test", namespace="t", connect=[endpoint]) as tb:
            reasoner.start(rb)
            seq.start(sb)
            goals: list[SkillGoal] = []
            tb.subscribe("control/skill/*/goal", SkillGoal, goals.append)
            probs = tuple(0.9 if s == "wait_wants" else 0.1 / (len(STATES) - 1) for s in STATES)
            ticks = iter(range(1000))

            def tick() -> bool:  # a fresh belief and a clock tick until a goal arrives
                t = next(ticks) * 50 * MS
                tb.publish("filter/belief", Belief(stamp_ns=t, states=STATES, probs=probs))
                tb.publish("clock", Clock(stamp_ns=t))
                return bool(goals)

            assert zb.wait_for(tick, timeout_s=10.0, poll_s=0.05)
            p = reasoner.loaded.policy
            b = [probs[STATES.index(s)] for s in reasoner.model.states]
            expected = reasoner.model.actions[p.action(b)]
            assert reasoner.decisions >= 1 and seq.failed_queries == {}
            assert seq.executive.action == expected
            seq.close()
            reasoner.close()
    finally:
        router.close()


def test_with_the_real_reasoner_on_one_memory_bus(tmp_path):
    from layers.reasoner import node as rnode

    reasoner = rnode.build(WAITER, "fpomdp", solver="qmdp", cache=tmp_path)
    w = World(answers=None)
    reasoner.start(w.bus.peer("reasoner"))
    w.belief(0, top="counter_wants")
    w.clock(0)
    p = reasoner.loaded.policy
    b = [0.9 if s == "counter_wants" else 0.1 / (len(STATES) - 1) for s in reasoner.model.states]
    assert w.node.executive.action == reasoner.model.actions[p.action(b)]
    assert reasoner.decisions == 1 and w.node.failed_queries == {}
    reasoner.close()
