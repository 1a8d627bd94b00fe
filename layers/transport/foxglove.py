"""The run in Foxglove's well-known schemas: transforms, 3D scene entities and log lines.

Foxglove shows a channel in its 3D, Plot and Log panels without any setup when the channel's
schema is one of its own (``foxglove.FrameTransform``, ``foxglove.SceneUpdate``,
``foxglove.Log``: https://docs.foxglove.dev/docs/visualization/message-schemas). These types
carry those fields with those names, so their JSON is what Foxglove reads; they also carry our
``stamp_ns`` (a field Foxglove ignores), so that the bus, the recorder and replay treat them as
any other message. :data:`SCHEMAS` gives each its Foxglove schema name (our own types are named
``layers.NAME`` in a recording, :func:`layers.transport.codec.schema_name`).

They are derived from the run (``{ns}/viz/...``, published by :mod:`layers.viz.node`) and never
consumed by a layer.
"""

from __future__ import annotations

from typing import Any, ClassVar

import msgspec

from layers.transport.messages import Message


class Time(msgspec.Struct, frozen=True):
    sec: int
    nsec: int

    @classmethod
    def of(cls, stamp_ns: int) -> "Time":
        return cls(sec=stamp_ns // 1_000_000_000, nsec=stamp_ns % 1_000_000_000)


class Duration(msgspec.Struct, frozen=True):
    sec: int = 0
    nsec: int = 0


class Vector3(msgspec.Struct, frozen=True):
    x: float = 0.0
    y: float = 0.0
    z: float = 0.0


class Quaternion(msgspec.Struct, frozen=True):
    x: float = 0.0
    y: float = 0.0
    z: float = 0.0
    w: float = 1.0


class Pose(msgspec.Struct, frozen=True):
    position: Vector3 = Vector3()
    orientation: Quaternion = Quaternion()


class Color(msgspec.Struct, frozen=True):
    r: float
    g: float
    b: float
    a: float = 1.0


class KeyValuePair(msgspec.Struct, frozen=True):
    key: str
    value: str


class CubePrimitive(msgspec.Struct, frozen=True):
    pose: Pose
    size: Vector3
    color: Color


class CylinderPrimitive(msgspec.Struct, frozen=True):
    pose: Pose
    size: Vector3
    color: Color
    bottom_scale: float = 1.0
    top_scale: float = 1.0


class TextPrimitive(msgspec.Struct, frozen=True):
    pose: Pose
    text: str
    color: Color = Color(1.0, 1.0, 1.0)
    font_size: float = 0.25
    billboard: bool = True
    scale_invariant: bool = False


class SceneEntity(msgspec.Struct, frozen=True):
    """One thing in the 3D scene (its primitives share ``frame_id``); an entity replaces the
    earlier one with the same ``id`` on the same topic."""

    timestamp: Time
    frame_id: str
    id: str
    lifetime: Duration = Duration()
    frame_locked: bool = False
    metadata: tuple[KeyValuePair, ...] = ()
    arrows: tuple[dict[str, Any], ...] = ()
    cubes: tuple[CubePrimitive, ...] = ()
    spheres: tuple[dict[str, Any], ...] = ()
    cylinders: tuple[CylinderPrimitive, ...] = ()
    lines: tuple[dict[str, Any], ...] = ()
    triangles: tuple[dict[str, Any], ...] = ()
    texts: tuple[TextPrimitive, ...] = ()
    models: tuple[dict[str, Any], ...] = ()


class SceneEntityDeletion(msgspec.Struct, frozen=True):
    timestamp: Time
    type: int            # 0: the entity with this id, 1: all
    id: str = ""


class FrameTransform(Message, frozen=True):
    """``child_frame_id``'s pose in ``parent_frame_id`` (foxglove.FrameTransform)."""

    SCHEMA: ClassVar[str] = "foxglove.FrameTransform"
    timestamp: Time
    parent_frame_id: str
    child_frame_id: str
    translation: Vector3
    rotation: Quaternion


class SceneUpdate(Message, frozen=True):
    """Entities to add or replace, and ones to delete (foxglove.SceneUpdate)."""

    SCHEMA: ClassVar[str] = "foxglove.SceneUpdate"
    deletions: tuple[SceneEntityDeletion, ...] = ()
    entities: tuple[SceneEntity, ...] = ()


class Log(Message, frozen=True):
    """A line of the run's log (foxglove.Log); ``level`` 1 debug, 2 info, 3 warning, 4 error."""

    SCHEMA: ClassVar[str] = "foxglove.Log"
    timestamp: Time
    level: int
    message: str
    name: str
    file: str = ""
    line: int = 0


SCHEMAS = {FrameTransform: FrameTransform.SCHEMA, SceneUpdate: SceneUpdate.SCHEMA, Log: Log.SCHEMA}
