"""The ``speech`` and ``activity`` processes: ground truth in, calibrated distributions out.

The simulator publishes what the person really does, with the conditions it happens in
(``sim/truth/utterance``: the words and the robot-person distance and noise level;
``sim/truth/gesture``: the gesture, distance and occlusion, ``seen`` when the camera looked).
These nodes play the recognisers: each turns the truth into the n-best distribution of the
calibrated model of :mod:`sim.recognizer` (the one piece of recogniser code; the features are
:func:`sim.recognizer.speech_features` / :func:`~sim.recognizer.activity_features`), with its
own generator seeded from ``--seed``, so a run on ``MemoryBus`` is the same for the same seed.

Both report once per simulator tick (20 Hz, DESIGN.md), when ``sim/truth/robot_pose`` of the
tick arrives: the simulator publishes it after the tick's other truth, in the same order they
arrive (the clock, at a higher priority, may overtake the truth, so it is not the trigger), so
what a report says does not depend on the timing of the run.

- :class:`SpeechNode` publishes ``control/speech`` on every tick:
  for each utterance that ended since the last tick (truth stamped at or before the tick), the
  recogniser's n-best list; on a tick without one, the report of a recogniser that heard
  nothing: its posterior given the top hypothesis ``silence`` with an accuracy drawn for the
  latest conditions (``P(silence)`` high, lower in noise and at a distance). The simulated
  person's idle ``silence`` utterances (every few seconds) go through the full recogniser
  and may be heard as words, as on a real robot.
- :class:`ActivityNode` publishes ``control/activity`` on every tick too: for each
  gesture the camera saw since the last tick (``seen``: every ``activity_period_s`` while
  MonitorHumanActivity runs), the recogniser's distribution; on a tick without one, a report
  with ``seen=False`` and the recogniser's prior (no evidence). Every report is stamped with the
  tick it is published at, so the filter can wait for it (layers/filter/schedule.py).

The speech process has a second backend, ``--speech-backend sphinx`` (a run flag: ``layers
launch ... --speech-backend sphinx`` passes it on; :func:`speech_node`): the person's words are synthesised in the
person's voice, mixed with cafeteria noise at the SNR of the truth's conditions and decoded by
PocketSphinx (:mod:`sim.sphinx_node`); its reports take the place of the model's, in the same
``Speech`` message, on the same ticks. A new person (an arrival on ``sim/truth/intent``) gets
a new voice. Between utterances it reports its calibrated rejection (``heard=False``).

A truth label the recogniser does not know is counted in diagnostics (reason ``unknown
label``) and skipped; a kb whose vocabulary differs from the recognisers' is refused earlier,
when the node is built (:func:`sim.scenario.check_vocabulary`).
"""

from __future__ import annotations

import argparse
import logging
from typing import TYPE_CHECKING, Callable

import numpy as np

from layers.runtime.vocabulary import SPEECH_BACKENDS
from layers.suggest import suggest
from layers.transport.bus import Bus, Handle
from layers.transport.messages import (SILENCE, Activity, Speech, TruthGesture, TruthIntent, TruthRobotPose,
                                       TruthUtterance)
from layers.transport.node import Node
from sim.recognizer import (CalibratedRecognizer, RecognizerError, activity_features, activity_recognizer,
                            speech_features, speech_recognizer)
from sim.sphinx import SphinxError
from sim.streams import rng_for

if TYPE_CHECKING:
    from sim.sphinx_node import SphinxListener

log = logging.getLogger(__name__)

ABSENT = "absent"
"""``sim/truth/intent`` while nobody is there (:mod:`sim.node`)."""

DEFAULT_DISTANCE_M = 1.3
DEFAULT_NOISE = 0.3
"""Conditions assumed for the 'heard nothing' report before the first truth utterance."""


class _Recognizing(Node):
    def __init__(self, recognizer: CalibratedRecognizer, seed: int, stream: str) -> None:
        self.recognizer = recognizer
        self.rng = rng_for(seed, stream)
        self.bus: Bus | None = None
        self._handles: list[Handle] = []
        self.published = 0

    def close(self) -> None:
        for h in reversed(self._handles):
            h.close()
        self._handles.clear()

    def _recognize(self, key: str, label: str, features: np.ndarray) -> dict[str, float] | None:
        try:
            return self.recognizer.recognize(label, features, self.rng)
        except RecognizerError as e:
            self.bus.diagnostics.count_rejected(key, "unknown label", str(e))
            log.warning("%s: %s", key, e)
            return None


class SpeechNode(_Recognizing):
    """Truth utterances in, one ``Speech`` n-best list per tick (robot pose truth) out.

    ``listener``: the PocketSphinx backend (:class:`sim.sphinx_node.SphinxListener`) instead of
    the calibrated model; it hears each utterance as audio and reports what it decoded."""

    name = "speech"

    def __init__(self, seed: int = 0, recognizer: CalibratedRecognizer | None = None,
                 listener: Callable[[np.random.Generator], SphinxListener] | None = None) -> None:
        rec = recognizer or speech_recognizer()
        if SILENCE not in rec.labels:
            raise RecognizerError(f"speech node: the recogniser's labels {list(rec.labels)} lack '{SILENCE}'")
        super().__init__(rec, seed, "speech")
        self.listener = listener(self.rng) if listener is not None else None
        self._silence = rec.index(SILENCE)
        self._pending: list[TruthUtterance] = []
        self._conditions = (DEFAULT_DISTANCE_M, DEFAULT_NOISE)
        self._last_tick_ns = -1
        self.episode = 0
        self._present = False

    def start(self, bus: Bus) -> None:
        self.bus = bus
        self._handles = [bus.subscribe("sim/truth/utterance", TruthUtterance, self._on_utterance),
                         bus.subscribe("sim/truth/robot_pose", TruthRobotPose, self._on_tick)]
        if self.listener is not None:  # a new person (a new voice) on each arrival
            self._handles.append(bus.subscribe("sim/truth/intent", TruthIntent, self._on_intent))

    def _on_intent(self, msg: TruthIntent) -> None:
        present = msg.intent != ABSENT
        if present and not self._present:  # the simulator numbers its people; else count arrivals
            self.episode = msg.person if msg.person > 0 else self.episode + 1
        self._present = present

    def _on_utterance(self, u: TruthUtterance) -> None:
        self._pending.append(u)

    def _on_tick(self, pose: TruthRobotPose) -> None:
        now = pose.stamp_ns
        if now <= self._last_tick_ns:          # time went back
            return
        self._last_tick_ns = now
        due = [u for u in self._pending if u.stamp_ns <= now]
        self._pending = [u for u in self._pending if u.stamp_ns > now]
        reports = []
        for u in due:
            self._conditions = (u.distance_m, u.noise)
            if u.utterance == SILENCE:  # the person kept silent: voice activity detection hears nothing
                continue
            heard = self._hear(u)
            if heard is not None:
                reports.append((heard, True))
        if not reports:
            reports.append((self.heard_nothing(), False))
        for nbest, voiced in reports:
            self.bus.publish("control/speech", speech_message(now, nbest, voiced))
            self.published += 1

    def _hear(self, u: TruthUtterance) -> dict[str, float] | None:
        if self.listener is None:
            return self._recognize("sim/truth/utterance", u.utterance, speech_features(*self._conditions))
        try:
            return self.listener.hear(u.utterance, u.distance_m, u.noise, self.episode)
        except SphinxError as e:
            self.bus.diagnostics.count_rejected("sim/truth/utterance", "unknown label", str(e))
            log.warning("sim/truth/utterance: %s", e)
            return None

    def heard_nothing(self) -> dict[str, float]:
        """``P(t | h = silence, q)``, ``q`` drawn for the latest conditions (module docstring);
        with the sphinx backend, its calibrated report of a rejection."""
        if self.listener is not None:
            return self.listener.heard_nothing(*self._conditions)
        rec = self.recognizer
        q = rec.accuracy.draw(speech_features(*self._conditions)[None, :], self.rng)
        return rec.nbest(rec.posterior(np.array([self._silence]), q)[0])


class ActivityNode(_Recognizing):
    """Truth gestures in, one or more ``Activity`` reports per tick (robot pose truth) out."""

    name = "activity"

    def __init__(self, seed: int = 0, recognizer: CalibratedRecognizer | None = None) -> None:
        super().__init__(recognizer or activity_recognizer(), seed, "activity")
        self._pending: list[TruthGesture] = []
        self._last_tick_ns = -1

    def start(self, bus: Bus) -> None:
        self.bus = bus
        self._handles = [bus.subscribe("sim/truth/gesture", TruthGesture, self._on_gesture),
                         bus.subscribe("sim/truth/robot_pose", TruthRobotPose, self._on_tick)]

    def _on_gesture(self, g: TruthGesture) -> None:
        if g.seen:
            self._pending.append(g)

    def _on_tick(self, pose: TruthRobotPose) -> None:
        now = pose.stamp_ns
        if now <= self._last_tick_ns:          # time went back
            return
        self._last_tick_ns = now
        due = [g for g in self._pending if g.stamp_ns <= now]
        self._pending = [g for g in self._pending if g.stamp_ns > now]
        reports = []
        for g in due:
            seen = self._recognize("sim/truth/gesture", g.gesture, activity_features(g.distance_m, g.occlusion))
            if seen is not None:
                reports.append((seen, True))
        if not reports:
            reports.append((self.recognizer.nbest(self.recognizer.prior), False))
        for dist, looked in reports:
            self.bus.publish("control/activity", Activity(stamp_ns=now, activities=tuple(dist),
                                                          probs=tuple(dist.values()), seen=looked))
            self.published += 1


def speech_message(stamp_ns: int, nbest: dict[str, float], heard: bool = True) -> Speech:
    """A ``Speech`` from an n-best dict; ``silence`` is added with probability 0 if it was cut.
    ``heard``: an utterance was detected (False for the reports between utterances)."""
    if SILENCE not in nbest:
        nbest = {**nbest, SILENCE: 0.0}
    return Speech(stamp_ns=stamp_ns, utterances=tuple(nbest), probs=tuple(nbest.values()), heard=heard)


# ---- processes ------------------------------------------------------------------------------

def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The recognisers' own flags (``layers run speech`` / ``layers run activity``; the run flags
    scenario, seed and world come from the process registry)."""
    parser.add_argument("--n-best", type=int, default=None, metavar="K",
                        help="keep the K most likely labels (default: all, the exact posterior)")


BACKENDS = SPEECH_BACKENDS
"""Speech backends (the run flag ``--speech-backend``, :mod:`layers.runtime.vocabulary`): the
calibrated generative model (:mod:`sim.recognizer`) or PocketSphinx on synthesised speech in
cafeteria noise (:mod:`sim.sphinx_node`)."""


def _scenario(args: argparse.Namespace):
    """The scenario of ``--scenario``, its vocabulary checked against the recognisers'."""
    from sim.node import load_scenario
    from sim.scenario import check_vocabulary

    scenario = load_scenario(getattr(args, "scenario", None) or "waiter")
    check_vocabulary(scenario)
    return scenario


def _world(args: argparse.Namespace, scenario=None):
    """The world of ``--scenario`` / ``--world``."""
    from sim.worlds import world_for

    return world_for(scenario if scenario is not None else _scenario(args), getattr(args, "world", None))


def speech_node(seed: int, backend: str = "calibrated", scenario=None, n_best: int | None = None,
                accuracy=None) -> SpeechNode:
    """The ``speech`` node of ``backend`` (:data:`BACKENDS`): the calibrated model with the world's
    ``accuracy`` (default: the simulator's), or ``sphinx``, which reads its phrases, acoustics and
    calibration from ``scenario``'s ``[speech_sphinx]`` (default: the waiter's)."""
    if backend not in BACKENDS:
        raise RecognizerError(f"speech: unknown backend '{backend}'{suggest(backend, BACKENDS)} "
                              f"(backends: {', '.join(BACKENDS)})")
    if backend == "calibrated":
        return SpeechNode(seed, speech_recognizer(n_best, accuracy))
    from sim.node import load_scenario
    from sim.sphinx import config_for
    from sim.sphinx_node import SphinxListener

    config = config_for(scenario if scenario is not None else load_scenario("waiter"))
    listener = SphinxListener.factory(config, seed, n_best)  # fails here, at start, without pocketsphinx or espeak-ng
    return SpeechNode(seed, speech_recognizer(n_best, accuracy), listener=listener)


def make_speech_node(args: argparse.Namespace) -> SpeechNode:
    """``layers run speech``: example ``layers run speech --scenario waiter --seed 3 --speech-backend sphinx``."""
    scenario = _scenario(args)
    return speech_node(getattr(args, "seed", 0) or 0, getattr(args, "speech_backend", None) or "calibrated",
                       scenario, getattr(args, "n_best", None), _world(args, scenario).speech)


def make_activity_node(args: argparse.Namespace) -> ActivityNode:
    """``layers run activity``: example ``layers run activity --scenario waiter --seed 3``."""
    world = _world(args)
    return ActivityNode(getattr(args, "seed", 0) or 0,
                        activity_recognizer(getattr(args, "n_best", None), world.activity))
