"""Our messages as Foxglove's transforms, scene entities and log lines. Pure: messages in, messages out.

The map frame is the kb's (the simulator's room, metres); ``base_link`` is the robot's true pose
(``sim/truth/robot_pose``), ``base_link_estimate`` its own estimate (``control/localization``).
The static map (:func:`map_update`) draws each location category's region cells as flat tiles
and names the navigation nodes; :func:`person_update` and :func:`cup_update` follow the truth;
:func:`decision_log` and :func:`executed_log` make the run's decisions readable in a Log panel.
"""

from __future__ import annotations

import math
from typing import Mapping, Sequence

from layers.transport.foxglove import (
    Color, CubePrimitive, CylinderPrimitive, FrameTransform, Log, Pose, Quaternion, SceneEntity, SceneEntityDeletion,
    SceneUpdate, TextPrimitive, Time, Vector3,
)
from layers.transport.messages import Decision, Executed, FaultEvent, Localization, TruthCup, TruthIntent, TruthRobotPose

MAP = "map"
ROBOT = "base_link"
ESTIMATE = "base_link_estimate"
PALETTE = ((0.55, 0.75, 0.95), (0.95, 0.8, 0.55), (0.6, 0.85, 0.6), (0.9, 0.6, 0.65), (0.8, 0.7, 0.95),
           (0.7, 0.9, 0.9))
INTENT_COLOUR = {"none": Color(0.6, 0.6, 0.6), "cup_a": Color(0.12, 0.47, 0.71), "cup_b": Color(0.84, 0.15, 0.16)}
INTENT_TEXT = {"none": "wants no cup", "cup_a": "wants a cup at table A", "cup_b": "wants a cup at table B"}
INFO, WARNING = 2, 3


def _yaw(yaw_rad: float) -> Quaternion:
    return Quaternion(0.0, 0.0, math.sin(yaw_rad / 2), math.cos(yaw_rad / 2))


def robot_tf(p: TruthRobotPose) -> FrameTransform:
    """map -> base_link: where the robot truly is."""
    return FrameTransform(stamp_ns=p.stamp_ns, timestamp=Time.of(p.stamp_ns), parent_frame_id=MAP, child_frame_id=ROBOT,
                          translation=Vector3(p.x_m, p.y_m, 0.0), rotation=_yaw(p.yaw_rad))


def estimate_tf(m: Localization) -> FrameTransform:
    """map -> base_link_estimate: where the robot believes it is (the EKF's mean)."""
    return FrameTransform(stamp_ns=m.stamp_ns, timestamp=Time.of(m.stamp_ns), parent_frame_id=MAP,
                          child_frame_id=ESTIMATE, translation=Vector3(m.x_m, m.y_m, 0.0), rotation=_yaw(m.yaw_rad))


def map_update(stamp_ns: int, cells: Sequence[tuple[str, float, float, float, float]],
               nodes: Mapping[str, tuple[float, float]]) -> SceneUpdate:
    """The static scene: region cells (category, x0, x1, y0, y1) as tiles, nodes named, and the
    robot's body (a box that follows base_link, and a fainter one for its estimate)."""
    t = Time.of(stamp_ns)
    cats = sorted({c[0] for c in cells})
    entities = []
    for i, (cat, x0, x1, y0, y1) in enumerate(cells):
        r, g, b = PALETTE[cats.index(cat) % len(PALETTE)]
        entities.append(SceneEntity(timestamp=t, frame_id=MAP, id=f"region/{i}", cubes=(CubePrimitive(
            Pose(Vector3((x0 + x1) / 2, (y0 + y1) / 2, 0.005)), Vector3(x1 - x0, y1 - y0, 0.01), Color(r, g, b, 0.5)),),
            texts=(TextPrimitive(Pose(Vector3((x0 + x1) / 2, y0 + 0.2, 0.05)), cat, Color(0.2, 0.2, 0.2), 0.15),)))
    for name, (x, y) in nodes.items():
        entities.append(SceneEntity(timestamp=t, frame_id=MAP, id=f"node/{name}", cylinders=(CylinderPrimitive(
            Pose(Vector3(x, y, 0.01)), Vector3(0.12, 0.12, 0.02), Color(0.1, 0.1, 0.1)),),
            texts=(TextPrimitive(Pose(Vector3(x, y, 0.3)), name, Color(0.1, 0.1, 0.1), 0.2),)))
    for frame, alpha in ((ROBOT, 1.0), (ESTIMATE, 0.3)):
        entities.append(SceneEntity(timestamp=t, frame_id=frame, id=f"robot/{frame}", frame_locked=True,
                                    cubes=(CubePrimitive(Pose(Vector3(0.0, 0.0, 0.2)), Vector3(0.99, 0.67, 0.39),
                                                         Color(0.95, 0.75, 0.1, alpha)),)))
    return SceneUpdate(stamp_ns=stamp_ns, entities=tuple(entities))


def person_update(m: TruthIntent) -> SceneUpdate:
    """The person where they stand, coloured by what they want; gone when nobody is there."""
    t = Time.of(m.stamp_ns)
    if m.intent == "absent":
        return SceneUpdate(stamp_ns=m.stamp_ns, deletions=(SceneEntityDeletion(timestamp=t, type=0, id="person"),))
    colour = INTENT_COLOUR.get(m.intent, Color(0.5, 0.5, 0.5))
    label = f"person {m.person}: {INTENT_TEXT.get(m.intent, m.intent)}"
    return SceneUpdate(stamp_ns=m.stamp_ns, entities=(SceneEntity(
        timestamp=t, frame_id=MAP, id="person",
        cylinders=(CylinderPrimitive(Pose(Vector3(m.x_m, m.y_m, 0.85)), Vector3(0.5, 0.5, 1.7), colour),),
        texts=(TextPrimitive(Pose(Vector3(m.x_m, m.y_m, 1.95)), label, Color(0.1, 0.1, 0.1), 0.2),)),))


def cup_update(m: TruthCup) -> SceneUpdate:
    """A cup where it truly is (orange while the robot holds it)."""
    colour = Color(1.0, 0.5, 0.0) if m.held_by == "robot" else Color(0.95, 0.95, 1.0)
    return SceneUpdate(stamp_ns=m.stamp_ns, entities=(SceneEntity(
        timestamp=Time.of(m.stamp_ns), frame_id=MAP, id=f"cup/{m.cup}",
        cylinders=(CylinderPrimitive(Pose(Vector3(m.x_m, m.y_m, m.z_m)), Vector3(0.05, 0.05, 0.1), colour),)),))


def decision_log(m: Decision) -> Log:
    path = " > ".join(m.path)
    text = f"decided {m.action} (value {m.value:.2f}) on the belief of {m.belief_stamp_ns / 1e9:.2f} s" + (
        f" via {path}" if path else "")
    return Log(stamp_ns=m.stamp_ns, timestamp=Time.of(m.stamp_ns), level=INFO, message=text, name="reasoner")


def executed_log(m: Executed) -> Log:
    text = f"{m.action} {m.outcome} ({m.start_ns / 1e9:.2f} s to {m.end_ns / 1e9:.2f} s)"
    level = INFO if m.outcome == "succeeded" else WARNING
    return Log(stamp_ns=m.stamp_ns, timestamp=Time.of(m.stamp_ns), level=level, message=text, name="sequencer")


def fault_log(key: str, m: FaultEvent) -> Log:
    state = "starts" if m.active else "ends"
    params = ", ".join(f"{k} {v}" for k, v in m.params.items())
    return Log(stamp_ns=m.stamp_ns, timestamp=Time.of(m.stamp_ns), level=WARNING,
               message=f"fault {m.kind} on {m.target} {state}" + (f" ({params})" if params else ""), name=key)
