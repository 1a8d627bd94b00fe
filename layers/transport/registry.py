"""The one registry from key expression to message type and quality of service.

Keys here are relative to the namespace (DESIGN.md, "Key expressions"): the bus prefixes
``{ns}/``. Each :class:`Stream` names its message type and its :class:`Qos`:

- measurements (localization, speech, activity, force-torque) are best effort and *drop* under
  congestion: a fresher one follows 50 ms later;
- commands and events (skill goals and statuses, decisions, the decide query, executed actions,
  ground truth) are reliable and *block* under congestion: losing one changes behaviour;
- state (clock, features, belief, sequencer status) is reliable, blocks, and is *latched*: a
  late joiner receives the last sample (the simulator waits on the belief at ``--rate max``, so
  the clock and belief must not be lost);
- faults (``faults/inject/{id}``, ``faults/process/{process}``, ``faults/effect/{process}/{id}``)
  are events, reliable, and latched, one key per fault (and per process for its effect): a
  process that starts while faults are active learns of each of them before it publishes;
- diagnostics are best effort, dropped first, at background priority;
- the Foxglove view of the run (``viz/...``) is reliable at a low priority; its static map is
  latched.

Each stream also bounds the size of its payloads (:attr:`Stream.max_bytes`, default
:data:`MAX_BYTES`): a receiver refuses a longer one before decoding it.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Literal

from layers.transport import keyexpr
from layers.suggest import suggest
from layers.transport.foxglove import FrameTransform, Log, SceneUpdate
from layers.transport.messages import (
    Activity, Belief, Clock, Control, ControlState, DecideRequest, Decision, Diagnostics, Executed, FaultEvent,
    Features, ForceTorque, Localization, Message, SequencerStatus, SkillGoal, SkillStatus,
    Speech, TruthCup, TruthGesture, TruthIntent, TruthRobotPose, TruthUtterance,
)

DEFAULT_NAMESPACE = "robot"
ALIVE = "alive"
"""Relative prefix of liveliness tokens: ``{ns}/alive/{process}``."""

Priority = Literal[
    "real_time", "interactive_high", "interactive_low", "data_high", "data", "data_low", "background"
]


class UnknownKey(ValueError):
    """A key matches no stream of the registry (or more than one); suggests the closest."""


@dataclass(frozen=True)
class Qos:
    """Delivery of a stream: reliability, congestion control (block or drop), priority, latching."""

    reliable: bool
    block: bool
    priority: Priority = "data"
    latched: bool = False


MEASUREMENT = Qos(reliable=False, block=False, priority="data")
COMMAND = Qos(reliable=True, block=True, priority="interactive_high")
STATE = Qos(reliable=True, block=True, priority="data_high", latched=True)
EVENT = Qos(reliable=True, block=True, priority="data")
BACKGROUND = Qos(reliable=False, block=False, priority="background")
FAULT = Qos(reliable=True, block=True, priority="data", latched=True)
VIZ = Qos(reliable=True, block=True, priority="data_low")
VIZ_STATE = Qos(reliable=True, block=True, priority="data_low", latched=True)


MAX_BYTES = 64 * 1024
"""Default bound on the size of one payload of a stream (request or reply), in bytes. The
largest messages of a recorded ``layers demo --rate max --minutes 3`` (waiter, hpomdp): the
static map 6.7 KB, diagnostics 1.1 KB, a belief 1.0 KB (28 states), a scene update 0.7 KB,
every other message under 0.5 KB."""
BELIEF_BYTES = 256 * 1024
"""Bound of the streams that carry a belief (``filter/belief``, the ``reasoner/decide``
request): 23 to 37 bytes a state (its name and probability), so 7000 states or more (waiter
has 28)."""
MAP_BYTES = 512 * 1024
"""Bound of the static map (``viz/map``), which grows with the world's region cells and nodes
(about 250 bytes each; waiter's map is 6.7 KB)."""


@dataclass(frozen=True)
class Stream:
    """A family of keys (``pattern``, relative), its message type and QoS.

    For a queryable stream, ``kind`` is the request type and ``reply`` the reply type.
    ``max_bytes`` bounds the size of every payload of the stream (requests and replies alike):
    a longer one is refused where it enters a process, before it is decoded
    (:func:`layers.transport.bus.receiver`). The default, :data:`MAX_BYTES`, is far above every
    message the system sends (a belief is about 1 KiB); a stream whose messages grow with the
    kb gets its own bound.
    """

    pattern: str
    kind: type[Message]
    qos: Qos
    reply: type[Message] | None = None
    max_bytes: int = MAX_BYTES


STREAMS: tuple[Stream, ...] = (
    Stream("clock", Clock, STATE),
    Stream("control/localization", Localization, MEASUREMENT),
    Stream("control/speech", Speech, MEASUREMENT),
    Stream("control/activity", Activity, MEASUREMENT),
    Stream("control/force_torque", ForceTorque, MEASUREMENT),
    Stream("control/skill/*/goal", SkillGoal, COMMAND),
    Stream("control/skill/*/status", SkillStatus, COMMAND),
    Stream("filter/features", Features, STATE),
    Stream("filter/belief", Belief, STATE, max_bytes=BELIEF_BYTES),
    Stream("reasoner/decide", DecideRequest, COMMAND, reply=Decision, max_bytes=BELIEF_BYTES),
    Stream("reasoner/decision", Decision, COMMAND),
    Stream("sequencer/status", SequencerStatus, STATE),
    Stream("sequencer/executed", Executed, COMMAND),
    Stream("sim/truth/intent", TruthIntent, EVENT),
    Stream("sim/truth/utterance", TruthUtterance, EVENT),
    Stream("sim/truth/gesture", TruthGesture, EVENT),
    Stream("sim/truth/robot_pose", TruthRobotPose, EVENT),
    Stream("sim/truth/cup", TruthCup, EVENT),
    Stream("faults/**", FaultEvent, FAULT),
    Stream("viz/map", SceneUpdate, VIZ_STATE, max_bytes=MAP_BYTES),
    Stream("viz/scene", SceneUpdate, VIZ),
    Stream("viz/tf", FrameTransform, VIZ),
    Stream("viz/log", Log, VIZ),
    Stream("diagnostics/*", Diagnostics, BACKGROUND),
    Stream("recorder/control", Control, COMMAND, reply=ControlState),
    Stream("replay/control", Control, COMMAND, reply=ControlState),
)


def _unknown(key: str, problem: str) -> UnknownKey:
    hint = suggest(key, [s.pattern for s in STREAMS], cutoff=0.5)
    return UnknownKey(f"key '{key}' {problem}{hint}")


@functools.lru_cache(maxsize=1024)
def stream_for(key: str) -> Stream:
    """The stream of relative key ``key``: a concrete key, or an expression within one stream.

    ``control/skill/drive/goal`` and ``control/skill/*/goal`` give the skill-goal stream;
    ``control/**`` spans several types and is refused (subscribe to it raw).
    """
    keyexpr.check(key)
    matches = [s for s in STREAMS if keyexpr.includes(s.pattern, key)]
    if len(matches) == 1:
        return matches[0]
    if matches:
        raise _unknown(key, f"matches several streams {[s.pattern for s in matches]}")
    spanned = [s.pattern for s in STREAMS if keyexpr.intersects(s.pattern, key)]
    if spanned:
        raise UnknownKey(
            f"key '{key}' spans streams of different types {spanned}; "
            "subscribe to each, or subscribe raw"
        )
    raise _unknown(key, "is not a key of the registry")


def type_for(key: str) -> type[Message]:
    """The message type published on relative key ``key``."""
    return stream_for(key).kind


def qos_for(key: str) -> Qos:
    """The QoS of relative key ``key``."""
    return stream_for(key).qos


def check_namespace(ns: str) -> str:
    """Return ``ns`` if it is a valid namespace: a concrete key expression, e.g. ``robot``."""
    keyexpr.check(ns)
    if not keyexpr.is_concrete(ns):
        raise keyexpr.KeyExprError(f"namespace '{ns}' must not contain wildcards")
    return ns


def check_process(name: str) -> str:
    """Return ``name`` if it can name a process in keys (one chunk: ``diagnostics/{name}``)."""
    return keyexpr.check_chunk(name, "process name")


def full_key(ns: str, rel: str) -> str:
    """``{ns}/{rel}``: the key on the wire and the MCAP topic."""
    if type(ns) is str and type(rel) is str:
        return _full_key(ns, rel)
    return _full_key.__wrapped__(ns, rel)


@functools.lru_cache(maxsize=4096)
def _full_key(ns: str, rel: str) -> str:
    """The checks and the key, once per (namespace, key): errors are raised, never cached."""
    check_namespace(ns)
    keyexpr.check(rel)
    return f"{ns}/{rel}"


def relative_key(ns: str, full: str) -> str:
    """Inverse of :func:`full_key`: strip ``{ns}/``; raise if ``full`` is outside ``ns``."""
    if type(ns) is str and type(full) is str:
        return _relative_key(ns, full)
    return _relative_key.__wrapped__(ns, full)


@functools.lru_cache(maxsize=4096)
def _relative_key(ns: str, full: str) -> str:
    prefix = f"{check_namespace(ns)}/"
    if not full.startswith(prefix) or len(full) == len(prefix):
        raise UnknownKey(f"key '{full}' is not under namespace '{ns}'")
    return full[len(prefix):]
