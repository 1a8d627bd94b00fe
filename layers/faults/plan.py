"""Fault plans: which faults happen when, from a TOML file or a seed (pure).

A plan lists faults, each at a time of the run (simulated seconds from its start):

```toml
seed = 7                       # seeds every fault's random draws (default 0)

[[faults]]
at = 10                        # simulated seconds (or "10s", "1.5min", "200ms")
kind = "drop"                  # a link fault: drop blackout delay duplicate reorder corrupt freeze clock_offset
target = "control/speech"      # a key expression (clock_offset: a process)
for = 5                        # how long (default: to the end of the run)
p = 0.3                        # drop, duplicate, reorder, corrupt: probability per payload

[[faults]]
at = "20s"
kind = "delay"
target = "control/**"
for = "10s"
delay = "200ms"
jitter = "50ms"

[[faults]]
at = 30
kind = "kill"                  # a process fault: SIGKILL, then a restart `down` later
target = "filter"
down = 2

[[faults]]
at = 40
kind = "pause"                 # SIGSTOP, SIGCONT `for` later
target = "reasoner"
for = 3

[random]                       # plus a seeded fault every `every` seconds from `start`
every = 60
start = 30
kinds = ["drop", "blackout", "kill"]    # default: every kind
```

Each kind takes exactly its parameters (:data:`PARAMS`); a mistake is a :class:`PlanError`
naming the file, the line and the key. Link faults become
:class:`~layers.transport.link_faults.LinkFault` s (applied by every process's bus); process
faults are carried out by ``layers launch`` (:mod:`layers.faults.runner`). The clock offset of
a process is a link fault on everything it publishes.

Durations of process faults: ``down`` and a pause's ``for`` are simulated seconds, read on the
clock; for the simulator itself, which owns the clock (it stops while the simulator is down or
paused), they are wall seconds.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from layers.kb.errors import KbError
from layers.kb.loader import _read as read_toml
from layers.suggest import suggest
from layers.transport.link_faults import LINK_KINDS, PROBABILITY_KINDS, FaultSpecError, LinkFault, check_fault_id

PROCESS_KINDS = ("kill", "pause")
KINDS = LINK_KINDS + PROCESS_KINDS
PARAMS: dict[str, tuple[str, ...]] = {
    **{k: ("p",) for k in PROBABILITY_KINDS},
    "blackout": (), "freeze": (), "delay": ("delay", "jitter"), "clock_offset": ("offset",),
    "kill": ("down",), "pause": (),
}
"""The parameters each kind takes besides ``at``, ``kind``, ``target`` and ``for``."""
NEEDS_FOR = ("pause",)
RANDOM_KEYS = ("every", "start", "kinds", "targets", "processes")

DEFAULT_TARGETS = ("control/speech", "control/activity", "control/localization", "control/force_torque",
                   "filter/belief", "filter/features", "reasoner/decision", "control/skill/*/goal",
                   "control/skill/*/status", "sequencer/executed")
"""Keys a random link fault picks from."""
DEFAULT_PROCESSES = ("filter", "reasoner", "sequencer", "speech", "activity")
"""Processes a random process fault (and clock offset) picks from."""

_UNITS = {"ns": 1e-9, "us": 1e-6, "ms": 1e-3, "s": 1.0, "min": 60.0, "h": 3600.0}
_DURATION = re.compile(r"^\s*(-?[0-9]*\.?[0-9]+(?:[eE][-+]?[0-9]+)?)\s*(ns|us|ms|s|min|h)?\s*$")


class PlanError(KbError):
    """A fault plan is malformed; the message names the file, line and key (as kb errors do)."""


def parse_duration(text: str | float | int, what: str = "duration", negative: bool = False) -> int:
    """``"200ms"``, ``"10s"``, ``"1.5min"``, ``2`` (seconds) as integer nanoseconds."""
    if isinstance(text, bool):
        raise ValueError(f"{what}: expected a duration such as 10, '10s' or '200ms', got {text!r}")
    if isinstance(text, (int, float)):
        seconds = float(text)
    else:
        m = _DURATION.match(str(text))
        if not m:
            raise ValueError(f"{what}: '{text}' is not a duration such as 10, '10s' or '200ms' "
                             f"(units: {', '.join(_UNITS)})")
        seconds = float(m.group(1)) * _UNITS[m.group(2) or "s"]
    if not math.isfinite(seconds) or (seconds < 0 and not negative):
        raise ValueError(f"{what}: {text!r} must be a finite duration >= 0")
    return int(round(seconds * 1e9))


@dataclass(frozen=True)
class Fault:
    """One planned fault: ``kind`` on ``target`` from ``at_ns`` for ``for_ns`` (None: to the end)."""

    fault_id: str
    kind: str
    target: str
    at_ns: int
    for_ns: int | None = None
    p: float = 1.0
    delay_ns: int = 0
    jitter_ns: int = 0
    offset_ns: int = 0
    down_ns: int = 0
    seed: int = 0

    @property
    def is_process(self) -> bool:
        return self.kind in PROCESS_KINDS

    @property
    def end_ns(self) -> int | None:
        return None if self.for_ns is None else self.at_ns + self.for_ns

    def link(self) -> LinkFault:
        """The link fault (for a link kind)."""
        return LinkFault(self.fault_id, self.kind, self.target, start_ns=self.at_ns, end_ns=self.end_ns, p=self.p,
                         delay_ns=self.delay_ns, jitter_ns=self.jitter_ns, offset_ns=self.offset_ns, seed=self.seed)

    def describe(self) -> str:
        what = {"p": f"p {self.p:g}", "delay": f"delay {self.delay_ns / 1e6:g} ms ± {self.jitter_ns / 1e6:g} ms",
                "offset": f"offset {self.offset_ns / 1e6:+g} ms", "down": f"down {self.down_ns / 1e9:g} s"}
        extra = [what[k] for k in PARAMS[self.kind] if k in what]
        span = "to the end" if self.for_ns is None else f"for {self.for_ns / 1e9:g} s"
        return (f"{self.fault_id}: {self.kind} {self.target} at {self.at_ns / 1e9:g} s"
                + ("" if self.kind == "kill" else f" {span}") + "".join(f", {e}" for e in extra))


@dataclass(frozen=True)
class Plan:
    """The faults of a run, in order of ``at``; ``seed`` seeded them."""

    faults: tuple[Fault, ...] = ()
    seed: int = 0
    source: str = ""

    @property
    def link_faults(self) -> tuple[LinkFault, ...]:
        return tuple(f.link() for f in self.faults if not f.is_process)

    @property
    def process_faults(self) -> tuple[Fault, ...]:
        return tuple(f for f in self.faults if f.is_process)


def load(path: str | Path, end_ns: int | None = None) -> Plan:
    """The plan in TOML file ``path`` (``end_ns``: the run's length, where ``[random]`` stops)."""
    path = Path(path)
    if not path.is_file():
        raise PlanError(path, None, "no such fault plan")
    return parse(read_toml(path), path, end_ns)


def parse(doc: Mapping, path: Path | None = None, end_ns: int | None = None) -> Plan:
    """A plan from its parsed TOML (module docstring)."""
    for k in doc:
        if k not in ("seed", "faults", "random"):
            raise PlanError(path, (k,), f"unknown key '{k}'{suggest(k, ('seed', 'faults', 'random'))}; "
                                        "expected seed, faults, random")
    seed = doc.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int):
        raise PlanError(path, ("seed",), f"expected an integer, got {seed!r}")
    entries = doc.get("faults", [])
    if not isinstance(entries, list):
        raise PlanError(path, ("faults",), "expected an array of tables: [[faults]]")
    faults = [_fault(e, i, seed, path) for i, e in enumerate(entries)]
    if "random" in doc:
        faults += _random_section(doc["random"], seed, path, end_ns, len(faults))
    ids = [f.fault_id for f in faults]
    twice = sorted({i for i in ids if ids.count(i) > 1})
    if twice:   # one id, one fault: its events and effect reports are keyed by it
        raise PlanError(path, ("faults",), f"fault ids {twice} are given to more than one fault "
                                           "(a [random] fault is r0, r1, ...; an unnamed one f0, f1, ...)")
    faults.sort(key=lambda f: (f.at_ns, f.fault_id))
    return Plan(tuple(faults), seed, str(path) if path else "")


def _fault(e: object, i: int, seed: int, path: Path | None) -> Fault:
    where = ("faults", i)
    if not isinstance(e, dict):
        raise PlanError(path, where, "expected a table")
    kind = e.get("kind")
    if kind not in KINDS:
        raise PlanError(path, where + ("kind",), f"unknown kind {kind!r}{suggest(kind, KINDS)}; "
                                                 f"expected one of {', '.join(KINDS)}")
    allowed = ("at", "kind", "target", "for", "id") + PARAMS[kind]
    for k in e:
        if k not in allowed:
            raise PlanError(path, where + (k,), f"'{kind}' takes no '{k}'{suggest(k, allowed)}; "
                                                f"it takes {', '.join(allowed)}")
    for k in ("at", "target"):
        if k not in e:
            raise PlanError(path, where, f"'{kind}' needs '{k}'")
    if kind in NEEDS_FOR and "for" not in e:
        raise PlanError(path, where, f"'{kind}' needs 'for'")
    if kind == "kill" and "for" in e:
        raise PlanError(path, where + ("for",), "'kill' takes 'down' (how long until the restart), not 'for'")
    target = e["target"]
    if not isinstance(target, str) or not target:
        raise PlanError(path, where + ("target",), f"expected a key expression or a process name, got {target!r}")

    def duration(k: str, negative: bool = False) -> int:
        try:
            return parse_duration(e[k], k, negative)
        except ValueError as err:
            raise PlanError(path, where + (k,), str(err)) from None

    kw: dict[str, Any] = {"at_ns": duration("at")}
    if "for" in e:
        kw["for_ns"] = duration("for")
        if kw["for_ns"] == 0:
            raise PlanError(path, where + ("for",), "must be > 0")
    if "p" in e:
        p = e["p"]
        if isinstance(p, bool) or not isinstance(p, (int, float)) or not 0.0 <= p <= 1.0:
            raise PlanError(path, where + ("p",), f"expected a probability in [0, 1], got {p!r}")
        kw["p"] = float(p)
    elif kind in PROBABILITY_KINDS:
        raise PlanError(path, where, f"'{kind}' needs 'p' (a probability per payload)")
    for k, name in (("delay", "delay_ns"), ("jitter", "jitter_ns"), ("down", "down_ns")):
        if k in e:
            kw[name] = duration(k)
    if "offset" in e:
        kw["offset_ns"] = duration("offset", negative=True)
    fault_id = e.get("id", f"f{i}")
    if not isinstance(fault_id, str):
        raise PlanError(path, where + ("id",), f"expected a string, got {fault_id!r}")
    try:   # it names the fault's keys: faults/inject/{id}, faults/effect/{process}/{id}
        check_fault_id(fault_id)
    except FaultSpecError as err:
        raise PlanError(path, where + ("id",), str(err)) from None
    fault = Fault(fault_id, kind, target, seed=seed + i, **kw)
    if not fault.is_process:
        try:
            fault.link()
        except ValueError as err:
            raise PlanError(path, where, str(err)) from None
    return fault


def _random_section(r: object, seed: int, path: Path | None, end_ns: int | None, first: int) -> list[Fault]:
    where = ("random",)
    if not isinstance(r, dict):
        raise PlanError(path, where, "expected a table")
    for k in r:
        if k not in RANDOM_KEYS:
            raise PlanError(path, where + (k,), f"unknown key '{k}'{suggest(k, RANDOM_KEYS)}; "
                                                f"expected one of {', '.join(RANDOM_KEYS)}")
    if "every" not in r:
        raise PlanError(path, where, "needs 'every' (seconds between two faults)")
    if end_ns is None:
        raise PlanError(path, where, "a [random] plan needs the run's length (launch --minutes)")
    try:
        every = parse_duration(r["every"], "every")
        start = parse_duration(r["start"] if "start" in r else r["every"], "start")
    except ValueError as err:
        raise PlanError(path, where, str(err)) from None
    if every <= 0:
        raise PlanError(path, where + ("every",), "must be > 0")
    lists = {}
    for k, default, valid in (("kinds", KINDS, KINDS), ("targets", DEFAULT_TARGETS, None),
                              ("processes", DEFAULT_PROCESSES, None)):
        value = r.get(k, default)
        if not isinstance(value, (list, tuple)) or not value or not all(isinstance(v, str) for v in value):
            raise PlanError(path, where + (k,), "expected a non-empty array of strings")
        for v in value:
            if valid is not None and v not in valid:
                raise PlanError(path, where + (k,), f"unknown kind '{v}'{suggest(v, valid)}")
        lists[k] = tuple(value)
    rng = np.random.default_rng(seed)
    return random_faults(rng, start, end_ns, every, lists["kinds"], lists["targets"], lists["processes"],
                         seed=seed, first=first)


def random_faults(rng: np.random.Generator, start_ns: int, end_ns: int, every_ns: int,
                  kinds: Sequence[str] = KINDS, targets: Sequence[str] = DEFAULT_TARGETS,
                  processes: Sequence[str] = DEFAULT_PROCESSES, seed: int = 0, first: int = 0) -> list[Fault]:
    """One fault every ``every_ns`` from ``start_ns`` until ``end_ns``, kind and target drawn with
    ``rng``: each lasts 2-10 s (a kill keeps its process down 1-5 s) and ends before the next."""
    out = []
    t, i = start_ns, first
    while t < end_ns:
        kind = kinds[int(rng.integers(len(kinds)))]
        process_target = kind in PROCESS_KINDS or kind == "clock_offset"
        pool = processes if process_target else targets
        target = pool[int(rng.integers(len(pool)))]
        length = int(min(rng.uniform(2.0, 10.0) * 1e9, max(1.0, (every_ns - 1e9)), max(1.0, end_ns - t)))
        kw: dict[str, Any] = {} if kind == "kill" else {"for_ns": length}
        if kind in PROBABILITY_KINDS:
            kw["p"] = round(float(rng.uniform(0.1, 0.5)), 3)
        if kind == "delay":
            kw["delay_ns"] = int(rng.integers(50, 500)) * 1_000_000
            kw["jitter_ns"] = int(rng.integers(0, 100)) * 1_000_000
        if kind == "clock_offset":
            kw["offset_ns"] = int(rng.integers(-500, 500)) * 1_000_000
        if kind == "kill":
            kw["down_ns"] = int(rng.uniform(1.0, 5.0) * 1e9)
        out.append(Fault(f"r{i}", kind, target, t, seed=seed + i, **kw))
        t += every_ns
        i += 1
    return out


@dataclass
class Timeline:
    """When each fault of a plan is due (for the runner and for reports): pure bookkeeping."""

    plan: Plan
    done: set[str] = field(default_factory=set)

    def due(self, now_ns: int) -> list[Fault]:
        """The process faults whose time has come and that have not been taken yet."""
        out = [f for f in self.plan.process_faults if f.at_ns <= now_ns and f.fault_id not in self.done]
        self.done.update(f.fault_id for f in out)
        return out
