"""Faults on what a process publishes, in simulated time: the pure core of fault injection.

A :class:`LinkFault` says what happens to the payloads a process publishes on the keys matching
``target`` (a relative key expression) whose ``stamp_ns`` falls in ``[start_ns, end_ns)``
(``end_ns`` None: until the fault is lifted). Windows and delays are simulated time, read off
the stamps of the messages themselves, so a run with faults at ``--rate max`` does what it does
at ``--rate 1`` (DESIGN.md, "Time"); diagnostics, stamped with the wall clock, lie outside every
window (no fault touches ``diagnostics/...``, nor ``faults/...``). Kinds (:data:`LINK_KINDS`):

- ``drop``: each payload is lost with probability ``p``; ``blackout``: every payload is lost;
- ``delay``: each payload is held for ``delay_ns`` plus a uniform jitter in ``[-jitter_ns,
  jitter_ns]`` (never below 0) and sent when the process publishes something stamped at or
  after that time (so delayed payloads may overtake one another);
- ``duplicate``: each payload is sent twice with probability ``p``;
- ``reorder``: each payload is held with probability ``p`` and sent right after the next payload
  on the same key;
- ``corrupt``: each payload is replaced, with probability ``p``, by a malformed one
  (:mod:`layers.transport.corruption`);
- ``freeze``: the first payload in the window is sent again in place of every later one, with the
  later one's ``stamp_ns`` (a stuck sensor: fresh stamps, the same value);
- ``clock_offset``: ``target`` is a process; every ``stamp_ns`` it publishes is shifted by
  ``offset_ns`` (never below 0), as a host whose clock is off would.

Several faults may apply to one payload; they apply in the order they were added, each to what
the previous ones left. Each fault draws from its own
generator, seeded by its ``seed`` and the process name, so one plan gives one run.

:class:`LinkFaults` is pure: :meth:`LinkFaults.outgoing` takes a payload and returns the payloads
to send now, in order; it counts what each fault did (:class:`Effect`).
"""

from __future__ import annotations

import heapq
import json
import zlib
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from layers.transport import keyexpr
from layers.transport.corruption import corrupt
from layers.transport.messages import FaultEvent, Param

LINK_KINDS = ("drop", "blackout", "delay", "duplicate", "reorder", "corrupt", "freeze", "clock_offset")
"""Kinds of fault on published payloads; ``clock_offset`` targets a process, the others keys."""
PROBABILITY_KINDS = ("drop", "duplicate", "reorder", "corrupt")
UNFAULTED = ("faults/", "diagnostics/")
"""Keys no fault touches: the faults' own events, and diagnostics (wall-clock stamps)."""


class FaultSpecError(ValueError):
    """A fault description is invalid; names the fault, the parameter and what was expected."""


def check_fault_id(fault_id: str) -> str:
    """Return ``fault_id`` if it can name a fault in keys: one key chunk
    (:func:`~layers.transport.keyexpr.check_chunk`), as in ``faults/inject/{id}`` and
    ``faults/effect/{process}/{id}``. A fault id is a name given by a person (a plan's ``id``,
    ``layers inject``'s tag), so a bad one is refused where it is given rather than rewritten."""
    try:
        return keyexpr.check_chunk(fault_id, "fault id")
    except keyexpr.KeyExprError as e:
        raise FaultSpecError(str(e)) from None


@dataclass(frozen=True)
class LinkFault:
    """One fault on published payloads (module docstring); ``fault_id`` names it in events."""

    fault_id: str
    kind: str
    target: str
    start_ns: int = 0
    end_ns: int | None = None
    p: float = 1.0
    delay_ns: int = 0
    jitter_ns: int = 0
    offset_ns: int = 0
    seed: int = 0

    def __post_init__(self) -> None:
        check_fault_id(self.fault_id)
        where = f"fault '{self.fault_id}'"
        if self.kind not in LINK_KINDS:
            from layers.suggest import suggest

            raise FaultSpecError(f"{where}: kind '{self.kind}' is not a link fault{suggest(self.kind, LINK_KINDS)} "
                                 f"(expected one of {', '.join(LINK_KINDS)})")
        if self.kind != "clock_offset":
            keyexpr.check(self.target)
        elif not self.target or "/" in self.target:
            raise FaultSpecError(f"{where}: clock_offset targets a process name, got '{self.target}'")
        if not 0.0 <= self.p <= 1.0:
            raise FaultSpecError(f"{where}: p = {self.p!r}, expected a probability in [0, 1]")
        for name in ("start_ns", "delay_ns", "jitter_ns"):
            if getattr(self, name) < 0:
                raise FaultSpecError(f"{where}: {name} = {getattr(self, name)}, expected >= 0")
        if self.end_ns is not None and self.end_ns <= self.start_ns:
            raise FaultSpecError(f"{where}: end_ns = {self.end_ns} is not after start_ns = {self.start_ns}")

    def covers(self, stamp_ns: int) -> bool:
        return self.start_ns <= stamp_ns and (self.end_ns is None or stamp_ns < self.end_ns)

    def applies_to(self, key: str, process: str) -> bool:
        if self.kind == "clock_offset":
            return self.target == process
        return keyexpr.includes(self.target, key)

    def params(self) -> dict[str, Param]:
        """The parameters as a :class:`FaultEvent` carries them."""
        out: dict[str, Param] = {"id": self.fault_id, "start_ns": self.start_ns, "seed": self.seed}
        if self.end_ns is not None:
            out["end_ns"] = self.end_ns
        if self.kind in PROBABILITY_KINDS:
            out["p"] = self.p
        if self.kind == "delay":
            out.update(delay_ns=self.delay_ns, jitter_ns=self.jitter_ns)
        if self.kind == "clock_offset":
            out["offset_ns"] = self.offset_ns
        return out

    def event(self, stamp_ns: int, active: bool = True) -> FaultEvent:
        return FaultEvent(stamp_ns=stamp_ns, kind=self.kind, target=self.target, params=self.params(), active=active)

    @classmethod
    def from_event(cls, e: FaultEvent) -> "LinkFault":
        """The fault an injection event describes (:class:`FaultSpecError` if it does not)."""
        p = dict(e.params)
        fault_id = p.pop("id", None)
        if not isinstance(fault_id, str):
            raise FaultSpecError(f"{e.kind} fault on '{e.target}': no string 'id' parameter (its name, one key chunk)")
        kwargs: dict[str, Any] = {}
        for name, kind in (("start_ns", int), ("end_ns", int), ("delay_ns", int), ("jitter_ns", int),
                           ("offset_ns", int), ("seed", int), ("p", float)):
            if name in p:
                value = p.pop(name)
                if isinstance(value, bool) or not isinstance(value, (int, float)) or (kind is int and value != int(value)):
                    raise FaultSpecError(f"fault '{fault_id}': {name} = {value!r}, expected a number")
                kwargs[name] = kind(value)
        if p:
            raise FaultSpecError(f"fault '{fault_id}': unknown parameters {sorted(p)}")
        return cls(fault_id, e.kind, e.target, **kwargs)


@dataclass
class Effect:
    """What one fault did in one process: payloads it touched, first and last stamps."""

    affected: int = 0
    first_ns: int | None = None
    last_ns: int | None = None
    keys: dict[str, int] = field(default_factory=dict)

    def count(self, key: str, stamp_ns: int) -> bool:
        """Count one; True if it is the first."""
        self.affected += 1
        self.keys[key] = self.keys.get(key, 0) + 1
        first = self.first_ns is None
        if first:
            self.first_ns = stamp_ns
        self.last_ns = stamp_ns
        return first


@dataclass
class _State:
    fault: LinkFault
    rng: np.random.Generator
    effect: Effect = field(default_factory=Effect)
    frozen: dict[str, bytes] = field(default_factory=dict)
    held: dict[str, bytes] = field(default_factory=dict)
    over: bool = False


class LinkFaults:
    """The faults active in process ``process`` and what they hold back (module docstring)."""

    def __init__(self, process: str) -> None:
        self.process = process
        self._states: dict[str, _State] = {}
        self._delayed: list[tuple[int, int, str, bytes]] = []   # (release_ns, seq, key, data)
        self._seq = 0
        self.started: list[str] = []
        """Ids of faults that touched their first payload since the last :meth:`take_started`."""
        self.ended: list[str] = []
        """Ids of faults whose window is over (a payload on a key of theirs stamped at or after
        its end), since the last :meth:`take_started`."""

    def __bool__(self) -> bool:
        return bool(self._states) or bool(self._delayed)

    @property
    def faults(self) -> dict[str, LinkFault]:
        return {i: s.fault for i, s in self._states.items()}

    def effect(self, fault_id: str) -> Effect | None:
        s = self._states.get(fault_id)
        return s.effect if s else None

    def add(self, fault: LinkFault) -> None:
        """Add (or replace) ``fault``."""
        seed = np.random.SeedSequence([fault.seed & 0xFFFFFFFF, zlib.crc32(self.process.encode()),
                                       zlib.crc32(fault.fault_id.encode())])
        self._states[fault.fault_id] = _State(fault, np.random.default_rng(seed))

    def remove(self, fault_id: str) -> tuple[Effect | None, list[tuple[str, bytes]]]:
        """Lift fault ``fault_id``: its effect, and the payloads it held for reordering (to send)."""
        s = self._states.pop(fault_id, None)
        if s is None:
            return None, []
        return s.effect, list(s.held.items())

    def take_started(self) -> tuple[list[str], list[str]]:
        """The ids of the faults that started and that ended since the last call."""
        out, self.started = self.started, []
        ended, self.ended = self.ended, []
        return out, ended

    def outgoing(self, key: str, stamp_ns: int | None, data: bytes) -> list[tuple[str, bytes]]:
        """The payloads to send now for ``data`` published on ``key`` stamped ``stamp_ns``
        (None: unknown, then only the delayed payloads due are released and ``data`` goes as it is)."""
        out: list[tuple[str, bytes]] = []
        if stamp_ns is not None:
            out += self._release(stamp_ns)
        if key.startswith(UNFAULTED) or stamp_ns is None:
            return out + [(key, data)]
        items = [(key, data)]
        for s in list(self._states.values()):
            f = s.fault
            if not f.applies_to(key, self.process):
                continue
            if f.end_ns is not None and stamp_ns >= f.end_ns and not s.over:
                s.over = True
                self.ended.append(f.fault_id)
            nxt: list[tuple[str, bytes]] = []
            for k, d in items:
                if f.covers(stamp_ns):
                    nxt += self._apply(s, k, stamp_ns, d)
                else:
                    nxt.append((k, d))
            items = nxt
        return out + items

    def release_all(self) -> list[tuple[str, bytes]]:
        """Every payload still held (delayed), in release order (when the process closes)."""
        out = [(k, d) for _, _, k, d in sorted(self._delayed)]
        self._delayed.clear()
        return out

    # -- one fault on one payload ----------------------------------------------------------------
    def _apply(self, s: _State, key: str, stamp_ns: int, data: bytes) -> list[tuple[str, bytes]]:
        f, rng = s.fault, s.rng
        kind = f.kind
        if kind in PROBABILITY_KINDS and not rng.random() < f.p:
            return [(key, data)]
        if kind == "freeze" and key not in s.frozen:
            s.frozen[key] = data
            return [(key, data)]
        if s.effect.count(key, stamp_ns):
            self.started.append(f.fault_id)
        if kind in ("drop", "blackout"):
            return []
        if kind == "duplicate":
            return [(key, data), (key, data)]
        if kind == "corrupt":
            return [(key, corrupt(data, rng)[1])]
        if kind == "freeze":
            return [(key, _restamp(s.frozen[key], stamp_ns))]
        if kind == "clock_offset":
            return [(key, _restamp(data, max(0, stamp_ns + f.offset_ns)))]
        if kind == "reorder":
            if key in s.held:   # at most one held per key: the held one goes after this one
                return [(key, data), (key, s.held.pop(key))]
            s.held[key] = data
            return []
        # delay
        jitter = int(rng.integers(-f.jitter_ns, f.jitter_ns + 1)) if f.jitter_ns else 0
        release = stamp_ns + max(0, f.delay_ns + jitter)
        heapq.heappush(self._delayed, (release, self._seq, key, data))
        self._seq += 1
        return []

    def _release(self, now_ns: int) -> list[tuple[str, bytes]]:
        out = []
        while self._delayed and self._delayed[0][0] <= now_ns:
            _, _, k, d = heapq.heappop(self._delayed)
            out.append((k, d))
        return out


def _restamp(data: bytes, stamp_ns: int) -> bytes:
    """``data`` (a message's JSON object) with ``stamp_ns`` replaced."""
    try:
        obj = json.loads(data)
    except (ValueError, UnicodeDecodeError):
        return data
    if not isinstance(obj, dict):
        return data
    obj["stamp_ns"] = stamp_ns
    return json.dumps(obj, separators=(",", ":")).encode()


def stamp_of(data: bytes) -> int | None:
    """The ``stamp_ns`` of a payload, if it has one (for raw publications)."""
    try:
        obj = json.loads(data)
    except (ValueError, UnicodeDecodeError):
        return None
    value = obj.get("stamp_ns") if isinstance(obj, dict) else None
    return value if isinstance(value, int) and not isinstance(value, bool) else None

