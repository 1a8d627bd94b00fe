"""The robot-agnostic skill interface (layers/control/skills.py), with scripted fake skills.

(It lives under tests/sim/ only because this helper owns that folder; tests/control/ is its home.)
"""

import pytest

from layers.control.skills import (Param, SkillError, SkillFeedback, SkillGoal, SkillResult, SkillServer,
                                   SkillState, check_params)


class Fake:
    """Runs ``ticks`` steps, then succeeds (or fails with ``reason``)."""

    def __init__(self, name, resources, ticks=3, reason=""):
        self.name, self.resources, self.ticks, self.reason = name, frozenset(resources), ticks, reason
        self.params = (Param("target", str, choices=("a", "b")), Param("speed", float, 1.0))
        self.halted = 0
        self.started = []

    def start(self, params, now_ns):
        self.started.append(dict(params))
        self.n = 0

    def step(self, now_ns):
        self.n += 1
        if self.n >= self.ticks:
            return SkillResult(not self.reason, self.reason)
        return SkillFeedback(self.n / self.ticks, "moving")

    def halt(self):
        self.halted += 1


def states(statuses):
    return [(s.skill, s.goal_id, s.state.value) for s in statuses]


def test_goal_life_cycle_and_defaults():
    drive = Fake("Drive", {"base"}, ticks=3)
    srv = SkillServer([drive])
    assert states(srv.submit(SkillGoal("Drive", "g1", {"target": "a"}), 0)) == [("Drive", "g1", "accepted")]
    assert drive.started == [{"target": "a", "speed": 1.0}]
    # tick   status
    # 1      running 1/3
    # 2      running 2/3
    # 3      succeeded
    out = [srv.step(t) for t in (1, 2, 3)]
    assert [s[0].state for s in out] == [SkillState.RUNNING, SkillState.RUNNING, SkillState.SUCCEEDED]
    assert out[0][0].progress == pytest.approx(1 / 3) and out[0][0].phase == "moving"
    assert srv.active == {} and srv.step(4) == []


def test_failure_carries_the_reason():
    srv = SkillServer([Fake("Grasp", {"arm"}, ticks=1, reason="gripper closed empty")])
    srv.submit(SkillGoal("Grasp", "g", {"target": "b"}), 0)
    (s,) = srv.step(1)
    assert s.state is SkillState.FAILED and s.reason == "gripper closed empty"


def test_preemption_by_shared_resource_and_cancel():
    drive, grasp, speak = Fake("Drive", {"base"}), Fake("Grasp", {"arm", "base"}), Fake("Speak", {"voice"})
    srv = SkillServer([drive, grasp, speak])
    srv.submit(SkillGoal("Grasp", "g1", {"target": "a"}), 0)
    srv.submit(SkillGoal("Speak", "s1", {"target": "a"}), 0)
    out = srv.submit(SkillGoal("Drive", "d1", {"target": "b"}), 5)
    assert states(out) == [("Grasp", "g1", "aborted"), ("Drive", "d1", "accepted")]
    assert "pre-empted by Drive goal d1" in out[0].reason and grasp.halted == 1
    assert srv.active == {"Speak": "s1", "Drive": "d1"}
    assert srv.cancel("Drive", "other", 6) == []                 # not that goal: nothing happens
    out = srv.cancel("Drive", "d1", 6)
    assert states(out) == [("Drive", "d1", "aborted")] and out[0].reason == "cancelled" and drive.halted == 1
    assert states(srv.halt_all(7)) == [("Speak", "s1", "aborted")]


def test_bad_goals_fail_at_once_with_a_message():
    srv = SkillServer([Fake("Drive", {"base"})])
    (s,) = srv.submit(SkillGoal("Drvie", "g", {}), 0)
    assert s.state is SkillState.FAILED and "unknown skill 'Drvie'; did you mean 'Drive'?" in s.reason
    (s,) = srv.submit(SkillGoal("Drive", "g", {"taget": "a"}), 0)
    assert "unknown parameter 'taget'; did you mean 'target'?" in s.reason
    assert srv.active == {}


class Unreachable(Fake):
    def start(self, params, now_ns):
        raise ValueError("layout: no path from 'wait' to 'b' along the edges")


def test_a_goal_that_cannot_start_fails_with_the_reason():
    srv = SkillServer([Unreachable("Drive", {"base"})])
    (s,) = srv.submit(SkillGoal("Drive", "g", {"target": "b"}), 0)
    assert s.state is SkillState.FAILED and s.reason.startswith("layout: no path") and srv.active == {}


def test_check_params_messages():
    specs = (Param("target", str, choices=("table_a", "table_b")), Param("timeout_s", float, 60.0))
    assert check_params("Drive", specs, {"target": "table_a", "timeout_s": 5}) == {"target": "table_a",
                                                                                   "timeout_s": 5.0}
    with pytest.raises(SkillError, match="parameter 'target' is required"):
        check_params("Drive", specs, {})
    with pytest.raises(SkillError, match=r"'target' = 'table_c' is not one of .*did you mean 'table_[ab]'"):
        check_params("Drive", specs, {"target": "table_c"})
    with pytest.raises(SkillError, match="'timeout_s' = 'x' is str, expected float"):
        check_params("Drive", specs, {"target": "table_a", "timeout_s": "x"})
    with pytest.raises(SkillError, match="registered twice"):
        SkillServer([Fake("Drive", {"base"}), Fake("Drive", {"base"})])
