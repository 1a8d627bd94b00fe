"""The PyBullet world: quiet, deterministic for a seed, resettable; localisation along a drive."""

import dataclasses

import numpy as np
import pytest

from layers.control.skills import SkillGoal
from sim.layout import Furniture, LayoutError, default_layout
from sim.people import HumanBehaviour
from sim.skills import skill_server
from sim.world import World, WorldConfig


def drive(world, target, ticks=None, trace=None):
    """Run DriveToPos to ``target``; return its final status (or None after ``ticks``)."""
    srv = skill_server(world)
    srv.submit(SkillGoal("DriveToPos", "g", {"target": target}), world.now_ns)
    for _ in range(ticks or 3000):
        for s in srv.step(world.now_ns):
            if s.state.terminal:
                return s
        m = world.tick()
        if trace is not None:
            trace.append(m)
    return None


def record(seed, ticks=120):
    out = []
    with World(seed=seed, config=WorldConfig(camera_always_on=True)) as w:
        w.people.present = True            # a person is there from the start: speech and gestures
        drive(w, "table_b", ticks=ticks, trace=out)
    return out


def test_same_seed_same_run_and_another_seed_another_run():
    a, b, c = record(5), record(5), record(6)
    for key in ("pose_mean", "pose_cov", "wrench"):
        assert all(np.array_equal(getattr(x, key), getattr(y, key)) for x, y in zip(a, b))
    assert [x.truth for x in a] == [y.truth for y in b]
    assert [x.activity for x in a] == [y.activity for y in b] and any(x.activity for x in a)
    assert a[-1].stamp_ns == 120 * 50_000_000
    assert not np.array_equal(a[-1].pose_mean, c[-1].pose_mean)
    moved = np.hypot(*(np.array(a[-1].truth.pose[:2]) - np.array(a[0].truth.pose[:2])))
    assert moved > 1.0


def test_reset_gives_the_same_start():
    with World(seed=2) as w:
        first = [w.tick().pose_mean for _ in range(10)]
        w.drive(0.5, 0.3)
        for _ in range(20):
            w.tick()
        w.reset(2)
        again = [w.tick().pose_mean for _ in range(10)]
    assert all(np.array_equal(x, y) for x, y in zip(first, again))


def test_pybullet_stays_quiet(capfd):
    with World(seed=0) as w:
        w.tick()
    out = capfd.readouterr()
    assert out.out == "" and out.err == ""


def test_uncertainty_grows_while_driving_and_shrinks_at_the_counter():
    trace = []
    with World(seed=3) as w:
        for _ in range(20):
            trace.append(w.tick())
        status = drive(w, "counter", trace=trace)
        for _ in range(20):
            trace.append(w.tick())
    assert status.state.value == "succeeded"
    sd = np.sqrt([np.trace(m.pose_cov[:2, :2]) for m in trace])
    at_wait, worst, at_counter = sd[19], sd.max(), sd[-1]
    assert worst > 2.5 * at_wait            # no landmark in the middle of the room
    assert at_counter < worst / 4           # the counter's landmark
    for m in trace:
        assert np.allclose(m.pose_cov, m.pose_cov.T) and np.linalg.eigvalsh(m.pose_cov).min() >= 0
    err = np.hypot(*(trace[-1].pose_mean[:2] - np.array(trace[-1].truth.pose[:2])))
    assert err < 3 * at_counter + 0.01


def test_speech_follows_the_person_and_carries_the_conditions():
    steady = HumanBehaviour(arrival_rate_per_s=0.0, leave_rate_per_s=0.0, change_rate_per_s=0.0,
                            p_leave_per_utterance=0.0)
    with World(seed=4, config=WorldConfig(behaviour=steady)) as w:
        w.people.present, w.people.wants, w.people.where = True, True, "b"
        heard = []
        for _ in range(30):
            w.say("ask_where")
            for _ in range(30):
                heard += [max(d, key=d.get) for d in w.tick().speech]
    words = [h for h in heard if h != "silence"]
    # p_answer 0.95, p_say_consistent 0.9, and a recogniser ~80 % right at 1.3 m in mild noise
    assert len(words) >= 22 and words.count("b") / len(words) > 0.55
    assert words.count("b") > 2 * words.count("a")


def test_layout_checks_names():
    L = default_layout()
    with pytest.raises(LayoutError, match="unknown node 'tabel_a'; did you mean 'table_a'"):
        L.path("wait", "tabel_a")
    with pytest.raises(LayoutError, match=r"cups\[0\] at \(1.0, 1.0\) is not on any furniture"):
        dataclasses.replace(L, cups=((1.0, 1.0),))
    assert L.path("table_a", "counter") in (["table_a", "wait", "counter"], ["table_a", "table_b", "counter"])


def test_layout_takes_another_graph():
    L = default_layout().with_graph({"wait": (1.5, 2.5), "counter": (4.0, 4.6), "hall": (3.0, 2.0)},
                                    (("wait", "hall"), ("hall", "counter")))
    assert L.path("wait", "counter") == ["wait", "hall", "counter"]
    assert L.nodes["counter"].yaw_rad == default_layout().nodes["counter"].yaw_rad
    assert L.nodes["hall"].yaw_rad == 0.0 and "table_a" not in L.serves
    with pytest.raises(LayoutError, match=r"edges\[0\]: unknown node 'wiat'; did you mean 'wait'"):
        L.with_graph({"wait": (0.0, 0.0)}, (("wiat", "wait"),))


def test_an_obstacle_on_the_way_gets_the_robot_stuck():
    L = dataclasses.replace(default_layout(), obstacles=(Furniture(3.0, 3.75, 0.6, 0.6, 0.8),))
    with World(L, seed=1) as w:
        status = drive(w, "counter")
    assert status.state.value == "failed" and status.reason.startswith("stuck at")


def test_staff_clear_a_cup_left_on_a_table_and_the_counter_gets_it_back():
    """A cup put on a table nobody was served on is cleared after clear_after_s: the counter
    never runs out of cups (two cups put wrongly would otherwise leave none to fetch)."""
    from sim.world import CUP_HEIGHT_M

    with World(seed=0, config=WorldConfig(clear_after_s=3.0)) as w:
        table = w.layout.furniture["table_b"]
        w.move_cup(0, (table.x_m, table.y_m, table.height_m + CUP_HEIGHT_M / 2 + 0.001))
        for _ in range(40):
            w.tick()
        assert w.standing_on(w.cup_position(0)) == "table_b"       # two seconds: still there
        for _ in range(60):
            w.tick()
        assert w.standing_on(w.cup_position(0)) == "counter"       # after three: back on the counter
