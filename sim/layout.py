"""The map of the simulated cafeteria: topological nodes, furniture, cups and landmarks.

Coordinates are metres in the world frame (x east, y north, z up), yaw in radians from +x.
A :class:`Layout` is plain data so that it can be built from the knowledge base's map later;
:func:`default_layout` is an 8 m x 6 m room with the nodes ``wait``, ``counter``, ``table_a``
and ``table_b`` (the waiter scenario of seed 001, VI.A).
"""

from __future__ import annotations

import dataclasses
import heapq
import logging
import math
from dataclasses import dataclass, field

import numpy as np

from layers.suggest import suggest

log = logging.getLogger(__name__)


class LayoutError(ValueError):
    """A layout is inconsistent; the message names the field and the name."""


@dataclass(frozen=True)
class Node:
    """A place the robot drives to: position and the heading it ends with."""

    x_m: float
    y_m: float
    yaw_rad: float = 0.0


@dataclass(frozen=True)
class Furniture:
    """A box-shaped counter or table: centre (x, y), full size (x, y), top height."""

    x_m: float
    y_m: float
    size_x_m: float
    size_y_m: float
    height_m: float

    def contains(self, x: float, y: float, margin: float = 0.0) -> bool:
        return (abs(x - self.x_m) <= self.size_x_m / 2 + margin
                and abs(y - self.y_m) <= self.size_y_m / 2 + margin)


@dataclass(frozen=True)
class Layout:
    """Room, graph and objects. ``edges`` are unordered node pairs, driven in straight lines.

    ``furniture`` maps a name (``counter``, ``table_a`` ...) to its box; ``serves`` maps a node
    to the furniture the robot faces there; ``cups`` are (x, y) on top of some furniture;
    ``landmarks`` are (x, y) the localisation sees within its sensing radius; ``person_spot`` is
    where a person stands to talk to the robot.
    """

    room_m: tuple[float, float]
    nodes: dict[str, Node]
    edges: tuple[tuple[str, str], ...]
    furniture: dict[str, Furniture]
    serves: dict[str, str]
    cups: tuple[tuple[float, float], ...]
    landmarks: tuple[tuple[float, float], ...]
    person_spot: tuple[float, float]
    start: str = "wait"
    obstacles: tuple[Furniture, ...] = field(default=())

    def __post_init__(self) -> None:
        for i, (a, b) in enumerate(self.edges):
            for n in (a, b):
                self.node(n, f"edges[{i}]")
        for n, f in self.serves.items():
            self.node(n, f"serves.{n}")
            if f not in self.furniture:
                raise LayoutError(f"layout: serves.{n}: unknown furniture '{f}'"
                                  f"{suggest(f, self.furniture)}")
        self.node(self.start, "start")
        for i, (x, y) in enumerate(self.cups):
            if self.furniture_at(x, y) is None:
                raise LayoutError(f"layout: cups[{i}] at ({x}, {y}) is not on any furniture")

    def with_graph(self, nodes_xy: dict[str, tuple[float, float]],
                   edges: tuple[tuple[str, str], ...]) -> "Layout":
        """This layout with another graph (e.g. the knowledge base's navigation graph).

        A node keeps this layout's heading if it has one; else it faces the centre of the
        furniture it serves, or ``yaw = 0``.
        """
        nodes = {}
        for name, (x, y) in nodes_xy.items():
            if name in self.nodes:
                yaw = self.nodes[name].yaw_rad
            elif name in self.serves:
                f = self.furniture[self.serves[name]]
                yaw = math.atan2(f.y_m - y, f.x_m - x)
            else:
                yaw = 0.0
            nodes[name] = Node(float(x), float(y), yaw)
        serves = {n: f for n, f in self.serves.items() if n in nodes}
        start = self.start if self.start in nodes else next(iter(nodes))
        return dataclasses.replace(self, nodes=nodes, edges=tuple(edges), serves=serves, start=start)

    def node(self, name: str, where: str = "node") -> Node:
        if name not in self.nodes:
            raise LayoutError(f"layout: {where}: unknown node '{name}'{suggest(name, self.nodes)}; "
                              f"expected one of {sorted(self.nodes)}")
        return self.nodes[name]

    def furniture_at(self, x: float, y: float) -> str | None:
        for name, f in self.furniture.items():
            if f.contains(x, y):
                return name
        return None

    def landmark_array(self) -> np.ndarray:
        return np.asarray(self.landmarks, dtype=float).reshape(-1, 2)

    def neighbours(self, name: str) -> list[str]:
        return sorted({b for a, b in self.edges if a == name} | {a for a, b in self.edges if b == name})

    def nearest_node(self, x: float, y: float) -> str:
        return min(self.nodes, key=lambda n: math.hypot(self.nodes[n].x_m - x, self.nodes[n].y_m - y))

    def path(self, start: str, goal: str) -> list[str]:
        """Shortest node sequence from ``start`` to ``goal`` (Dijkstra on edge lengths)."""
        self.node(start, "path start")
        self.node(goal, "path goal")
        dist = {start: 0.0}
        prev: dict[str, str] = {}
        todo = [(0.0, start)]
        while todo:
            d, n = heapq.heappop(todo)
            if n == goal:
                break
            if d > dist[n]:
                continue
            for m in self.neighbours(n):
                nd = d + math.hypot(self.nodes[m].x_m - self.nodes[n].x_m, self.nodes[m].y_m - self.nodes[n].y_m)
                if nd < dist.get(m, math.inf):
                    dist[m], prev[m] = nd, n
                    heapq.heappush(todo, (nd, m))
        if goal not in dist:
            raise LayoutError(f"layout: no path from '{start}' to '{goal}' along the edges")
        out = [goal]
        while out[-1] != start:
            out.append(prev[out[-1]])
        return out[::-1]


def default_layout() -> Layout:
    """An 8 m x 6 m cafeteria: counter on the north wall, tables A and B on the east side.

    The robot (a Husky, 1 m long) stops 0.60 m from the edge of the furniture it serves, facing
    it; cups stand 0.08 m inside the counter's front edge. Landmarks (wall reflectors) sit near
    the counter, the tables and the waiting spot, none in the middle of the room, so that the
    position uncertainty grows on the way and shrinks on arrival.
    """
    counter = Furniture(4.0, 5.55, 1.6, 0.7, 0.60)
    table_a = Furniture(7.3, 1.5, 0.8, 0.8, 0.60)
    table_b = Furniture(7.3, 4.0, 0.8, 0.8, 0.60)
    half = math.pi / 2
    return Layout(
        room_m=(8.0, 6.0),
        nodes={
            "wait": Node(1.5, 2.5, math.atan2(1.3 - 2.5, 2.0 - 1.5)),   # faces the person
            "counter": Node(4.0, 5.2 - 0.6, half),
            "table_a": Node(6.9 - 0.6, 1.5, 0.0),
            "table_b": Node(6.9 - 0.6, 4.0, 0.0),
        },
        edges=(("wait", "counter"), ("wait", "table_a"), ("wait", "table_b"),
               ("counter", "table_b"), ("table_a", "table_b")),
        furniture={"counter": counter, "table_a": table_a, "table_b": table_b},
        serves={"counter": "counter", "table_a": "table_a", "table_b": "table_b"},
        cups=((3.8, 5.2 + 0.08), (4.2, 5.2 + 0.08)),
        landmarks=((0.2, 2.5), (1.5, 0.2), (4.0, 5.95), (7.9, 1.5), (7.9, 4.0), (5.5, 0.2)),
        person_spot=(2.0, 1.3),
    )
