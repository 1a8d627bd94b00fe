"""The simulated skills: grasp and place with physics, failures with reasons, halting each skill."""

import dataclasses

import numpy as np
import pytest

from layers.control.skills import SkillGoal, SkillState
from sim.forcetorque import held_mass
from sim.layout import default_layout
from sim.people import HumanBehaviour
from sim.skills import skill_server
from sim.world import World, WorldConfig

STEADY = HumanBehaviour(arrival_rate_per_s=0.0, leave_rate_per_s=0.0, change_rate_per_s=0.0,
                        p_leave_per_utterance=0.0, p_answer=1.0)


def at(node, seed=1, **config):
    return World(dataclasses.replace(default_layout(), start=node), WorldConfig(behaviour=STEADY, **config),
                 seed=seed)


def run(world, srv, skill, params=None, ticks=1500, on_tick=None):
    srv.submit(SkillGoal(skill, f"{skill}-1", params or {}), world.now_ns)
    for _ in range(ticks):
        for s in srv.step(world.now_ns):
            if s.state.terminal:
                return s
        m = world.tick()
        if on_tick:
            on_tick(m)
    raise AssertionError(f"{skill} did not end in {ticks} ticks")


def test_grasp_from_the_pregrasp_pose_succeeds_and_place_on_the_counter():
    with at("counter") as w:
        srv = skill_server(w)
        s = run(w, srv, "GraspObject")
        assert s.state is SkillState.SUCCEEDED, s.reason
        cup = w.state.held
        assert cup >= 0 and w.truth().holding == cup
        assert w.held_cup() == cup          # both fingers touch it, nothing else does
        assert w.cup_position(cup)[2] > 0.60 + 0.05 + 0.08        # lifted off the counter top
        _, R = w.hand_pose()
        masses = [held_mass(w.tick().wrench, R) for _ in range(20)]
        assert abs(np.mean(masses) - w.config.cup_mass_kg) < 0.05
        assert w.finger_width() > 0.03                             # the fingers hold something
        s = run(w, srv, "PlaceObject", {"location": "counter"})
        assert s.state is SkillState.SUCCEEDED, s.reason
        assert w.state.held == -1 and w.layout.furniture_at(*w.cup_position(cup)[:2]) == "counter"
        assert abs(np.mean([held_mass(w.tick().wrench, w.hand_pose()[1]) for _ in range(20)])) < 0.05


def test_grasp_fails_when_the_cups_are_moved_away():
    with at("counter") as w:
        srv = skill_server(w)
        for i, y in enumerate((3.8, 4.2)):
            w.move_cup(i, (7.3, y - 0.2, 0.65))                    # onto table B, 3 m away
        s = run(w, srv, "GraspObject")
        assert s.state is SkillState.FAILED and s.reason.startswith("no cup within reach 0.65 m (nearest")
        s = run(w, srv, "PlaceObject")
        assert s.state is SkillState.FAILED and s.reason == "not holding a cup"


def test_grasp_fails_when_the_cup_is_taken_during_the_approach():
    with at("counter") as w:
        srv = skill_server(w)
        grasp = srv.skills["GraspObject"]

        def take(_):
            if grasp.phase() == "close" and w.cup_position(grasp.cup)[2] > 0.5:
                w.move_cup(grasp.cup, (3.5, 5.7, 0.65))           # someone takes it at the last moment
        s = run(w, srv, "GraspObject", on_tick=take)
        assert s.state is SkillState.FAILED and s.reason.startswith("gripper closed empty (width 0.0")
        assert w.state.held == -1


def test_deliver_to_table_a_serves_the_person():
    with at("counter") as w:
        w.people.present, w.people.wants, w.people.where = True, True, "a"
        srv = skill_server(w)
        assert run(w, srv, "GraspObject").state is SkillState.SUCCEEDED
        assert run(w, srv, "DriveToPos", {"target": "table_a"}).state is SkillState.SUCCEEDED
        s = run(w, srv, "PlaceObject", {"location": "table_a"})
        assert s.state is SkillState.SUCCEEDED, s.reason
        assert s.values["delivered"] == 1.0
        cup = int(np.argmin([np.hypot(*(w.cup_position(i)[:2] - (s.values["x_m"], s.values["y_m"])))
                             for i in range(len(w.cups))]))
        leave = [e for _ in range(40) for e in w.tick().events if e.kind == "leave"]
        assert [e.value for e in leave] == ["served"]
        # they took the cup with them; a clean one stands on the counter again
        assert w.layout.furniture_at(*w.cup_position(cup)[:2]) == "counter" and w.cup_position(cup)[2] > 0.6


def test_a_cup_is_placed_beside_one_standing_where_it_would_go_not_on_it():
    with at("counter") as w:
        srv = skill_server(w)
        assert run(w, srv, "GraspObject").state is SkillState.SUCCEEDED
        cup = w.state.held
        other = 1 - cup
        assert run(w, srv, "DriveToPos", {"target": "table_a"}).state is SkillState.SUCCEEDED
        assert run(w, srv, "PlaceObject", {"location": "table_a"}).state is SkillState.SUCCEEDED
        spot = w.cup_position(cup).copy()                      # where a cup goes from this pose
        assert run(w, srv, "GraspObject").state is SkillState.SUCCEEDED and w.state.held == cup
        w.move_cup(other, tuple(spot))                         # another cup stands there now
        s = run(w, srv, "PlaceObject", {"location": "table_a"})
        assert s.state is SkillState.SUCCEEDED, s.reason
        for _ in range(40):
            w.tick()
        a, b = w.cup_position(cup), w.cup_position(other)
        assert all(w.layout.furniture_at(*p[:2]) == "table_a" and p[2] > 0.6 for p in (a, b))  # both stand
        assert np.hypot(*(a[:2] - b[:2])) >= 2 * 0.025 + 0.02    # beside (placed 9 cm apart, settled 8)


def test_speak_reaches_the_person_and_monitor_turns_the_camera_on():
    with at("wait") as w:
        w.people.present, w.people.wants = True, False
        srv = skill_server(w)
        assert run(w, srv, "SpeakText", {"utterance": "ask"}).state is SkillState.SUCCEEDED
        said = [e.value for _ in range(40) for e in w.tick().events if e.kind == "utterance"]
        assert "no" in said
        glances = sum(len(w.tick().activity) for _ in range(40))    # not monitoring: a look a second
        assert glances == 2
        seen = []
        s = run(w, srv, "MonitorHumanActivity", {"duration_s": 2.0},
                on_tick=lambda m: seen.append(len(m.activity)))
        assert s.state is SkillState.SUCCEEDED and sum(seen) >= 3   # monitoring: two a second
        assert not w.camera_on


@pytest.mark.parametrize("skill, params, node", [
    ("DriveToPos", {"target": "table_b"}, "wait"),
    ("GraspObject", {}, "counter"),
    ("SpeakText", {"utterance": "ask_where", "duration_s": 2.0}, "wait"),
    ("MonitorHumanActivity", {"duration_s": 5.0}, "wait"),
])
def test_each_skill_can_be_halted(skill, params, node):
    with at(node, seed=2) as w:
        w.people.present = True
        srv = skill_server(w)
        srv.submit(SkillGoal(skill, "g", params), w.now_ns)
        for _ in range(25):
            assert all(s.state is not SkillState.FAILED for s in srv.step(w.now_ns))
            w.tick()
        (s,) = srv.cancel(skill, "g", w.now_ns)
        assert s.state is SkillState.ABORTED and srv.active == {}
        before = w.truth()
        ticks = [w.tick() for _ in range(30)]
        if skill == "DriveToPos":
            assert w.state.drive == (0.0, 0.0)
            assert np.hypot(*(np.array(ticks[-1].truth.pose[:2]) - np.array(ticks[10].truth.pose[:2]))) < 0.02
        elif skill == "GraspObject":
            assert w.arm_speed() < 0.05 and w.state.held == -1
        elif skill == "SpeakText":                 # halted before the end: nothing was said
            assert not [e for m in ticks for e in m.events if e.kind == "utterance" and e.value != "silence"]
        else:
            assert not w.camera_on and sum(len(m.activity) for m in ticks) <= 2   # glances only
        assert before.person_present


def test_place_halted_keeps_the_cup():
    with at("counter") as w:
        srv = skill_server(w)
        assert run(w, srv, "GraspObject").state is SkillState.SUCCEEDED
        srv.submit(SkillGoal("PlaceObject", "p", {}), w.now_ns)
        for _ in range(5):
            srv.step(w.now_ns)
            w.tick()
        (s,) = srv.cancel("PlaceObject", "p", w.now_ns)
        assert s.state is SkillState.ABORTED and w.state.held >= 0



def test_pushed_off_its_node_while_turning_the_robot_drives_back_before_it_succeeds():
    """Counter to table B, cup in hand: at the node the robot turns on the spot to face the
    table, and the turn may push it back (the arm swings past the table; seen in a 10-minute
    run, 0.2 m). DriveToPos then drives back onto its node instead of succeeding where the arm
    cannot reach the table, and PlaceObject puts the cup on it."""
    with at("counter") as w:
        srv = skill_server(w)
        assert run(w, srv, "GraspObject").state is SkillState.SUCCEEDED
        drive = srv.skills["DriveToPos"]
        pushed = []

        def push(_):
            if drive.turning and not pushed:     # backed off 0.2 m (0.4 m/s for 0.5 s)
                pushed.append(w.true_pose())
                for _ in range(10):
                    w.drive(-0.4, 0.0)
                    w.tick()
        s = run(w, srv, "DriveToPos", {"target": "table_b"}, on_tick=push)
        assert pushed and s.state is SkillState.SUCCEEDED, s.reason
        assert s.values["error_m"] <= 1.5 * 0.12 and abs(w.true_pose()[0] - 6.3) < 0.15
        s = run(w, srv, "PlaceObject", {"location": "table_b"})
        assert s.state is SkillState.SUCCEEDED, s.reason


def test_stopped_with_a_cup_in_hand_the_robot_keeps_its_place():
    """Holding a cup at the waiting spot for three minutes, the base stays within 5 cm and
    0.05 rad of where it stopped (zero-speed wheel motors alone let it creep backwards 0.1-0.2 m
    a minute, out of the recognisers' best range: seen in a 10-minute run, 1.4 m in 7 minutes)."""
    with at("counter") as w:
        srv = skill_server(w)
        assert run(w, srv, "GraspObject").state is SkillState.SUCCEEDED
        assert run(w, srv, "DriveToPos", {"target": "wait"}).state is SkillState.SUCCEEDED
        p0 = w.true_pose()
        for _ in range(3 * 60 * 20):
            w.tick()
        dx, dy, dyaw = w.true_pose() - p0
        assert np.hypot(dx, dy) < 0.05 and abs(dyaw) < 0.05
