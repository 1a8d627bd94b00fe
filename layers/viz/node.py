"""The ``viz`` process: the run in Foxglove's schemas on ``{ns}/viz/...`` (recorded beside the rest).

``layers run viz --scenario waiter``: publishes once (latched) ``viz/map``, the static scene of
the scenario's regions and navigation nodes (and the robot's body on its frames); then
``viz/tf`` (map -> base_link from the true pose, map -> base_link_estimate from localisation,
every ``--tf-every`` ticks), ``viz/scene`` (the person and the cups, when they change) and
``viz/log`` (every decision, executed action and fault). ``layers launch ... --record`` starts
it, so that a recording opens in Foxglove with a 3D view and a log as it is (the layout is
``layers/viz/foxglove-layout.json``). It consumes nothing a layer produces for another layer's use
and nothing consumes what it publishes.
"""

from __future__ import annotations

import argparse
import logging
from typing import Any, Callable

from layers import kb
from layers.transport.bus import Bus, Handle
from layers.transport.messages import Decision, Executed, FaultEvent, Localization, TruthCup, TruthIntent, TruthRobotPose
from layers.transport.node import Node, started
from layers.viz import scene

log = logging.getLogger(__name__)


class VizNode(Node):
    """Turns the run's truth and decisions into Foxglove messages (module docstring)."""

    name = "viz"

    def __init__(self, cells, nodes, tf_every: int = 2) -> None:
        self.cells, self.nodes, self.tf_every = cells, nodes, max(1, int(tf_every))
        self.bus: Bus | None = None
        self._handles: list[Handle] = []
        self._poses = 0
        self._locs = 0

    def start(self, bus: Bus) -> None:
        self.bus = bus
        bus.publish("viz/map", scene.map_update(0, self.cells, self.nodes))
        subs: tuple[tuple[str, type[Any], Callable[[Any], None]], ...] = (("sim/truth/robot_pose", TruthRobotPose, self._on_pose),
                ("control/localization", Localization, self._on_localization),
                ("sim/truth/intent", TruthIntent, lambda m: bus.publish("viz/scene", scene.person_update(m))),
                ("sim/truth/cup", TruthCup, lambda m: bus.publish("viz/scene", scene.cup_update(m))),
                ("reasoner/decision", Decision, lambda m: bus.publish("viz/log", scene.decision_log(m))),
                ("sequencer/executed", Executed, lambda m: bus.publish("viz/log", scene.executed_log(m))))
        self._handles = [bus.subscribe(k, kind, cb) for k, kind, cb in subs]
        self._handles.append(bus.subscribe_raw("faults/**", self._on_fault))

    def _on_pose(self, m: TruthRobotPose) -> None:
        self._poses += 1
        if self._poses % self.tf_every == 1 or self.tf_every == 1:
            started(self.bus, self.name).publish("viz/tf", scene.robot_tf(m))

    def _on_localization(self, m: Localization) -> None:
        self._locs += 1
        if self._locs % self.tf_every == 1 or self.tf_every == 1:
            started(self.bus, self.name).publish("viz/tf", scene.estimate_tf(m))

    def _on_fault(self, key: str, data: bytes) -> None:
        from layers.transport import codec, registry

        try:
            m = codec.decode(data, FaultEvent, registry.stream_for(key).max_bytes)
        except codec.DecodeError as e:
            started(self.bus, self.name).diagnostics.count_rejected(key, e.reason, str(e))
            return
        started(self.bus, self.name).publish("viz/log", scene.fault_log(key, m))

    def close(self) -> None:
        for h in reversed(self._handles):
            h.close()
        self._handles.clear()


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The viz process's own flags."""
    parser.add_argument("--tf-every", type=int, default=2, metavar="N",
                        help="publish the robot's transforms every N ticks (default: %(default)s, 10 Hz)")


def make_node(args: argparse.Namespace) -> VizNode:
    """``layers run viz --scenario waiter``."""
    sc = kb.load(kb.find(args.scenario))
    cells = [(c.category, c.x_min_m, c.x_max_m, c.y_min_m, c.y_max_m) for c in sc.regions.cells] if sc.regions else []
    nodes = {n.name: (n.x_m, n.y_m) for n in sc.navigation.nodes} if sc.navigation else {}
    return VizNode(cells, nodes, args.tf_every)
