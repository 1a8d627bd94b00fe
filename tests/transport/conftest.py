"""One valid instance of every message type, for round trips over every bus."""

from __future__ import annotations

import pytest

from layers.transport import foxglove as fx
from layers.transport import messages as m

EYE = ((0.04, 0.01, 0.0), (0.01, 0.04, 0.0), (0.0, 0.0, 0.01))


def sample_messages() -> dict[type[m.Message], m.Message]:
    belief = m.Belief(stamp_ns=50_000_000, states=("at_bar", "at_table"), probs=(0.25, 0.75))
    samples = [
        m.Clock(stamp_ns=50_000_000, rate=20.0),
        m.Localization(stamp_ns=50_000_000, x_m=1.5, y_m=-2.0, yaw_rad=0.3, covariance=EYE),
        m.Speech(stamp_ns=50_000_000, utterances=("coffee", "tea", m.SILENCE), probs=(0.6, 0.3, 0.1)),
        m.Activity(stamp_ns=50_000_000, activities=("waving", "idle"), probs=(0.9, 0.1)),
        m.ForceTorque(stamp_ns=50_000_000, force_n=(0.0, 0.1, -9.81), torque_nm=(0.01, 0.0, 0.0)),
        m.SkillGoal(stamp_ns=1, goal_id="g1", skill="drive", params={"x_m": 1.0, "region": "bar",
                                                                      "retries": 2, "fast": True}),
        m.SkillStatus(stamp_ns=2, goal_id="g1", skill="drive", state="failed", reason="blocked"),
        m.Features(stamp_ns=3, features={"location": {"bar": 0.2, "table": 0.8},
                                         "holding": {"cup": 1.0, "none": 0.0}}),
        belief,
        m.DecideRequest(stamp_ns=60_000_000, belief=belief),
        m.Decision(stamp_ns=60_000_000, action="serve", value=12.5, belief_stamp_ns=50_000_000,
                   path=("root", "deliver")),
        m.SequencerStatus(stamp_ns=4, program="DriveToPos", node_path=("root", "drive"), state="running",
                          action="go_bar"),
        m.Executed(stamp_ns=5, action="go_bar", start_ns=1, end_ns=5, outcome="succeeded"),
        m.TruthIntent(stamp_ns=6, human="guest", intent="wants_coffee"),
        m.TruthUtterance(stamp_ns=6, human="guest", utterance="coffee"),
        m.TruthGesture(stamp_ns=6, human="guest", gesture="waving"),
        m.TruthRobotPose(stamp_ns=6, x_m=1.0, y_m=2.0, yaw_rad=-3.0),
        m.TruthCup(stamp_ns=6, cup="cup1", x_m=0.5, y_m=0.5, z_m=0.8, held_by="robot"),
        m.FaultEvent(stamp_ns=7, kind="drop", target="control/speech", params={"rate": 0.5}),
        m.Diagnostics(stamp_ns=8, process="filter", received={"control/speech": 3}, published={"filter/belief": 2},
                      rejected={"control/speech: Speech.probs: must sum to 1": 1}, last_rejection="x",
                      latency_samples=3, latency_mean_ns=1500.0, latency_max_ns=3000),
        m.Control(stamp_ns=9, command="step", count=3),
        m.ControlState(stamp_ns=9, process="replay", state="paused", detail={"played": 12, "path": "a.mcap"}),
        fx.FrameTransform(stamp_ns=10, timestamp=fx.Time.of(10), parent_frame_id="map", child_frame_id="base_link",
                          translation=fx.Vector3(1.0, 2.0, 0.0), rotation=fx.Quaternion(0.0, 0.0, 0.6, 0.8)),
        fx.SceneUpdate(stamp_ns=10, entities=(fx.SceneEntity(
            timestamp=fx.Time.of(10), frame_id="map", id="person",
            cylinders=(fx.CylinderPrimitive(fx.Pose(fx.Vector3(2.0, 1.3, 0.85)), fx.Vector3(0.5, 0.5, 1.7),
                                            fx.Color(0.2, 0.5, 0.9)),),
            texts=(fx.TextPrimitive(fx.Pose(fx.Vector3(2.0, 1.3, 1.9)), "wants a cup at A"),)),)),
        fx.Log(stamp_ns=11, timestamp=fx.Time.of(11), level=2, message="decided ask_where", name="reasoner"),
    ]
    return {type(s): s for s in samples}


@pytest.fixture
def samples() -> dict[type[m.Message], m.Message]:
    return sample_messages()


def concrete_key(pattern: str) -> str:
    """A concrete key of a stream pattern (``*`` -> 'drive', ``**`` -> 'drop')."""
    return "/".join({"*": "drive", "**": "drop"}.get(c, c) for c in pattern.split("/"))


@pytest.fixture
def example_key():
    return concrete_key
