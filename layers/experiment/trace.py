"""A run's messages as typed sequences by key: what scoring, reports and plots read.

A :class:`Trace` is built the same way from a recording (``layers report FILE.mcap``: the
``(log_time_ns, key, bytes)`` rows of :func:`layers.transport.recording.read_recording`) and from a
run on ``MemoryBus`` (:mod:`layers.experiment.memory` taps the same keys), so that a distributed
run and an in-process one are scored by the same code. Only the keys listed in :data:`KEYS` are
kept; each is decoded and validated by the codec (a payload that does not decode is counted in
``Trace.rejected`` by key and skipped, never fatal). Pure: bytes or messages in, a Trace out.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import Iterable

from layers.transport import codec
from layers.transport.messages import (
    Activity, Belief, Clock, Decision, Executed, Features, Localization, Message, Speech, TruthCup, TruthGesture,
    TruthIntent, TruthRobotPose, TruthUtterance,
)

log = logging.getLogger(__name__)

KEYS: dict[str, tuple[str, type[Message]]] = {
    "sim/truth/intent": ("intents", TruthIntent),
    "sim/truth/cup": ("cups", TruthCup),
    "sim/truth/robot_pose": ("poses", TruthRobotPose),
    "sim/truth/utterance": ("utterances", TruthUtterance),
    "sim/truth/gesture": ("gestures", TruthGesture),
    "sequencer/executed": ("executed", Executed),
    "reasoner/decision": ("decisions", Decision),
    "filter/belief": ("beliefs", Belief),
    "filter/features": ("features", Features),
    "control/speech": ("speech", Speech),
    "control/activity": ("activity", Activity),
    "control/localization": ("localization", Localization),
    "clock": ("clocks", Clock),
}
"""Relative key -> (Trace field, message type)."""

SCORING_KEYS = ("sim/truth/intent", "sim/truth/cup", "sequencer/executed", "clock")
"""The keys the decision score needs (a fast experiment taps only these)."""
BELIEF_KEYS = SCORING_KEYS + ("sim/truth/robot_pose", "sim/truth/gesture", "sim/truth/utterance", "filter/belief",
                              "filter/features")
"""... and those the belief's score needs too (:mod:`layers.experiment.belief`)."""


@dataclass
class Trace:
    """The messages of one run by kind, each list in the order the messages were recorded."""

    intents: list[TruthIntent] = field(default_factory=list)
    cups: list[TruthCup] = field(default_factory=list)
    poses: list[TruthRobotPose] = field(default_factory=list)
    utterances: list[TruthUtterance] = field(default_factory=list)
    gestures: list[TruthGesture] = field(default_factory=list)
    executed: list[Executed] = field(default_factory=list)
    decisions: list[Decision] = field(default_factory=list)
    beliefs: list[Belief] = field(default_factory=list)
    features: list[Features] = field(default_factory=list)
    speech: list[Speech] = field(default_factory=list)
    activity: list[Activity] = field(default_factory=list)
    localization: list[Localization] = field(default_factory=list)
    clocks: list[Clock] = field(default_factory=list)
    start_ns: int | None = None
    end_ns: int = 0
    rejected: dict[str, int] = field(default_factory=dict)
    run: dict[str, str] = field(default_factory=dict)

    def add(self, key: str, msg: Message) -> None:
        """Append ``msg`` of ``key`` (a key of :data:`KEYS`; others are ignored)."""
        entry = KEYS.get(key)
        if entry is None:
            return
        getattr(self, entry[0]).append(msg)
        stamp = msg.stamp_ns
        if key == "clock" or self.start_ns is None:
            self.start_ns = stamp if self.start_ns is None else min(self.start_ns, stamp)
        self.end_ns = max(self.end_ns, stamp)

    def add_raw(self, key: str, data: bytes) -> None:
        entry = KEYS.get(key)
        if entry is None:
            return
        try:
            msg = codec.decode(data, entry[1])
        except codec.DecodeError as e:
            self.rejected[key] = self.rejected.get(key, 0) + 1
            log.warning("trace: '%s' payload skipped: %s", key, e)
            return
        self.add(key, msg)

    @property
    def minutes(self) -> float:
        """Simulated minutes from the first to the last message (clock or other)."""
        return 0.0 if self.start_ns is None else (self.end_ns - self.start_ns) / 60e9


def from_rows(rows: Iterable[tuple[int, str, bytes]], keys: Iterable[str] | None = None,
              run: dict[str, str] | None = None) -> Trace:
    """A trace of recorded ``(log_time_ns, key, data)`` rows, keeping ``keys`` (default :data:`KEYS`)."""
    wanted = set(KEYS if keys is None else keys)
    trace = Trace(run=dict(run or {}))
    for _, key, data in rows:
        if key in wanted:
            trace.add_raw(key, data)
    for name in ("intents", "cups", "poses", "executed", "beliefs", "features", "decisions"):
        getattr(trace, name).sort(key=lambda m: m.stamp_ns)  # recorded order may differ from stamp order
    return trace
