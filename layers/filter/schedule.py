"""Which inputs each filter tick applies, decided by stamps, not by arrival order.

In a distributed run the filter's inputs come from several processes (the simulator, the
recognisers, the sequencer) over Zenoh, whose priorities let the clock (``data_high``) overtake
the measurements published before it (``data``); the order in which they reach the filter,
relative to each other and to the clock, differs from run to run and from the recorder's. A
filter that applied each input on arrival would then not be reproducible from a recording
(``layers replay FILE --check``). :class:`Schedule` makes the result of each tick a function of
the *stamps* of the inputs only:

- **periodic** streams (:data:`PERIODIC`: localisation and force-torque from the simulator,
  speech and activity from their recognisers, each at least one report per clock tick,
  DESIGN.md "Measurements are published at 20 Hz") are applied at the first tick
  ``T >= stamp``; a tick ``T`` waits until every periodic stream it *expects* has delivered a
  message stamped ``>= T`` (each stream's messages arrive in order), so none of them can miss
  its tick;
- **sporadic** inputs (executed actions; the goals and statuses of the skill whose goals say the
  robot's utterances) cannot be waited for: they are applied at the first tick ``T > stamp``, a
  tick later, by which time they have arrived (the simulator does not start tick ``T + 1``
  before the filter's belief of ``T``);
- the inputs due at a tick are applied in the order ``(stamp, stream rank, arrival)``, where the
  rank is the order of the periodic then the sporadic keys, then the tick is made.

Every periodic stream is expected from the start. A newer clock arriving while tick ``T`` still
waits forces ``T`` (with what has arrived) and stops expecting the streams that did not deliver
(a recogniser that is not running, a dropped best-effort message) until they are heard again.

In lockstep (every rate but real time) no newer clock comes while the filter waits: the
simulator waits for this tick's belief. A stream whose payloads an injected link fault loses or
holds back (:meth:`Schedule.unwait`, from the fault's effect report) is therefore not waited for
while the fault lasts, even when a held payload arrives late; once the fault is over, it is
expected again from its next report. Without it a dropped or delayed measurement would stall the
whole run until the simulator's watchdog.

Pure: no bus, no clock; :meth:`Schedule.add` and :meth:`Schedule.clock` return the ticks that
became ready, each with its inputs, for the node to apply.
"""

from __future__ import annotations

import logging
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Any

log = logging.getLogger(__name__)

PERIODIC = ("control/localization", "control/force_torque", "control/speech", "control/activity")
SPORADIC = ("sequencer/executed",)
"""Sporadic inputs every filter has; the node adds the keys of its act skill."""


@dataclass(frozen=True)
class Tick:
    """A tick ready to be made: the inputs ``(key, payload)`` to apply first, in order."""

    stamp_ns: int
    inputs: tuple[tuple[str, Any], ...]
    missing: tuple[str, ...] = ()
    """Periodic streams that had not delivered up to ``stamp_ns`` (the tick was forced)."""


@dataclass
class Schedule:
    """Buffers inputs and clock ticks; see the module docstring."""

    periodic: tuple[str, ...] = PERIODIC
    sporadic: tuple[str, ...] = SPORADIC
    expected: set[str] = field(default_factory=set)
    latest: dict[str, int] = field(default_factory=dict)
    pending: list[int] = field(default_factory=list)
    last_clock_ns: int | None = None
    unwaited: frozenset[str] = frozenset()
    """Periodic streams not waited for (a fault loses or holds back their reports)."""
    _buffer: list[tuple[int, int, int, str, Any]] = field(default_factory=list)
    _seq: int = 0

    def __post_init__(self) -> None:
        self.expected = set(self.periodic) if not self.expected else self.expected
        self.rank = {key: i for i, key in enumerate(self.periodic + self.sporadic)}

    def add(self, key: str, stamp_ns: int, payload: Any) -> list[Tick]:
        """An input on ``key`` stamped ``stamp_ns``; the ticks it made ready."""
        if key not in self.rank:
            raise ValueError(f"schedule: '{key}' is not a filter input (expected one of {list(self.rank)})")
        self._buffer.append((stamp_ns, self.rank[key], self._seq, key, payload))
        self._seq += 1
        if key in self.periodic:
            self.latest[key] = max(self.latest.get(key, stamp_ns), stamp_ns)
            if key not in self.unwaited:
                self.expected.add(key)
        return self._ready()

    def unwait(self, keys: Iterable[str]) -> list[Tick]:
        """From now on do not wait for the periodic streams ``keys`` (replacing the previous set);
        a stream left out is expected again from its next report. The ticks now ready."""
        self.unwaited = frozenset(keys) & frozenset(self.periodic)
        for k in sorted(self.unwaited & self.expected):
            self.expected.discard(k)
            log.info("not waiting for '%s' while a fault loses or holds back its reports", k)
        return self._ready()

    def clock(self, stamp_ns: int) -> list[Tick]:
        """A clock tick (newer than the last one); the ticks now ready, forced ones first."""
        if self.last_clock_ns is not None and stamp_ns <= self.last_clock_ns:
            raise ValueError(f"schedule: clock {stamp_ns} is not after {self.last_clock_ns}")
        self.last_clock_ns = stamp_ns
        out = [self._take(t, forced=True) for t in self.pending]
        self.pending = [stamp_ns]
        return out + self._ready()

    def _waiting_for(self, t: int) -> tuple[str, ...]:
        return tuple(k for k in self.periodic if k in self.expected and self.latest.get(k, -1) < t)

    def _ready(self) -> list[Tick]:
        out = []
        while self.pending and not self._waiting_for(self.pending[0]):
            out.append(self._take(self.pending.pop(0), forced=False))
        return out

    def _take(self, t: int, forced: bool) -> Tick:
        missing = self._waiting_for(t) if forced else ()
        for k in missing:
            self.expected.discard(k)
            log.info("tick %d ns made without '%s' (nothing stamped >= %d yet); not waiting for it until it "
                     "is heard again", t, k, t)
        due = [e for e in self._buffer if (e[0] <= t if e[3] in self.periodic else e[0] < t)]
        if due:
            taken = {e[2] for e in due}
            self._buffer = [e for e in self._buffer if e[2] not in taken]
        due.sort(key=lambda e: (e[0], e[1], e[2]))
        return Tick(t, tuple((e[3], e[4]) for e in due), missing)
