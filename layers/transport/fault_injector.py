"""Fault injection in a process's bus: the faults injected on ``faults/inject/*`` applied to what it publishes.

Every process started by ``layers run`` attaches a :class:`FaultInjector` to its bus
(:mod:`layers.runtime.process`), which subscribes to ``faults/inject/*``. An injection event
(:class:`~layers.transport.messages.FaultEvent`, published by ``layers inject`` or by
``layers launch --faults PLAN``) describes a :class:`~layers.transport.link_faults.LinkFault`
with ``active=True``; the same fault id with ``active=False`` lifts it. The ``faults/...`` keys
are latched, so a process that starts (or restarts) while a fault is active receives it before
it publishes anything. Process faults (``kill``, ``pause``) are not the bus's: they are ignored
here and carried out by launch.

From then on the bus hands every payload it publishes to :meth:`FaultInjector.send`, which
applies :class:`~layers.transport.link_faults.LinkFaults` and puts what comes out on the wire.
The node cannot tell: it publishes as before and its diagnostics count what it published.

What the faults did is published on ``faults/effect/{process}/{fault id}``, so that a recording
has it next to its effects, and latched per fault: a process that (re)starts while several
faults are active learns of each of them (one latched key per process would hold only the
latest report, and a late joiner would wait for a stream that an earlier fault still holds).
Fault ids are one key chunk (:func:`~layers.transport.link_faults.check_fault_id`). Reports go
out when a fault first touches a payload of this process (``active=True``, ``params``: ``id``,
``process``, ``first_ns``, and ``keys``: ``key=1``, the key it touched) and,
if it touched any, once, when its window is over (the process publishes something stamped at or
after its end) or it is lifted (``active=False``, with ``affected``, the number of payloads it
touched, and ``keys``, ``key=count`` pairs). An injection event that does not describe a valid
fault is counted in diagnostics as rejected (reason ``invalid fault``) and ignored.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Iterable
from typing import Callable

from layers.transport import keyexpr
from layers.transport.link_faults import LINK_KINDS, Effect, FaultSpecError, LinkFault, LinkFaults, check_fault_id
from layers.transport.messages import FaultEvent

log = logging.getLogger(__name__)

INJECT = "faults/inject"
"""Relative prefix of injection events: ``faults/inject/{fault id}``."""
EFFECT = "faults/effect"
"""Relative prefix of effect reports: ``faults/effect/{process}/{fault id}`` (:func:`effect_key`)."""
EFFECTS = f"{EFFECT}/*/*"
"""What a process that takes effect reports subscribes to: every process's, every fault's."""


HOLDING = ("drop", "blackout", "delay", "reorder", "corrupt", "clock_offset")
"""Link faults under which the payload of a tick may never come (lost, or corrupted and refused
by the receiving transport) or come after its tick (held back, or stamped behind it)."""


def touched(event: FaultEvent, keys: Iterable[str]) -> tuple[str, ...]:
    """Which of ``keys`` the fault of an effect report (``faults/effect/*/*``) may lose or hold back
    (:data:`HOLDING`): those its target key expression intersects; for ``clock_offset``, whose
    target is a process, the keys the report names. Empty for every other kind."""
    if event.kind not in HOLDING:
        return ()
    if event.kind == "clock_offset":
        hit = _named_keys(event.params.get("keys"))
        return tuple(k for k in keys if k in hit)
    return tuple(k for k in keys if keyexpr.intersects(event.target, k))


def _keys_param(counts: dict[str, int]) -> str:
    """An effect report's ``keys`` parameter: ``key=count`` pairs, comma-separated."""
    return ",".join(f"{k}={n}" for k, n in sorted(counts.items()))


def _named_keys(param: object) -> set[str]:
    """The keys of a ``keys`` parameter (:func:`_keys_param`); none if it is not a string."""
    return {item.split("=")[0] for item in param.split(",")} if isinstance(param, str) else set()


class Unwaited:
    """The keys of ``keys`` that a process waiting each tick for them should not wait for now:
    some fault reported on ``faults/effect/*/*`` loses or holds back their payloads and is not over.

    In lockstep (every rate but real time) the simulator publishes tick t + 1 only once the
    filter and the sequencer have answered tick t, and each of them waits for its inputs of t;
    a payload such a fault lost or held back would stall the run until the simulator's watchdog.
    """

    def __init__(self, keys: Iterable[str]) -> None:
        self.keys = tuple(keys)
        self.faults: dict[str, tuple[str, ...]] = {}

    def on_effect(self, event: FaultEvent) -> bool:
        """Take an effect report; whether what is not waited for changed. An active report
        without a string ``id`` parameter raises ValueError."""
        hit = touched(event, self.keys)
        if not hit:
            return False
        fault_id = event.params.get("id")
        if not isinstance(fault_id, str):
            raise ValueError(f"effect of {event.kind} on '{event.target}' has no string 'id' parameter")
        if event.active:
            changed = self.faults.get(fault_id) != hit
            self.faults[fault_id] = hit
            return changed
        return self.faults.pop(fault_id, None) is not None

    def take(self, event: FaultEvent, diagnostics) -> bool:
        """:meth:`on_effect` for a process: a report without its id is counted as rejected in its
        ``diagnostics`` (and changes nothing)."""
        try:
            return self.on_effect(event)
        except ValueError as e:
            diagnostics.count_rejected(EFFECTS, "fault effect without its id", str(e))
            return False

    def __contains__(self, key: str) -> bool:
        return any(key in hit for hit in self.faults.values())


def inject_key(fault_id: str) -> str:
    """The key of fault ``fault_id``'s injection events (:class:`FaultSpecError` unless the id is
    one key chunk)."""
    return f"{INJECT}/{check_fault_id(fault_id)}"


def effect_key(process: str, fault_id: str) -> str:
    """The key of what fault ``fault_id`` did in process ``process``: ``faults/effect/{process}/{fault_id}``."""
    return f"{EFFECT}/{process}/{check_fault_id(fault_id)}"


class FaultInjector:
    """Applies injected faults to what ``bus`` publishes; :meth:`attach` wires it in."""

    def __init__(self, bus) -> None:
        self.bus = bus
        self.faults = LinkFaults(bus.process)
        self._lock = threading.RLock()
        self._reported: set[str] = set()   # faults whose final effect is published
        self._handle = None

    def attach(self) -> "FaultInjector":
        """Subscribe to the injection events and route the bus's publications through :meth:`send`."""
        self.bus.faults = self
        self._handle = self.bus.subscribe(f"{INJECT}/*", FaultEvent, self._on_event)
        return self

    def close(self) -> None:
        """Stop injecting (held payloads are sent); the bus publishes directly again."""
        if self._handle is not None:
            self._handle.close()
            self._handle = None
        with self._lock:
            held = self.faults.release_all()
        for key, data in held:
            self.bus._wire(key, data)
        if getattr(self.bus, "faults", None) is self:
            self.bus.faults = None

    # -- events ----------------------------------------------------------------------------------
    def _on_event(self, e: FaultEvent) -> None:
        if e.kind not in LINK_KINDS:
            return  # a process fault: launch's
        try:
            fault = LinkFault.from_event(e)
        except (FaultSpecError, ValueError) as err:
            self.bus.diagnostics.count_rejected(f"{INJECT}/*", "invalid fault", str(err))
            log.warning("ignored an injection event: %s", err)
            return
        with self._lock:
            if e.active:
                self.faults.add(fault)
                log.info("fault %s active: %s on %s", fault.fault_id, fault.kind, fault.target)
                return
            reported = fault.fault_id in self._reported
            effect, held = self.faults.remove(fault.fault_id)
        for key, data in held:
            self.bus._wire(key, data)
        if effect is not None and effect.affected and not reported:
            log.info("fault %s lifted: %d payloads affected", fault.fault_id, effect.affected)
            self._report(fault, e.stamp_ns, effect, active=False)

    def _report(self, fault: LinkFault, stamp_ns: int, effect: Effect, active: bool) -> None:
        if not active:
            self._reported.add(fault.fault_id)
        params = {"id": fault.fault_id, "process": self.bus.process, "affected": effect.affected}
        if effect.first_ns is not None:
            params["first_ns"] = effect.first_ns
        params["keys"] = _keys_param(effect.keys)
        if not active:
            if effect.last_ns is not None:
                params["last_ns"] = effect.last_ns
        self.bus.publish(effect_key(self.bus.process, fault.fault_id),
                         FaultEvent(stamp_ns=max(0, stamp_ns), kind=fault.kind, target=fault.target,
                                    params=params, active=active))

    # -- the publish path ------------------------------------------------------------------------
    def send(self, key: str, stamp_ns: int | None, data: bytes, wire: Callable[[str, bytes], None]) -> None:
        """Apply the active faults to ``data`` published on ``key`` and put the result with ``wire``."""
        with self._lock:
            if not self.faults:
                items: list[tuple[str, bytes]] = [(key, data)]
                started: list[str] = []
                ended: list[str] = []
            else:
                items = self.faults.outgoing(key, stamp_ns, data)
                started, ended = self.faults.take_started()
            faults = self.faults.faults
            for k, d in items:
                wire(k, d)
        for fault_id in started:
            self._report(faults[fault_id], stamp_ns or 0, self.faults.effect(fault_id) or Effect(), active=True)
        for fault_id in ended:   # its window is over: what it did, next to where it ended
            effect = self.faults.effect(fault_id)
            if effect is not None and effect.affected:
                self._report(faults[fault_id], stamp_ns or 0, effect, active=False)
