"""Simulated people: they arrive, want a cup (or not) at table A or B, answer and point, and leave.

At most one person is at the robot's ``person_spot`` at a time. People are numbered ``k = 1, 2,
...`` in order of arrival, and what person ``k`` does of their own accord is drawn from their own
random stream (:mod:`sim.streams`: ``people`` for their plan, ``answers`` for their replies), so
that two runs with one seed meet the same people whatever the robot does. With
:class:`HumanBehaviour` ``h``:

- person ``k`` arrives ``Exp(h.arrival_rate_per_s)`` seconds after person ``k - 1`` has left (or
  after the start), at the first tick at or after that time;
- on arrival their intent is drawn: ``wants ~ Bernoulli(p_wants_cup)``, and ``where = a`` with
  probability ``p_where_a`` (else ``b``); while present it is drawn again at rate
  ``change_rate_per_s`` (so its stationary law is the same);
- they stay ``Exp(leave_rate_per_s)`` seconds unless they leave earlier: served the right cup
  (a second after the delivery), instead of answering an utterance (``p_leave_per_utterance``),
  or out of patience when asked a question they have been asked before (``p_leave_per_repeat``
  per repetition);
- answers, after ``reply_delay_s``, each ``utterance_s`` long (``p_answer`` that they answer at
  all; what they say matches the intent with probability ``p_say_consistent``):
  ``ask`` -> ``want`` / ``no``; ``ask_where`` -> ``a`` / ``b`` (``no`` if no cup is wanted),
  pointing with probability ``p_point``, towards the intended table with probability
  ``p_point_consistent``; ``verify_want`` / ``verify_a`` / ``verify_b`` -> ``yes`` / ``no``; a
  bare ``verify`` checks the person's own last answer;
- after ``silence_s`` without a word, a ``silence`` utterance is emitted (seed 001, IV.B.2: idle
  utterances fill the gaps), whether or not anyone is there.

Only the departures the robot causes (service, impatience, leaving mid-dialogue) and the
answers depend on the robot; the next person's arrival gap, intent, stay and intent changes do
not. Gestures: ``wave`` on arrival (probability ``p_wave_on_arrival``), ``point_a`` /
``point_b`` while answering where, ``idle`` otherwise, ``leave`` while nobody is there.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np

from layers.suggest import suggest
from sim.streams import rng_for

log = logging.getLogger(__name__)

ROBOT_UTTERANCES = ("ask", "ask_where", "verify", "verify_want", "verify_a", "verify_b", "greet", "bye")
LEAVE_REASONS = ("wandered off", "served", "mid-dialogue", "impatient")
"""Why a person left (the value of a ``leave`` event)."""


class PeopleError(ValueError):
    """A behaviour parameter or a robot utterance is invalid."""


@dataclass(frozen=True)
class HumanBehaviour:
    arrival_rate_per_s: float = 1 / 20
    leave_rate_per_s: float = 1 / 120
    p_wants_cup: float = 0.6
    p_where_a: float = 0.5
    change_rate_per_s: float = 1 / 200
    p_answer: float = 0.95
    p_say_consistent: float = 0.9
    p_point: float = 0.7
    p_point_consistent: float = 0.9
    p_wave_on_arrival: float = 0.6
    p_leave_per_utterance: float = 0.03
    p_leave_per_repeat: float = 0.0
    reply_delay_s: float = 0.6
    utterance_s: float = 0.8
    gesture_s: float = 2.0
    silence_s: float = 3.0

    def __post_init__(self) -> None:
        for name, value in self.__dict__.items():
            if not np.isfinite(value) or value < 0:
                raise PeopleError(f"human behaviour: {name} = {value}, expected a finite number >= 0")
            if name.startswith("p_") and value > 1:
                raise PeopleError(f"human behaviour: {name} = {value}, expected a probability in [0, 1]")


@dataclass(frozen=True)
class Event:
    """Something the person did at ``t_s``: arrive, leave, intent, utterance (ended), gesture."""

    t_s: float
    kind: str
    value: str


@dataclass
class _Pending:
    t_s: float
    kind: str   # "say" (utterance starts), "end" (utterance ends), "gesture", "leave"
    value: str


def _exponential(rng: np.random.Generator, rate: float) -> float:
    """A waiting time at ``rate`` per second (inf when the rate is 0); always one draw."""
    u = float(rng.standard_exponential())
    return u / rate if rate > 0 else math.inf


class Person:
    """What person ``k`` does of their own accord, drawn lazily from their own stream."""

    def __init__(self, h: HumanBehaviour, seed: int, k: int, after_s: float) -> None:
        self.k = k
        self._plan = rng_for(seed, "people", k)
        self.answers = rng_for(seed, "answers", k)
        self.arrive_s = after_s + _exponential(self._plan, h.arrival_rate_per_s)
        self.wants, self.where = self.draw_intent(h)
        self.wave = bool(self._plan.random() < h.p_wave_on_arrival)
        self.leave_s = self.arrive_s + _exponential(self._plan, h.leave_rate_per_s)
        self.change_s = self.arrive_s + _exponential(self._plan, h.change_rate_per_s)

    def draw_intent(self, h: HumanBehaviour) -> tuple[bool, str]:
        wants = bool(self._plan.random() < h.p_wants_cup)
        return wants, ("a" if self._plan.random() < h.p_where_a else "b")

    def next_change(self, h: HumanBehaviour) -> tuple[bool, str]:
        """The intent drawn at ``change_s``; schedules the change after it."""
        intent = self.draw_intent(h)
        self.change_s += _exponential(self._plan, h.change_rate_per_s)
        return intent


class People:
    """The person process; ``step(dt)`` advances it and returns what happened."""

    def __init__(self, behaviour: HumanBehaviour, seed: int = 0) -> None:
        self.h = behaviour
        self.seed = int(seed)
        self.t_s = 0.0
        self.present = False
        self.wants = False
        self.where = "a"
        self.utterance = "silence"     # being spoken now
        self.gesture = "leave"
        self.last_said = ""
        self.left_why = ""             # why the last person left
        self._asked: set[str] = set()  # what the person now there has been asked
        self._last_word_s = 0.0
        self._pending: list[_Pending] = []
        self.person = Person(behaviour, self.seed, 1, 0.0)

    @property
    def episode(self) -> int:
        """The number of the person there now (or of the last one; 0 before the first)."""
        return self.person.k if self.present else self.person.k - 1

    # ---- what the robot does to the person -------------------------------------------------
    def hear(self, robot_utterance: str) -> None:
        """React to a robot utterance (``ROBOT_UTTERANCES``); nothing if nobody is there."""
        if robot_utterance not in ROBOT_UTTERANCES:
            hint = suggest(robot_utterance, ROBOT_UTTERANCES)
            raise PeopleError(f"people: unknown robot utterance '{robot_utterance}'{hint}; expected one "
                              f"of {list(ROBOT_UTTERANCES)}")
        if not self.present or robot_utterance in ("greet", "bye"):
            return
        rng, h = self.person.answers, self.h
        repeated = robot_utterance in self._asked
        self._asked.add(robot_utterance)
        # always the same draws per utterance, so that one answer does not shift the next ones
        u_leave, u_repeat, u_answer, u_truth, u_point, u_right = rng.random(6)
        if u_leave < h.p_leave_per_utterance:
            self._pending.append(_Pending(self.t_s + h.reply_delay_s, "leave", "mid-dialogue"))
            return
        if repeated and u_repeat < h.p_leave_per_repeat:
            self._pending.append(_Pending(self.t_s + h.reply_delay_s, "leave", "impatient"))
            return
        if u_answer >= h.p_answer:
            return
        word, point = self._answer(robot_utterance, u_truth < h.p_say_consistent, u_point, u_right)
        start = self.t_s + h.reply_delay_s
        self._pending.append(_Pending(start, "say", word))
        if point:
            self._pending.append(_Pending(start, "gesture", point))

    def deliver(self, location: str) -> bool:
        """The robot put a cup at ``location`` (``a`` / ``b``): right if wanted there; then they leave."""
        right = self.present and self.wants and location == self.where
        if right:
            self._pending.append(_Pending(self.t_s + 1.0, "leave", "served"))
        return right

    # ---- time ------------------------------------------------------------------------------
    def step(self, dt: float) -> list[Event]:
        self.t_s += dt
        out: list[Event] = []
        p = self.person
        if not self.present:
            if self.t_s >= p.arrive_s:
                self._arrive(out)
        elif self.t_s >= p.leave_s:
            self._leave(out, "wandered off")
        elif self.t_s >= p.change_s:
            self.wants, self.where = p.next_change(self.h)
            out.append(Event(self.t_s, "intent", self.intent))
        due = [q for q in self._pending if q.t_s <= self.t_s]
        self._pending = [q for q in self._pending if q.t_s > self.t_s]
        for q in sorted(due, key=lambda q: q.t_s):
            self._fire(q, out)
        if self.t_s - self._last_word_s >= self.h.silence_s and self.utterance == "silence":
            self._last_word_s = self.t_s
            out.append(Event(self.t_s, "utterance", "silence"))
        return out

    @property
    def intent(self) -> str:
        """``none`` or ``cup_a`` / ``cup_b``."""
        return f"cup_{self.where}" if self.wants else "none"

    # ---- internals -------------------------------------------------------------------------
    def _arrive(self, out: list[Event]) -> None:
        p = self.person
        self.present = True
        self.last_said = ""
        self._asked = set()
        self.wants, self.where = p.wants, p.where
        out.append(Event(self.t_s, "arrive", self.intent))
        self._set_gesture("wave" if p.wave else "idle", out)
        if self.gesture == "wave":
            self._pending.append(_Pending(self.t_s + self.h.gesture_s, "gesture", "idle"))

    def _leave(self, out: list[Event], why: str) -> None:
        if not self.present:
            return
        self.present = False
        self.left_why = why
        self._pending = []
        self.utterance = "silence"
        out.append(Event(self.t_s, "leave", why))
        self._set_gesture("leave", out)
        self.person = Person(self.h, self.seed, self.person.k + 1, self.t_s)

    def _set_gesture(self, g: str, out: list[Event]) -> None:
        if g != self.gesture:
            self.gesture = g
            out.append(Event(self.t_s, "gesture", g))

    def _fire(self, p: _Pending, out: list[Event]) -> None:
        if p.kind == "leave":
            self._leave(out, p.value)
        elif p.kind == "say":
            self.utterance = p.value
            self._pending.append(_Pending(p.t_s + self.h.utterance_s, "end", p.value))
        elif p.kind == "end":
            self.utterance = "silence"
            self.last_said = p.value
            self._last_word_s = self.t_s
            out.append(Event(self.t_s, "utterance", p.value))
        elif p.kind == "gesture" and self.present:
            self._set_gesture(p.value, out)
            if p.value != "idle":
                self._pending.append(_Pending(p.t_s + self.h.gesture_s, "gesture", "idle"))

    def _answer(self, u: str, truthful: bool, u_point: float, u_right: float) -> tuple[str, str]:
        """The word said (and a pointing gesture or ``""``) in reply to robot utterance ``u``."""
        other = {"a": "b", "b": "a", "want": "no", "no": "want", "yes": "no"}
        if u == "ask":
            word = "want" if self.wants else "no"
            return (word if truthful else other[word]), ""
        if u == "ask_where":
            if not self.wants:
                return ("no" if truthful else self.where), ""
            word = self.where if truthful else other[self.where]
            point = ""
            if u_point < self.h.p_point:
                right = u_right < self.h.p_point_consistent
                point = "point_" + (self.where if right else other[self.where])
            return word, point
        if u == "verify":
            claim = {"want": self.wants, "no": not self.wants, "a": self.wants and self.where == "a",
                     "b": self.wants and self.where == "b"}.get(self.last_said)
            if claim is None:
                return "silence", ""
        else:
            claim = {"verify_want": self.wants, "verify_a": self.wants and self.where == "a",
                     "verify_b": self.wants and self.where == "b"}[u]
        word = "yes" if claim else "no"
        return (word if truthful else ("no" if claim else "yes")), ""
