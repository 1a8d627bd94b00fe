"""The filter process: measurements and executed actions in, features and belief out at 20 Hz.

``layers run filter --scenario waiter --mode fpomdp|pomdp|mdp`` (the runtime calls
:func:`add_arguments` and :func:`make_node`). The node subscribes to

- ``control/localization``, ``control/speech``, ``control/activity``, ``control/force_torque``
  (the measurements of the feature filters),
- ``sequencer/executed`` (the robot act ``u`` of the HMMs, grasp and place outcomes, and the
  decision step of the classic POMDP),
- ``faults/effect/*/*``: a link fault that loses or holds back a measurement stream's reports
  (:data:`~layers.transport.fault_injector.HOLDING`) has touched one; while it lasts, ticks do
  not wait for that stream (:meth:`~layers.filter.schedule.Schedule.unwait`), so that in
  lockstep a dropped or delayed report does not stall the run until the simulator's watchdog;
- ``clock``: on every tick it advances the filters to the clock's time and publishes
  ``filter/features`` then ``filter/belief``, both stamped with the clock's ``stamp_ns`` (the
  simulator at ``--rate max`` waits for that belief before its next tick).

Inputs are not applied as they arrive but at the tick their stamp falls in, in stamp order
(:mod:`layers.filter.schedule`: a tick waits for the 20 Hz measurements stamped up to it;
executed actions count from the tick after their stamp), so the result
does not depend on the order in which messages of different processes arrive, and a recording
reproduces it (``layers replay FILE --check``).

Payloads that do not decode are rejected by the transport before the callbacks. The node also
rejects what decodes but makes no sense to the kb (an utterance or activity it does not know,
a measurement that makes every state impossible, an action it does not know, a clock going
backwards, a measurement no newer than the last one of its sensor: a duplicate or one out of order): each is counted with ``bus.diagnostics.count_rejected(key, reason, message)``,
logged, and the filters keep their last good state. Staleness goes in the features message's
``stale`` field; the node also logs each change. The counters reach ``diagnostics/filter`` through the
process runner (:mod:`layers.runtime.process`), which publishes them every wall second.
"""

from __future__ import annotations

import argparse
import logging
from typing import Any, Callable
from pathlib import Path

import numpy as np

from layers import kb
from layers.controllers import DEFAULT, controller
from layers.filter import features as features_mod
from layers.filter.modes import MODES, Mode, make
from layers.filter.tracker import Rejected, TimeConfig
from layers.filter.schedule import SPORADIC, Schedule, Tick
from layers.kb.scenario import ActSource
from layers.transport.bus import Bus, Handle
from layers.transport.fault_injector import EFFECTS, Unwaited
from layers.transport.messages import (
    Activity, Belief, Clock, Executed, FaultEvent, Features, ForceTorque, Localization, SkillGoal, SkillStatus,
    Speech,
)
from layers.transport.node import Node, started

log = logging.getLogger(__name__)


class FilterNode(Node):
    """Drives one :class:`~layers.filter.modes.Mode` from the bus."""

    name = "filter"

    def __init__(self, mode: Mode) -> None:
        self.mode = mode
        self.bus: Bus | None = None
        self.stale: tuple[str, ...] = ()
        self.ticks = 0
        self.acts = mode.tracker.acts_from()     # the skills whose goals say the robot's acts
        self.schedule = Schedule(sporadic=SPORADIC + tuple(k for a in self.acts for k in _act_keys(a.skill)))
        self._said: dict[str, str] = {}          # goal id -> the act it says, until it ends
        self._unwaited = Unwaited(self.schedule.periodic)
        self._handles: list[Handle] = []

    # -- wiring -------------------------------------------------------------------------------
    def start(self, bus: Bus) -> None:
        self.bus = bus
        subs: tuple[tuple[str, type[Any], Callable[[Any], None]], ...] = (
            ("control/localization", Localization, self._on_localization),
            ("control/speech", Speech, self._on_speech),
            ("control/activity", Activity, self._on_activity),
            ("control/force_torque", ForceTorque, self._on_force_torque),
            ("sequencer/executed", Executed, self._on_executed),
            (EFFECTS, FaultEvent, self._on_fault_effect),
            ("clock", Clock, self._on_clock),
        )
        for source in self.acts:
            goal, status = _act_keys(source.skill)
            subs += ((goal, SkillGoal, self._goal_input(goal, source)), (status, SkillStatus, self._status_input(status)))
        for key, kind, callback in subs:
            self._handles.append(bus.subscribe(key, kind, callback))
        log.info("filter (%s) started on namespace '%s'", self.mode.name, bus.namespace)

    def close(self) -> None:
        for h in reversed(self._handles):
            h.close()
        self._handles.clear()

    def _guard(self, key: str, apply) -> None:
        """Run ``apply``; a :class:`Rejected` is counted, logged, and the state is kept."""
        try:
            apply()
        except Rejected as e:
            started(self.bus, self.name).diagnostics.count_rejected(key, e.reason, str(e))
            log.warning("rejected on '%s': %s", key, e)

    # -- callbacks ----------------------------------------------------------------------------
    # Inputs are applied at the tick their stamp falls in, in stamp order, not on arrival
    # (layers/filter/schedule.py): the result does not depend on the order in which messages of
    # different processes arrive, so a recording reproduces it (``layers replay FILE --check``).
    def _input(self, key: str, stamp_ns: int, apply) -> None:
        if key in self.schedule.periodic and stamp_ns <= self.schedule.latest.get(key, -1):
            # one report per tick and sensor, in order: another one as old is a duplicate (or came
            # out of order) and would count its evidence twice
            e = Rejected("duplicate or out of order", f"stamped {stamp_ns}, not after {self.schedule.latest[key]}")
            started(self.bus, self.name).diagnostics.count_rejected(key, e.reason, str(e))
            return
        self._run(self.schedule.add(key, stamp_ns, apply))

    def _run(self, ticks: list[Tick]) -> None:
        for tick in ticks:
            for key, apply in tick.inputs:
                self._guard(key, apply)
            self._guard("clock", lambda: self._tick(tick.stamp_ns))

    def _on_localization(self, m: Localization) -> None:
        self._input("control/localization", m.stamp_ns,
                    lambda: self.mode.on_localization(m.stamp_ns, (m.x_m, m.y_m, m.yaw_rad), m.covariance))

    def _on_speech(self, m: Speech) -> None:
        self._input("control/speech", m.stamp_ns,
                    lambda: self.mode.on_labels("speech", m.stamp_ns, m.utterances, m.probs, m.heard))

    def _on_activity(self, m: Activity) -> None:
        self._input("control/activity", m.stamp_ns,
                    lambda: self.mode.on_labels("activity", m.stamp_ns, m.activities, m.probs, m.seen))

    def _on_force_torque(self, m: ForceTorque) -> None:
        def refuse() -> None:
            raise Rejected("wrench frame", f"frame '{m.frame}', expected '{GRAVITY_FRAME}' (z up)")

        if m.frame != GRAVITY_FRAME:  # the holding filter reads the load off -fz; refused on arrival
            self._guard("control/force_torque", refuse)
            self._input("control/force_torque", m.stamp_ns, lambda: None)  # delivered: no tick waits for it
            return
        self._input("control/force_torque", m.stamp_ns,
                    lambda: self.mode.on_force_torque(m.stamp_ns, (*m.force_n, *m.torque_nm)))

    def _goal_input(self, key: str, source: ActSource) -> Callable[[SkillGoal], None]:
        return lambda m: self._input(key, m.stamp_ns, lambda: self._on_goal(m, source))

    def _status_input(self, key: str) -> Callable[[SkillStatus], None]:
        return lambda m: self._input(key, m.stamp_ns, lambda: self._on_skill(m))

    def _on_goal(self, m: SkillGoal, source: ActSource) -> None:
        """A goal of an act skill: remember what it will say or do (done when it succeeds)."""
        if m.cancel:
            self._said.pop(m.goal_id, None)
            return
        value = m.params.get(source.param)
        if not isinstance(value, str):
            raise Rejected("act without its parameter", f"goal {m.goal_id} of {m.skill} has no string '{source.param}'")
        self._said[m.goal_id] = source.act(value)

    def _on_skill(self, m: SkillStatus) -> None:
        """The act skill's status: the robot has said it when the goal succeeds."""
        if m.state in ("succeeded", "failed", "aborted"):
            act = self._said.pop(m.goal_id, None)
            if act is not None and m.state == "succeeded":
                self.mode.on_act(m.stamp_ns, act)

    def _on_executed(self, m: Executed) -> None:
        self._input("sequencer/executed", m.stamp_ns,
                    lambda: self.mode.on_executed(m.action, m.outcome, m.start_ns, m.end_ns))

    def _on_fault_effect(self, m: FaultEvent) -> None:
        """A fault's effect report: the streams it loses or holds back are not waited for while it lasts."""
        if self._unwaited.take(m, started(self.bus, self.name).diagnostics):
            self._run(self.schedule.unwait(k for k in self.schedule.periodic if k in self._unwaited))

    def _on_clock(self, m: Clock) -> None:
        last = self.schedule.last_clock_ns
        if last is not None and m.stamp_ns <= last:
            if m.stamp_ns < last:  # an equal stamp is the latched clock seen again
                e = Rejected("clock went backwards", f"{m.stamp_ns} < {last}")
                started(self.bus, self.name).diagnostics.count_rejected("clock", e.reason, str(e))
                log.warning("rejected on 'clock': %s", e)
            return
        self._run(self.schedule.clock(m.stamp_ns))

    def _tick(self, now_ns: int) -> None:
        report, b = self.mode.tick(now_ns)
        if report.stale != self.stale:
            log.warning("stale features at %d ns: %s", now_ns, list(report.stale) or "none")
            self.stale = report.stale
        bus = started(self.bus, self.name)
        bus.publish("filter/features", Features(stamp_ns=now_ns, features=report.state.to_dict(),
                                                stale=tuple(report.stale)))
        b = np.asarray(b, dtype=float)
        bus.publish("filter/belief", Belief(stamp_ns=now_ns, states=self.mode.tracker.ff.fusion.states,
                                            probs=tuple(float(v) for v in b / b.sum())))
        self.ticks += 1


# -- process -------------------------------------------------------------------------------------


def build_node(scenario: Path | str, mode: str = "fpomdp", config: TimeConfig = TimeConfig()) -> FilterNode:
    """A filter node for ``scenario`` (a directory or a shipped name) in ``mode``."""
    sc = kb.load(kb.find(scenario))
    ff = features_mod.build(sc)
    model = kb.compile_model(sc)[0] if mode in ("pomdp", "mdp") else None
    return FilterNode(make(mode, ff, model, config))


def _act_keys(skill: str) -> tuple[str, str]:
    return f"control/skill/{skill}/goal", f"control/skill/{skill}/status"


GRAVITY_FRAME = "wrist_gravity"
"""The wrench axes the holding filter needs: the map's, z up (see messages.ForceTorque)."""

def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The filter's own flags (the run's ``--scenario`` and ``--controller``, which picks the mode,
    come from the process registry)."""
    parser.add_argument("--filter-mode", dest="filter_mode", choices=MODES, default=None,
                        help="override the controller's mode: fused feature filters (fpomdp), classic Bayes "
                             "update with the kb model (pomdp), or its most likely state (mdp)")
    parser.add_argument("--stale-after-s", type=float, default=1.0,
                        help="a feature whose sensor is silent this long is reported stale (default: %(default)s)")
    parser.add_argument("--location-diffusion", type=float, default=0.05, metavar="M2_PER_S",
                        help="growth of a stale localisation's x and y variances, m^2/s (default: %(default)s)")


def make_node(args: argparse.Namespace) -> Node:
    """The filter node from the flags of :func:`add_arguments`."""
    config = TimeConfig(stale_after_ns=int(round(getattr(args, "stale_after_s", 1.0) * 1e9)),
                        location_diffusion_m2_per_s=getattr(args, "location_diffusion", 0.05))
    mode = getattr(args, "filter_mode", None) or controller(getattr(args, "controller", DEFAULT)).filter_mode
    return build_node(args.scenario, mode, config)
