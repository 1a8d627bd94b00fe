"""``layers replay FILE --check``: recompute the filter and the reasoner offline and compare.

A recording holds the filter's inputs (``clock``, ``control/*`` measurements,
``sequencer/executed``) as the recorder received them, its outputs (``filter/features``,
``filter/belief``) and the reasoner's ``reasoner/decision``. :func:`check` replays exactly the
filter's inputs, in the order of their stamps (:func:`stamp_order`), into a fresh filter node
on a :class:`~layers.transport.bus.MemoryBus`, and compares

- every recorded ``filter/belief`` with the recomputed one of the same ``stamp_ns`` (the k-th
  recorded of a stamp with the k-th recomputed of it): same state names in the same order, and
  ``max_s |b_rec(s) - b_new(s)| <= tolerance``;
- every recorded ``filter/features`` likewise (same features and categories, same ``stale``
  list, probabilities within ``tolerance``);
- every recorded ``reasoner/decision`` with the decision recomputed from the recorded belief
  stamped ``belief_stamp_ns`` by ``decide`` (the reasoner's controller over the same policy):
  the same action, and ``|value_rec - value_new| <= tolerance``.

A recomputed output stamped inside the recorded span but missing from the recording is a
divergence too; recomputed outputs after the last recorded one are not (the recorder stopped).
The first divergence is reported (:class:`Divergence`): of the filter's outputs in log order, else
of the decisions.

The check only holds if the filter's result does not depend on the order in which messages
from different processes reach it, relative to each other and to the clock (Zenoh lets the
clock, at a higher priority, overtake the measurements published before it, and the
recognisers' and the sequencer's messages race with the simulator's): the filter applies its
inputs at the tick their stamp falls in, in stamp order (:mod:`layers.filter.schedule`).

The caller builds the filter node and ``decide`` for the recording's scenario, controller
(filter mode) and policy: ``layers replay --check`` takes them from its flags, else from the
run metadata a launch writes into the recording (scenario, controller, seed, rate, minutes).

Pure: functions over ``(log_time_ns, relative_key, data)`` rows and a node; no file, no clock.
"""

from __future__ import annotations

import json
import logging
from collections import defaultdict
from dataclasses import dataclass, field
from typing import Any, Callable, Iterable, Sequence

import numpy as np

from layers.transport import codec, keyexpr
from layers.transport.bus import MemoryBus
from layers.transport.messages import Belief, Decision, Features, Message
from layers.transport.node import Node

log = logging.getLogger(__name__)

TOLERANCE = 1e-9

FILTER_INPUTS = ("clock", "control/localization", "control/speech", "control/activity",
                 "control/force_torque", "sequencer/executed", "control/skill/*/goal", "control/skill/*/status")
"""What the filter node subscribes to (layers/filter/node.py; of the skills, the one whose goals
say the robot's utterances)."""

FILTER_OUTPUTS: dict[str, type[Features] | type[Belief]] = {"filter/features": Features, "filter/belief": Belief}
DECISION = "reasoner/decision"

Row = tuple[int, str, bytes]
Decide = Callable[[Sequence[str], Sequence[float]], tuple[str, float]]


@dataclass(frozen=True)
class Divergence:
    """The first place where the recomputation differs from the recording."""

    key: str
    stamp_ns: int
    problem: str
    recorded: str = ""
    recomputed: str = ""
    max_diff: float = 0.0

    def format(self) -> str:
        lines = [f"divergence on '{self.key}' at stamp {self.stamp_ns} ns ({self.stamp_ns / 1e9:.3f} s): "
                 f"{self.problem}"]
        if self.recorded or self.recomputed:
            lines += [f"  recorded:   {self.recorded}", f"  recomputed: {self.recomputed}"]
        if self.max_diff:
            lines.append(f"  largest difference: {self.max_diff:.3g}")
        return "\n".join(lines)


@dataclass
class CheckResult:
    """Counts compared and the first divergence (None: the recording is reproduced)."""

    compared: dict[str, int] = field(default_factory=dict)
    extra: dict[str, int] = field(default_factory=dict)
    """Recomputed outputs after the last recorded one, per key (not divergences)."""
    max_diff: dict[str, float] = field(default_factory=dict)
    divergence: Divergence | None = None

    @property
    def ok(self) -> bool:
        return self.divergence is None

    def format(self, tolerance: float = TOLERANCE) -> str:
        counts = ", ".join(f"{n} {k}" for k, n in self.compared.items())
        if self.divergence is not None:
            return self.divergence.format() + f"\n(compared before it: {counts})"
        diffs = ", ".join(f"{k} {d:.3g}" for k, d in self.max_diff.items())
        return f"check passed: {counts} identical within {tolerance:g} (largest differences: {diffs})"


def _selected(rows: Iterable[Row], keys: Sequence[str]) -> list[Row]:
    return [r for r in rows if any(keyexpr.includes(k, r[1]) for k in keys)]


def stamp_order(rows: Iterable[Row]) -> list[Row]:
    """The filter's inputs among ``rows`` in the order their stamps give: by ``stamp_ns``, each
    clock after the inputs of its stamp, ties in recorded order.

    The recorder's order is not the filter's: Zenoh's priorities let a later clock overtake a
    measurement on its way to a busy subscriber (the recorder writes everything), so that the
    recorder can see speech stamped T after the clock of T + 50 ms, which the filter, waiting for
    it, did not. The filter's schedule applies each input at the tick its stamp gives (a tick
    waits for the periodic measurements stamped up to it), so this order reproduces what it did,
    unless a tick was forced (a periodic input that reached the filter only after the next
    clock; at ``--rate max`` only after the simulator's belief timeout, which it counts).
    """
    keyed = []
    for i, row in enumerate(_selected(rows, FILTER_INPUTS)):
        stamp = json.loads(row[2])["stamp_ns"]
        keyed.append((stamp, 1 if row[1] == "clock" else 0, i, row))
    keyed.sort(key=lambda k: k[:3])
    return [k[3] for k in keyed]


def _collect(out: list[tuple[str, Message]], kind: type[Message]) -> Callable[[str, bytes], None]:
    return lambda key, data: out.append((key, codec.decode(data, kind)))


def recompute_filter(rows: Iterable[Row], node: Node, namespace: str) -> list[tuple[str, Message]]:
    """Feed the filter's inputs among ``rows`` (in :func:`stamp_order`) to ``node`` on a fresh
    MemoryBus; return what it publishes on ``filter/features`` and ``filter/belief``, in order."""
    bus = MemoryBus(namespace, "check", strict=False)
    out: list[tuple[str, Message]] = []
    for key, kind in FILTER_OUTPUTS.items():
        bus.subscribe_raw(key, _collect(out, kind))
    peer = bus.peer(getattr(node, "name", "filter"))
    node.start(peer)
    try:
        for _, key, data in stamp_order(rows):
            bus.publish_raw(key, data)
    finally:
        node.close()
        peer.close()
        bus.close()
    return out


def _belief_diff(rec: Belief, new: Belief) -> tuple[str | None, float]:
    if rec.states != new.states:
        i = next((i for i, (a, b) in enumerate(zip(rec.states, new.states)) if a != b), min(len(rec.states),
                                                                                            len(new.states)))
        return f"state names differ (first at index {i})", float("inf")
    d = float(np.max(np.abs(np.subtract(rec.probs, new.probs)))) if rec.probs else 0.0
    return None, d


def _features_diff(rec: Features, new: Features) -> tuple[str | None, float]:
    if tuple(rec.features) != tuple(new.features):
        return f"features {list(rec.features)} != {list(new.features)}", float("inf")
    d = 0.0
    for f, cats in rec.features.items():
        other = new.features[f]
        if tuple(cats) != tuple(other):
            return f"categories of '{f}' differ: {list(cats)} != {list(other)}", float("inf")
        d = max(d, float(np.max(np.abs(np.subtract(list(cats.values()), list(other.values()))))))
    if tuple(rec.stale) != tuple(new.stale):
        return f"stale {list(rec.stale)} != {list(new.stale)}", d
    return None, d


def _short(msg: Message) -> str:
    if isinstance(msg, Belief):
        top = np.argsort(msg.probs)[::-1][:3]
        return "top " + ", ".join(f"{msg.states[i]} {msg.probs[i]:.12g}" for i in top)
    if isinstance(msg, Features):
        return "; ".join(f"{f}: " + ", ".join(f"{c} {p:.6g}" for c, p in cats.items())
                         for f, cats in msg.features.items()) + (f"; stale {list(msg.stale)}" if msg.stale else "")
    if isinstance(msg, Decision):
        return f"{msg.action} (value {msg.value!r})"
    return repr(msg)


def compare_filter(rows: Sequence[Row], recomputed: Sequence[tuple[str, Message]],
                   tolerance: float = TOLERANCE) -> CheckResult:
    """Compare the recorded filter outputs among ``rows`` with ``recomputed`` (module doc)."""
    result = CheckResult()
    new: dict[tuple[str, int], list[Message]] = defaultdict(list)
    for key, msg in recomputed:
        new[(key, msg.stamp_ns)].append(msg)
    used: dict[tuple[str, int], int] = defaultdict(int)
    last: dict[str, int] = {}
    diffs: dict[str, Callable[[Any, Any], tuple[str | None, float]]] = {
        "filter/features": _features_diff, "filter/belief": _belief_diff}
    for _, key, data in _selected(rows, tuple(FILTER_OUTPUTS)):
        rec: Features | Belief = codec.decode(data, FILTER_OUTPUTS[key])
        slot = (key, rec.stamp_ns)
        k = used[slot]
        used[slot] += 1
        last[key] = max(last.get(key, rec.stamp_ns), rec.stamp_ns)
        if k >= len(new[slot]):
            result.divergence = Divergence(key, rec.stamp_ns, "recorded, but the recomputed filter published "
                                           f"{len(new[slot])} message(s) with this stamp", _short(rec), "-")
            return result
        got = new[slot][k]
        problem, d = diffs[key](rec, got)
        if problem is None and not d <= tolerance:
            problem = f"probabilities differ by more than {tolerance:g}"
        if problem is not None:
            result.divergence = Divergence(key, rec.stamp_ns, problem, _short(rec), _short(got), d)
            return result
        result.compared[key] = result.compared.get(key, 0) + 1
        result.max_diff[key] = max(result.max_diff.get(key, 0.0), d)
    for (key, stamp), msgs in sorted(new.items(), key=lambda kv: kv[0][1]):
        missing = len(msgs) - used[(key, stamp)]
        if missing <= 0:
            continue
        if key in last and stamp <= last[key]:
            result.divergence = Divergence(key, stamp, f"recomputed {len(msgs)} message(s) with this stamp, "
                                           f"the recording has {used[(key, stamp)]}", "-", _short(msgs[-1]))
            return result
        result.extra[key] = result.extra.get(key, 0) + missing
    return result


def compare_decisions(rows: Sequence[Row], decide: Decide, tolerance: float = TOLERANCE,
                      result: CheckResult | None = None) -> CheckResult:
    """Recompute each recorded decision from the recorded belief it names (module doc)."""
    result = result or CheckResult()
    key = DECISION
    result.compared.setdefault(key, 0)
    # the belief may be recorded after the decision made on it: the decision travels at a higher
    # priority and can overtake the belief on its way to the recorder
    beliefs = {b.stamp_ns: b for b in (codec.decode(d, Belief) for _, _, d in _selected(rows, ("filter/belief",)))}
    for _, rel, data in _selected(rows, (DECISION,)):
        rec = codec.decode(data, Decision)
        belief = beliefs.get(rec.belief_stamp_ns)
        if belief is None:
            result.divergence = Divergence(key, rec.stamp_ns, f"no recorded belief stamped {rec.belief_stamp_ns} "
                                           "for this decision", _short(rec), "-")
            return result
        action, value = decide(belief.states, belief.probs)
        d = abs(float(value) - rec.value)
        if action != rec.action or not d <= tolerance:
            what = "the action differs" if action != rec.action else f"the value differs by more than {tolerance:g}"
            result.divergence = Divergence(key, rec.stamp_ns, f"{what} (belief stamped {rec.belief_stamp_ns})",
                                           _short(rec), f"{action} (value {value!r})", d)
            return result
        result.compared[key] += 1
        result.max_diff[key] = max(result.max_diff.get(key, 0.0), d)
    return result


def check(rows: Sequence[Row], namespace: str, filter_node: Node, decide: Decide | None,
          tolerance: float = TOLERANCE) -> CheckResult:
    """Recompute the filter's outputs and (if ``decide`` is given) the decisions; compare."""
    rows = list(rows)
    result = compare_filter(rows, recompute_filter(rows, filter_node, namespace), tolerance)
    if result.ok and decide is not None:
        compare_decisions(rows, decide, tolerance, result)
    return result
