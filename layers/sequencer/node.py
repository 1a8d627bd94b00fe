"""The ``sequencer`` process: the executive (:mod:`layers.sequencer.executive`) on a bus.

``layers run sequencer --scenario waiter --controller fpomdp`` loads the scenario's actions and
``programs.toml``, and then

- consumes ``clock`` (each message is one tick), ``filter/belief``, ``filter/features`` and
  ``control/skill/*/status``; while a ``filter`` process is alive, the tick of a clock waits
  for the belief (``fsm``: the feature state) stamped with it, so it decides on the belief of
  that tick whatever the order of arrival (a newer clock runs a waiting tick first), except
  while a fault reported on ``faults/effect/*/*`` loses or holds back that output
  (:class:`~layers.transport.fault_injector.Unwaited`), so that in lockstep it never stalls the run;
- queries ``reasoner/decide`` with the latest belief each time a program has finished
  (``--decide-timeout`` wall seconds; :data:`WATCHDOG_S` when the clock's rate says the simulator
  waits for the sequencer anyway, :func:`layers.clock.lockstep`: every rate but real time; no
  answer: the safe action, then ask again);
- publishes ``control/skill/{skill}/goal`` (a cancel is the goal's id with ``cancel=True`` and
  the reason in ``params["reason"]``) and every finished action on ``sequencer/executed`` as
  they happen, and at the end of each tick, on ``sequencer/status``, every node state change of
  the tick, or, on a tick without one, the executive's own state (``node_path`` empty: the
  program it runs, or idle). So every tick ends with a status stamped with it, published after
  the tick's goals and executed actions (which travel at a higher priority): the simulator at
  ``--rate max`` waits for it before its next tick, so a goal decided at tick T starts at T
  whatever the wall-clock speed.

``--controller fsm`` asks no reasoner: it runs the ``fsm`` program on the feature state.
``--stale-after S`` (simulated seconds) bounds the age of a usable belief.
"""

from __future__ import annotations

import argparse
import logging
import time
from pathlib import Path
from typing import Any, Callable, Mapping, cast

from layers import clock, controllers
from layers.sequencer.executive import Choice, Config, Executive, Snapshot, Step
from layers.sequencer.program import Program
from layers.sequencer.tick import StartGoal
from layers.transport.bus import Bus, Handle, QueryError, QueryTimeout
from layers.transport.fault_injector import EFFECTS, Unwaited
from layers.transport.messages import (
    Belief, Clock, DecideRequest, Decision, Executed, FaultEvent, Features, Outcome, SequencerStatus, SkillGoal,
    SkillStatus,
)
from layers.transport.node import Node, started

log = logging.getLogger(__name__)

DECIDE_TIMEOUT_S = 0.5
SKILL_SERVER = "sim"
"""The process that serves the skills: when it goes away, the decided program is halted (the safe
action runs, then the sequencer asks again once the clock goes on)."""
WATCHDOG_S = 30.0
"""In lockstep (a clock whose rate is not real time, :func:`layers.clock.lockstep`) the simulator
waits for this tick's status, so a slow reasoner (a loaded machine) only slows the run: the decide
query waits this long, a watchdog for a reasoner that is alive but hung, not ``--decide-timeout``,
which would make the decision depend on the wall clock. When it fires, the diagnostics count it
under :data:`WATCHDOG` (``layers launch`` reports it as a fault of the run)."""
WATCHDOG = "watchdog: no answer in lockstep"


class SequencerNode(Node):
    """Ticks ``executive`` on the clock and does its I/O on the bus."""

    name = "sequencer"

    def __init__(self, executive: Executive, *, decide_timeout_s: float = DECIDE_TIMEOUT_S) -> None:
        self.executive = executive
        self.decide_timeout_s = decide_timeout_s
        self.lockstep = False                # the clock says the simulator waits: so may the reasoner
        self.now_ns: int | None = None
        self.failed_queries: dict[str, int] = {}
        self._belief: Belief | None = None
        self._bus: Bus | None = None
        self._handles: list[Handle] = []
        self._filter_alive = False
        self._input_ns = -1                 # stamp of the latest belief (fsm: feature state)
        self._pending: int | None = None    # a clock tick waiting for the filter's output of it
        self._unwaited = Unwaited(("filter/belief", "filter/features"))

    def start(self, bus: Bus) -> None:
        self._bus = bus
        subs: list[tuple[str, type[Any], Callable[[Any], None]]] = [("filter/belief", Belief, self._on_belief), ("filter/features", Features, self._on_features),
                ("control/skill/*/status", SkillStatus, self._on_status), ("clock", Clock, self._on_clock),
                (EFFECTS, FaultEvent, self._on_fault_effect)]
        for key, kind, cb in subs:
            self._handles.append(bus.subscribe(key, kind, cb))
        self._handles.append(bus.watch_alive(self._on_alive))
        if "filter" in bus.alive():   # known now, not when the watch reports it (maybe after the first clock)
            self._filter_alive = True
        log.info("sequencer (%s) started on namespace %s", self.executive.mode, bus.namespace)

    def close(self) -> None:
        for h in reversed(self._handles):
            h.close()
        self._handles.clear()
        self._bus = None

    # callbacks ---------------------------------------------------------------------------------
    def _on_belief(self, msg: Belief) -> None:
        self._belief = msg
        self.executive.on_belief(Snapshot(msg.stamp_ns, msg.states, msg.probs))
        if self.executive.mode != "fsm":
            self._filter_output(msg.stamp_ns)

    def _on_features(self, msg: Features) -> None:
        self.executive.on_features(msg.stamp_ns, msg.features)
        if self.executive.mode == "fsm":
            self._filter_output(msg.stamp_ns)

    def _on_status(self, msg: SkillStatus) -> None:
        self.executive.on_skill(msg.goal_id, msg.state, msg.reason)

    def _on_alive(self, process: str, alive: bool) -> None:
        if process == SKILL_SERVER and not alive:   # its goals are gone with it: do not wait for them
            self.executive.interrupt(f"skill server gone: process '{process}' is not alive")
        if process == "filter":
            self._filter_alive = alive
            if not alive and self._pending is not None:   # nothing more will come for it
                self._run_pending()

    def _on_fault_effect(self, msg: FaultEvent) -> None:
        changed = self._unwaited.take(msg, started(self._bus, self.name).diagnostics)
        if changed and self._pending is not None and not self._waits_for_filter():
            log.info("tick %d ns made without the filter's output of it: a fault holds it back", self._pending)
            self._run_pending()

    def _waits_for_filter(self) -> bool:
        return self._filter_alive and self._output_key() not in self._unwaited

    def _output_key(self) -> str:
        return "filter/features" if self.executive.mode == "fsm" else "filter/belief"

    # A tick waits for the filter's output stamped with it (if a filter is alive), so that it
    # decides on the belief of the same tick whatever the order in which the clock and the
    # belief arrive; a newer clock runs a waiting tick first with what has arrived.
    def _filter_output(self, stamp_ns: int) -> None:
        self._input_ns = max(self._input_ns, stamp_ns)
        if self._pending is not None and self._input_ns >= self._pending:
            self._run_pending()

    def _run_pending(self) -> None:
        now, self._pending = self._pending, None
        if now is not None:
            self._tick(now)

    def _on_clock(self, msg: Clock) -> None:
        self.lockstep = clock.lockstep(msg.rate or None)
        if self.now_ns is not None and msg.stamp_ns <= self.now_ns:
            if msg.stamp_ns < self.now_ns:   # an equal stamp is the latched clock delivered again
                log.warning("clock went back from %d to %d ns; tick ignored", self.now_ns, msg.stamp_ns)
            return
        if self._pending is not None:
            if msg.stamp_ns <= self._pending:           # the latched clock seen again
                return
            log.info("tick %d ns made without the filter's output of it", self._pending)
            self._run_pending()
        if self._waits_for_filter() and self._input_ns < msg.stamp_ns:
            self._pending = msg.stamp_ns
            return
        self._tick(msg.stamp_ns)

    def _tick(self, now: int) -> None:
        self.now_ns = now
        statuses: list = []
        step = self.executive.tick(now)
        self._emit(step, statuses)
        if step.ask is not None:
            choice, problem = self._ask(now, step.ask)
            self._emit(self.executive.decided(now, choice, problem), statuses)
        for s in statuses or [self.executive.current_status()]:
            started(self._bus, self.name).publish("sequencer/status", SequencerStatus(
                stamp_ns=now, program=s.program, node_path=s.node_path, state=s.state, action=s.action))

    # I/O ---------------------------------------------------------------------------------------
    def _ask(self, now_ns: int, snap: Snapshot) -> tuple[Choice | None, str]:
        belief = self._belief
        if belief is None or belief.stamp_ns != snap.stamp_ns:
            belief = Belief(stamp_ns=snap.stamp_ns, states=snap.states, probs=snap.probs)
        timeout_s = WATCHDOG_S if self.lockstep else self.decide_timeout_s
        asked = time.monotonic()
        try:
            d = started(self._bus, self.name).query("reasoner/decide", DecideRequest(stamp_ns=now_ns, belief=belief),
                                                   Decision, timeout_s)
        except (QueryTimeout, QueryError) as exc:
            kind = "timeout" if isinstance(exc, QueryTimeout) else "error"
            self.failed_queries[kind] = self.failed_queries.get(kind, 0) + 1
            log.warning("%d ns: %s", now_ns, exc)
            if kind == "timeout" and self.lockstep and time.monotonic() - asked >= timeout_s:
                # a reasoner alive but hung (no reasoner at all is answered at once): a fault of the run
                started(self._bus, self.name).diagnostics.count_rejected("reasoner/decide", WATCHDOG,
                                                                         f"{exc}; the safe action runs")
            return None, str(exc)
        return Choice(d.action, d.belief_stamp_ns, d.value), ""

    def _emit(self, step: Step, statuses: list) -> None:
        """Publish the step's goals and finished actions; its statuses go to ``statuses``."""
        bus, now = started(self._bus, self.name), step.stamp_ns
        for c in step.commands:
            if isinstance(c, StartGoal):
                goal = SkillGoal(stamp_ns=now, goal_id=c.goal_id, skill=c.skill, params=_params(c.params))
            else:
                goal = SkillGoal(stamp_ns=now, goal_id=c.goal_id, skill=c.skill, params={"reason": c.reason},
                                 cancel=True)
            bus.publish(f"control/skill/{c.skill}/goal", goal)
        statuses.extend(step.statuses)
        for f in step.finished:
            bus.publish("sequencer/executed", Executed(stamp_ns=now, action=f.action, start_ns=f.start_ns,
                                                       end_ns=f.end_ns, outcome=cast(Outcome, f.outcome)))


def _params(params: Mapping) -> dict:
    """Program parameters as skill-goal parameters (a list becomes a comma-separated string)."""
    return {k: ",".join(map(str, v)) if isinstance(v, tuple) else v for k, v in params.items()}


# -- the process ---------------------------------------------------------------------------------

def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The sequencer's own flags (the run's ``--scenario`` and ``--controller``, under which it runs
    the fsm program or asks the reasoner, come from the process registry)."""
    parser.add_argument("--stale-after", type=float, default=1.0, metavar="S",
                        help="simulated seconds after which a belief is too old to act on (default: %(default)s)")
    parser.add_argument("--decide-timeout", type=float, default=DECIDE_TIMEOUT_S, metavar="S",
                        help="wall seconds to wait for the reasoner (default: %(default)s)")
    parser.add_argument("--safe-action", default=None, metavar="ACTION",
                        help="action run when no decision can be trusted (default: the kb's, else idle)")


def load_scenario(root: Path) -> tuple[Mapping[str, Program], dict, str | None]:
    """The programs (checked against the scenario), the actions and the kb's safe action, if any."""
    from layers import kb
    from layers.sequencer.loader import load

    sc = kb.load(root)
    actions = {a.name: (a.program, dict(a.params)) for a in sc.actions}
    programs = load(root / "programs.toml", features={f.name: f.categories for f in sc.features},
                    states=sc.state_names, actions=actions)
    safe = (sc.reserved.get("sequencer") or {}).get("safe_action")
    if safe is not None and not isinstance(safe, str):
        raise kb.KbError(sc.files.get("sequencer", root), ("sequencer", "safe_action"),
                         f"expected the name of an action, got {safe!r}")
    return programs, actions, safe


def build(scenario: str | Path, controller: str = "fpomdp", *, stale_after_s: float = 1.0,
          decide_timeout_s: float = DECIDE_TIMEOUT_S, safe_action: str | None = None) -> SequencerNode:
    run_by = controllers.controller(controller)   # UnknownController (a ValueError) says why not
    from layers import kb

    programs, actions, kb_safe = load_scenario(kb.find(scenario))
    safe = safe_action or kb_safe or "idle"
    config = Config(stale_ns=round(stale_after_s * 1e9), safe_action=safe)
    mode = "reasoner" if run_by.reasoner else "fsm"
    return SequencerNode(Executive(programs, actions, mode=mode, config=config), decide_timeout_s=decide_timeout_s)


def make_node(args: argparse.Namespace) -> SequencerNode:
    """The node of ``layers run sequencer`` from its parsed flags."""
    return build(args.scenario, args.controller, stale_after_s=args.stale_after,
                 decide_timeout_s=args.decide_timeout, safe_action=args.safe_action)
