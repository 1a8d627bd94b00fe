"""The Foxglove view of a run: messages in Foxglove's schemas, and a recording that carries them."""

import json
import math
from importlib import resources

import pytest
from mcap.reader import make_reader

from layers.experiment.memory import RunSpec, run
from layers.transport import codec
from layers.transport.foxglove import FrameTransform, Log, SceneUpdate
from layers.transport.messages import TruthIntent, TruthRobotPose
from layers.viz import scene

# the fields Foxglove's JSON schemas require (docs.foxglove.dev, message schemas)
REQUIRED = {
    "foxglove.FrameTransform": {"timestamp", "parent_frame_id", "child_frame_id", "translation", "rotation"},
    "foxglove.SceneUpdate": {"deletions", "entities"},
    "foxglove.Log": {"timestamp", "level", "message", "name", "file", "line"},
}
ENTITY = {"timestamp", "frame_id", "id", "lifetime", "frame_locked", "metadata", "arrows", "cubes", "spheres",
          "cylinders", "lines", "triangles", "texts", "models"}


def test_the_robot_pose_is_a_transform_with_a_unit_quaternion():
    tf = scene.robot_tf(TruthRobotPose(stamp_ns=1_500_000_000, x_m=1.0, y_m=2.0, yaw_rad=math.pi / 2))
    assert (tf.parent_frame_id, tf.child_frame_id) == ("map", "base_link")
    assert (tf.timestamp.sec, tf.timestamp.nsec) == (1, 500_000_000)
    q = tf.rotation
    assert (q.x, q.y) == (0.0, 0.0) and q.z == pytest.approx(math.sqrt(0.5)) and q.w == pytest.approx(math.sqrt(0.5))
    assert set(json.loads(codec.encode(tf))) >= REQUIRED["foxglove.FrameTransform"]


def test_a_person_appears_and_is_deleted_when_they_leave():
    there = scene.person_update(TruthIntent(stamp_ns=5, human="person", intent="cup_b", person=3, x_m=2.0, y_m=1.3))
    (e,) = there.entities
    assert e.id == "person" and "table B" in e.texts[0].text and e.cylinders[0].pose.position.x == 2.0
    assert set(json.loads(codec.encode(there))["entities"][0]) == ENTITY
    gone = scene.person_update(TruthIntent(stamp_ns=9, human="person", intent="absent", person=3))
    assert [(d.type, d.id) for d in gone.deletions] == [(0, "person")]


def test_a_recorded_run_carries_foxglove_channels(tmp_path):
    path = tmp_path / "run.mcap"
    run(RunSpec(minutes=0.2, seed=0), record=path)
    names: dict[str, str] = {}
    counts: dict[str, int] = {}
    with open(path, "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages():
            names[channel.topic] = schema.name
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
            if schema.name in REQUIRED:
                assert set(json.loads(message.data)) >= REQUIRED[schema.name], channel.topic
    assert names["robot/viz/tf"] == "foxglove.FrameTransform" and names["robot/viz/map"] == "foxglove.SceneUpdate"
    assert names["robot/viz/log"] == "foxglove.Log" and names["robot/filter/belief"] == "layers.Belief"
    assert counts["robot/viz/map"] == 1 and counts["robot/viz/tf"] >= 24     # 10 Hz, two frames, 12 s


def test_the_layout_ships_and_names_the_channels():
    layout = json.loads(resources.files("layers.viz").joinpath("foxglove-layout.json").read_text())
    panels = layout["configById"]
    assert set(panels) == {"3D!layers", "Plot!belief", "Log!decisions"}
    assert set(panels["3D!layers"]["topics"]) == {"/robot/viz/map", "/robot/viz/scene"}
    assert panels["Log!decisions"]["topicToRender"] == "/robot/viz/log"
    assert all(p["value"].startswith("/robot/filter/features.features.dialogue.") for p in panels["Plot!belief"]["paths"])


def test_types_carry_their_foxglove_names():
    assert [codec.schema_name(k) for k in (FrameTransform, SceneUpdate, Log)] == list(REQUIRED)
    assert codec.schema_name(TruthIntent) == "layers.TruthIntent"
