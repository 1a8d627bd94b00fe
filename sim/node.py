"""The ``sim`` process: the PyBullet world on the bus; it owns simulated time (DESIGN.md, "Time").

:class:`SimNode` is a :class:`~layers.transport.node.Driver`. Each :meth:`SimNode.step` is one
20 Hz control tick (50 ms of simulated time):

1. the skill goals received since the last tick (``control/skill/*/goal``) are submitted to the
   :class:`~layers.control.skills.SkillServer` of :mod:`sim.skills`, at the time ``t`` they
   arrived in; a goal with ``cancel`` halts that goal; a goal's ``timeout_ns`` budget aborts it
   once spent; then every active skill is stepped at ``t`` (skills act before the physics);
2. :meth:`sim.world.World.tick` advances to ``t + 50 ms``;
3. everything of the tick is published, the clock last, so that a consumer which acts on the
   clock has the tick's data already: ground truth (``intent`` when it changes, ``absent``
   while nobody is there; each ``utterance`` that ended, with the distance and noise it was
   said in; ``gesture`` when it changes or the camera looks at it (``seen``), with distance and
   occlusion; each ``cup`` when it moves by more than :data:`CUP_MOVED_M` or changes hands;
   last ``robot_pose``, every tick, which closes the tick's truth: one publisher and one
   priority keep their order, while the clock, at a higher priority, may overtake them),
   ``control/localization`` (EKF mean and full
   covariance), ``control/force_torque``, ``control/skill/{name}/status`` for every status the
   server produced (stamped ``t``), then ``clock`` (``t + 50 ms``). The person is ``person``
   (one at a time), the cups ``cup0``, ``cup1`` ... (the layout's order).

The recognisers are not run here: ``sim/truth/utterance`` and ``sim/truth/gesture`` carry what
:mod:`sim.recognizer_node` needs to produce ``control/speech`` and ``control/activity``.

:meth:`SimNode.run` paces the ticks: ``--rate R`` keeps simulated time at most at R x the wall
clock (the only wall-clock use besides transport timeouts), ``--rate max`` runs as fast as it can,
and at either it never outruns its consumers (:func:`layers.clock.lockstep`: at every rate but
real time, ``--rate 1``, where the simulator runs free as the world does): after each tick it
waits for the ``filter/belief`` (or the filter's
``filter/features``, which comes just before it: a lost belief does not stall the run) and the
``sequencer/status`` stamped with that tick's clock (the sequencer ends every tick with one,
after the tick's skill goals), each unless its process is not alive or a fault reported on
``faults/effect/*/*`` loses or holds back the clock or every output that would say it answered
(:class:`~layers.transport.fault_injector.Unwaited`), at most
``belief_timeout_s`` wall seconds in all (a timeout is counted in :attr:`SimNode.belief_timeouts`
and in the bus diagnostics as ``filter/belief: belief wait timeout`` or ``sequencer/status:
...``). So a goal decided at tick T is taken at T + 1 whatever the wall-clock speed, and a run
at ``--rate 4`` or ``--rate max`` is one run, only faster or slower. Free running (``--rate 1``), a
consumer that has not answered a tick when the next one is due missed it: counted in
:attr:`SimNode.missed` and in the diagnostics (``filter/belief: missed a tick``), which ``layers
launch`` reports. A simulator started in a running system (a restart) resumes at its consumers' latest tick
(:meth:`SimNode._resume`). ``--minutes M`` ends the run: :meth:`step`
returns False once M simulated minutes have passed, and :meth:`run` returns.
"""

from __future__ import annotations

import argparse
import collections
import dataclasses
import logging
import math
import os
import sys
import threading
import time

import numpy as np

from layers import clock
from layers.control.skills import SkillGoal as Goal, SkillServer, SkillStatus as Status
from layers.kb import Scenario, find, load
from layers.transport import keyexpr, registry
from layers.transport.bus import Bus, Handle
from layers.transport.fault_injector import EFFECTS, Unwaited
from layers.transport.messages import (Belief, Clock, FaultEvent, Features, ForceTorque, Localization, SequencerStatus,
                                       SkillGoal, SkillStatus, TruthCup, TruthGesture, TruthIntent, TruthRobotPose,
                                       TruthUtterance)
from layers.transport.node import Driver
from sim.layout import Layout
from sim.people import HumanBehaviour
from sim.scenario import check_vocabulary, layout_for
from sim.worlds import WorldSpec, world_for
from sim.skills import skill_server
from sim.world import Measurements, World, WorldConfig

log = logging.getLogger(__name__)

HUMAN = "person"
"""Name of the (one) simulated person in truth messages."""

CUP_MOVED_M = 0.005
BELIEF_TIMEOUT_S = 30.0
"""A watchdog for a consumer that is alive but hung: on a loaded machine a tick may take seconds,
and proceeding without it would make the run depend on the wall clock."""
MISSED = "missed a tick"
"""The diagnostics reason of a tick a consumer had not answered when the next was due (free running)."""
OUTPUTS = {"filter": ("filter/belief", "filter/features"), "sequencer": ("sequencer/status",)}
"""The processes whose output for a tick ``--rate max`` waits for, and every key whose message
stamped with a tick says that process answered it."""
CONSUMERS = {p: keys[0] for p, keys in OUTPUTS.items()}
"""Each of them by its main output (the key its diagnostics name)."""



class SimNode(Driver):
    """The simulated robot, its room and its person, publishing on a bus (module docstring)."""

    name = "sim"

    def __init__(self, layout: Layout | None = None, behaviour: HumanBehaviour | None = None, seed: int = 0,
                 rate: float | None = 1.0, minutes: float | None = None, gui: bool = False,
                 belief_timeout_s: float = BELIEF_TIMEOUT_S, config: WorldConfig | None = None,
                 world: WorldSpec | None = None) -> None:
        if rate is not None and not (rate > 0 and math.isfinite(rate)):
            raise ValueError(f"sim: rate must be a positive number of simulated seconds per wall second "
                             f"or None (as fast as possible), got {rate!r}")
        if minutes is not None and not minutes > 0:
            raise ValueError(f"sim: minutes must be > 0, got {minutes!r}")
        base = config or WorldConfig()
        kw = {"gui": gui or base.gui, "recognizers": False}
        if kw["gui"]:
            check_display()
        if world is not None:
            kw.update(behaviour=world.behaviour, noise=world.noise, occlusion=world.occlusion,
                      speech_accuracy=world.speech, activity_accuracy=world.activity,
                      clear_after_s=world.clear_after_s)
        if behaviour is not None:
            kw["behaviour"] = behaviour
        self.config = dataclasses.replace(base, **kw)
        self.layout, self.seed, self.rate = layout, seed, rate
        self.end_ns = None if minutes is None else int(round(minutes * 60e9))
        self.belief_timeout_s = belief_timeout_s
        self.lockstep = clock.lockstep(rate)
        self.world: World | None = None
        self.server: SkillServer | None = None
        self.bus: Bus | None = None
        self.belief_timeouts = 0
        self.missed = {p: 0 for p in CONSUMERS}
        """Free running (``--rate 1``): per consumer, the ticks it had not answered when the next was due."""
        self.clock_ns = 0
        self._goals: collections.deque[SkillGoal] = collections.deque()
        self._deadlines: dict[tuple[str, str], int] = {}
        self._handles: list[Handle] = []
        self._cond = threading.Condition()
        self._done_ns = {p: -1 for p in CONSUMERS}   # the latest tick each consumer has answered
        self._clock_seen_ns = -1                         # the latest clock of a previous simulator
        self._alive: set[str] = set()
        self._last: dict[str, object] = {}
        self._unwaited = Unwaited(("clock",) + tuple(k for keys in OUTPUTS.values() for k in keys))
        """Faults that lose or hold back the clock, or every output of a consumer: not waited for."""

    # ---- life cycle ------------------------------------------------------------------------
    def start(self, bus: Bus) -> None:
        self.bus = bus
        self.world = World(self.layout, self.config, self.seed)
        self.server = skill_server(self.world)
        self.clock_ns = self.world.now_ns
        previous = bus.subscribe("clock", Clock, self._on_clock)   # the latched clock of a simulator before this one
        self._handles = [bus.subscribe("control/skill/*/goal", SkillGoal, self._goals.append),
                         bus.subscribe("filter/belief", Belief, lambda m: self._on_done("filter", m.stamp_ns)),
                         bus.subscribe("filter/features", Features, lambda m: self._on_done("filter", m.stamp_ns)),
                         bus.subscribe("sequencer/status", SequencerStatus,
                                       lambda m: self._on_done("sequencer", m.stamp_ns)),
                         bus.subscribe(EFFECTS, FaultEvent, self._on_fault_effect),
                         bus.watch_alive(self._on_alive)]
        for process in bus.alive():   # the watch reports the present tokens later, maybe after the first tick
            self._on_alive(process, True)
        self._resume()
        previous.close()
        log.info("sim: seed %d, rate %s, %s", self.seed, "max" if self.rate is None else f"{self.rate:g}x",
                 "no end" if self.end_ns is None else f"{self.end_ns * 1e-9:g} s")

    def _on_clock(self, m: Clock) -> None:
        with self._cond:
            self._clock_seen_ns = max(self._clock_seen_ns, m.stamp_ns)

    def _resume(self) -> None:
        """A simulator that (re)starts in a running system goes on after the latest tick there
        was: the latest its consumers answered (the latched belief, features and sequencer status,
        received when subscribing) or its predecessor published (the latched clock), so that
        simulated time never goes back nor repeats a tick; its world starts afresh."""
        with self._cond:
            last = max(max(self._done_ns.values()), self._clock_seen_ns)
        if last >= self.world.now_ns:
            hz = self.config.tick_hz
            self.world.state.tick = last * hz // 1_000_000_000 + 1   # the first tick after it
            self.clock_ns = self.world.now_ns
            log.warning("sim: resuming at %.2f s of simulated time (the system's latest tick)", self.clock_ns * 1e-9)
            if self.end_ns is not None and self.clock_ns >= self.end_ns:
                log.warning("sim: the run's %.1f s are over already", self.end_ns * 1e-9)

    def close(self) -> None:
        if self.world is None:
            return
        try:
            if self.bus is not None and self.server is not None:
                self._publish_statuses(self.server.halt_all(self.world.now_ns, "simulator shut down"))
        except RuntimeError as e:          # the bus is closed already
            log.debug("final statuses not published: %s", e)
        for h in reversed(self._handles):
            h.close()
        self._handles.clear()
        self.world.close()
        self.world = None

    @property
    def done(self) -> bool:
        return self.end_ns is not None and self.clock_ns >= self.end_ns

    # ---- one tick --------------------------------------------------------------------------
    def step(self) -> bool:
        """One control tick (module docstring); False once the run's duration is up."""
        if self.done:
            return False
        w, t = self.world, self.world.now_ns
        statuses = self._take_goals(t)
        for (skill, gid), deadline in list(self._deadlines.items()):
            if t >= deadline:
                del self._deadlines[(skill, gid)]
                statuses += self.server.cancel(skill, gid, t, "timeout: goal budget spent")
        statuses += self.server.step(t)
        for s in statuses:
            if s.state.terminal:
                self._deadlines.pop((s.skill, s.goal_id), None)
        m = w.tick()
        self._publish_truth(m)
        self._publish_measurements(m)
        self._publish_statuses(statuses)
        self.clock_ns = m.stamp_ns
        self.bus.publish("clock", Clock(stamp_ns=m.stamp_ns, rate=0.0 if self.rate is None else self.rate))
        return not self.done

    def _take_goals(self, t: int) -> list[Status]:
        out: list[Status] = []
        while self._goals:
            g = self._goals.popleft()
            if g.cancel:
                reason = g.params.get("reason", "cancelled")
                out += self.server.cancel(g.skill, g.goal_id, t, reason if isinstance(reason, str) else "cancelled")
                self._deadlines.pop((g.skill, g.goal_id), None)
                continue
            got = self.server.submit(Goal(g.skill, g.goal_id, dict(g.params)), t)
            out += got
            if g.timeout_ns > 0 and any(s.goal_id == g.goal_id and s.state.value == "accepted" for s in got):
                self._deadlines[(g.skill, g.goal_id)] = t + g.timeout_ns
        return out

    def _publish_statuses(self, statuses: list[Status]) -> None:
        for s in statuses:
            try:
                key = f"control/skill/{registry.check_process(s.skill)}/status"
            except keyexpr.KeyExprError as e:
                self.bus.diagnostics.count_rejected("control/skill/*/goal", "skill name is not a key chunk", str(e))
                log.warning("goal %s: %s", s.goal_id, e)
                continue
            self.bus.publish(key, SkillStatus(stamp_ns=s.stamp_ns, goal_id=s.goal_id, skill=s.skill,
                                              state=s.state.value, reason=s.reason))

    def _publish_measurements(self, m: Measurements) -> None:
        x, y, yaw = (float(v) for v in m.pose_mean)
        cov = (m.pose_cov + m.pose_cov.T) / 2
        self.bus.publish("control/localization", Localization(
            stamp_ns=m.stamp_ns, x_m=x, y_m=y, yaw_rad=yaw,
            covariance=tuple(tuple(float(v) for v in row) for row in cov)))
        # the sensor measures in its own frame; published in gravity-aligned axes at the wrist
        # (frame "wrist_gravity"), so that a consumer reads the load off -fz whatever the arm's pose
        _, R = self.world.hand_pose()
        f, tq = R @ m.wrench[:3], R @ m.wrench[3:]
        self.bus.publish("control/force_torque", ForceTorque(
            stamp_ns=m.stamp_ns, force_n=tuple(float(v) for v in f), torque_nm=tuple(float(v) for v in tq),
            frame="wrist_gravity"))

    def _publish_truth(self, m: Measurements) -> None:
        tr, now, pub = m.truth, m.stamp_ns, self.bus.publish
        intent = tr.intent if tr.person_present else "absent"
        people = self.world.people
        if self._changed("intent", (intent, people.episode)):
            x, y = self.world.layout.person_spot
            pub("sim/truth/intent", TruthIntent(stamp_ns=now, human=HUMAN, intent=intent, person=people.episode,
                                                reason="" if tr.person_present else people.left_why, x_m=x, y_m=y))
        dist = float(tr.person_distance_m)
        for e in m.events:
            if e.kind == "utterance":
                pub("sim/truth/utterance", TruthUtterance(stamp_ns=now, human=HUMAN, utterance=e.value,
                                                          distance_m=dist, noise=float(tr.noise)))
        if self._changed("gesture", tr.gesture) or m.gesture_seen:
            pub("sim/truth/gesture", TruthGesture(stamp_ns=now, human=HUMAN, gesture=tr.gesture, distance_m=dist,
                                                  occlusion=float(tr.occlusion), seen=m.gesture_seen))
        for i, p in enumerate(tr.cups):
            held = "robot" if tr.holding == i else "nobody"
            last = self._last.get(f"cup{i}")
            if last is None or last[1] != held or np.linalg.norm(np.subtract(p, last[0])) > CUP_MOVED_M:
                self._last[f"cup{i}"] = (p, held)
                on = "" if held != "nobody" else self.world.standing_on(p)
                pub("sim/truth/cup", TruthCup(stamp_ns=now, cup=f"cup{i}", x_m=p[0], y_m=p[1], z_m=p[2], held_by=held,
                                              on=on))
        # last: it closes the tick's truth (one publisher, one priority: it arrives after the rest)
        pub("sim/truth/robot_pose", TruthRobotPose(stamp_ns=now, x_m=tr.pose[0], y_m=tr.pose[1], yaw_rad=tr.pose[2]))

    def _changed(self, what: str, value: object) -> bool:
        if self._last.get(what) == value:
            return False
        self._last[what] = value
        return True

    # ---- pacing ----------------------------------------------------------------------------
    def _on_done(self, process: str, stamp_ns: int) -> None:
        with self._cond:
            self._done_ns[process] = max(self._done_ns[process], stamp_ns)
            self._cond.notify_all()

    def _on_fault_effect(self, m: FaultEvent) -> None:
        with self._cond:
            self._unwaited.take(m, self.bus.diagnostics)
            self._cond.notify_all()

    def _waited(self, process: str) -> bool:
        """Whether a tick waits for ``process``: it is alive, and no fault loses or holds back the
        clock it answers or every output that says it answered (call with the condition held)."""
        return (process in self._alive and "clock" not in self._unwaited
                and not all(k in self._unwaited for k in OUTPUTS[process]))

    def _on_alive(self, process: str, alive: bool) -> None:
        with self._cond:
            (self._alive.add if alive else self._alive.discard)(process)
            self._cond.notify_all()

    def wait_for_consumers(self, stamp_ns: int, stop: threading.Event | None = None) -> bool:
        """Wait (wall clock) until every alive consumer (:data:`CONSUMERS`) has answered the tick
        ``stamp_ns`` (a belief or a status stamped >= it).

        True at once if none is alive; False after :attr:`belief_timeout_s` (counted), or when
        ``stop`` is set.
        """
        deadline = time.monotonic() + self.belief_timeout_s
        with self._cond:
            while True:
                waiting = [p for p in CONSUMERS if self._waited(p) and self._done_ns[p] < stamp_ns]
                if not waiting:
                    return True
                left = deadline - time.monotonic()
                if left <= 0:
                    self.belief_timeouts += 1
                    for p in waiting:
                        self.bus.diagnostics.count_rejected(
                            CONSUMERS[p], f"{p} wait timeout" if p != "filter" else "belief wait timeout",
                            f"nothing on {CONSUMERS[p]} stamped {stamp_ns} within {self.belief_timeout_s:g} s; "
                            "proceeding")
                    log.warning("no %s for t = %.2f s within %.1f s: proceeding",
                                " or ".join(CONSUMERS[p] for p in waiting), stamp_ns * 1e-9, self.belief_timeout_s)
                    return False
                if stop is not None and stop.is_set():
                    return False
                self._cond.wait(min(left, 0.05))

    def _count_missed(self, stamp_ns: int) -> None:
        """Free running, the next tick is due: every alive consumer that has not answered the
        tick ``stamp_ns`` yet missed it (counted, and in the diagnostics: ``layers launch``
        reports them)."""
        with self._cond:
            late = [p for p in CONSUMERS if p in self._alive and self._done_ns[p] < stamp_ns]
        for p in late:
            self.missed[p] += 1
            self.bus.diagnostics.count_rejected(CONSUMERS[p], MISSED, f"{p} had not answered t = {stamp_ns} ns "
                                                f"when the next tick was due (free running)")

    def run(self, bus: Bus, stop: threading.Event) -> None:
        """Start, tick at most at ``rate`` and (:attr:`lockstep`) no faster than the consumers
        answer, until done or stopped, close."""
        self.start(bus)
        dt_s = 1.0 / self.config.tick_hz
        try:
            t0, k = time.monotonic(), 0
            while not stop.is_set():
                more = self.step()
                k += 1
                if not more:
                    if self.lockstep:  # the last tick is answered too, so a run ends the same way
                        self.wait_for_consumers(self.clock_ns, stop)
                    log.info("sim: %.1f s of simulated time done", self.clock_ns * 1e-9)
                    break
                if self.lockstep:
                    self.wait_for_consumers(self.clock_ns, stop)
                if self.rate is None:
                    continue
                delay = t0 + k * dt_s / self.rate - time.monotonic()
                if delay > 0:
                    stop.wait(delay)
                elif delay < -1.0:            # more than a second behind: do not race to catch up
                    log.warning("sim: %.1f s behind rate %gx; resetting the schedule", -delay, self.rate)
                    t0, k = time.monotonic(), 0
                if not self.lockstep:
                    self._count_missed(self.clock_ns)
        finally:
            self.close()


# ---- process -------------------------------------------------------------------------------

def check_display(environ=os.environ) -> None:
    """PyBullet's window needs a display; without one its GUI connection ends the process
    (exit 1, no message), so this says why first."""
    if sys.platform.startswith("linux") and not (environ.get("DISPLAY") or environ.get("WAYLAND_DISPLAY")):
        raise ValueError("sim: --gui needs a display, and neither DISPLAY nor WAYLAND_DISPLAY is set "
                         "(run without --gui for the headless simulator, or under xvfb-run)")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The simulator's own flags (the run flags come from the process registry); example:
    ``layers run sim --scenario waiter --rate max --minutes 5``."""
    parser.add_argument("--gui", action="store_true", help="open PyBullet's window")
    parser.add_argument("--belief-timeout", type=float, default=BELIEF_TIMEOUT_S, metavar="S",
                        help="wall seconds to wait for a tick's belief and sequencer status before going on without "
                             "them (a watchdog; every rate but 1; default %(default)s)")


def load_scenario(name: str) -> Scenario:
    """A kb scenario by directory (``kb/waiter``) or by name (``waiter``, under the repository's ``kb/``)."""
    return load(find(name))


def make_node(args: argparse.Namespace) -> SimNode:
    """``layers run sim``: the world of ``--scenario``, checked against the recognisers' vocabulary."""
    scenario = load_scenario(getattr(args, "scenario", None) or "waiter")
    check_vocabulary(scenario)
    return SimNode(layout_for(scenario), world=world_for(scenario, getattr(args, "world", None)),
                   seed=getattr(args, "seed", 0) or 0,
                   rate=getattr(args, "rate", 1.0), minutes=getattr(args, "minutes", None),
                   gui=bool(getattr(args, "gui", False)),
                   belief_timeout_s=getattr(args, "belief_timeout", BELIEF_TIMEOUT_S))
