"""Simulated people: they arrive, want a cup (or not) at table A or B, answer and point, and leave.

At most one person is at the robot's ``person_spot`` at a time. With :class:`HumanBehaviour`
``h`` (defaults stand in for the knowledge base's human-behaviour rules):

- nobody there: a person arrives at rate ``h.arrival_rate_per_s`` (exponential waiting time);
- on arrival the hidden intent is drawn: ``wants ~ Bernoulli(p_wants_cup)``, and
  ``where = a`` with probability ``p_where_a`` (else ``b``); while present, the intent is drawn
  again at rate ``change_rate_per_s`` (so its stationary law is the same);
- present: the person leaves at rate ``leave_rate_per_s``, and instead of answering an
  utterance with probability ``p_leave_per_utterance``; served the right cup, they leave;
- answers, after ``reply_delay_s``, each ``utterance_s`` long (``p_answer`` that they answer at
  all; what they say matches the intent with probability ``p_say_consistent``):
  ``ask`` -> ``want`` / ``no``; ``ask_where`` -> ``a`` / ``b`` (``no`` if no cup is wanted),
  pointing with probability ``p_point``, towards the intended table with probability
  ``p_point_consistent``; ``verify_want`` / ``verify_a`` / ``verify_b`` -> ``yes`` / ``no``; a
  bare ``verify`` checks the person's own last answer;
- after ``silence_s`` without a word, a ``silence`` utterance is emitted (seed 001, IV.B.2: idle
  utterances fill the gaps), whether or not anyone is there.

Gestures: ``wave`` on arrival (probability ``p_wave_on_arrival``), ``point_a`` / ``point_b``
while answering where, ``idle`` otherwise, ``leave`` while nobody is there.
"""

from __future__ import annotations

import difflib
import logging
from dataclasses import dataclass

import numpy as np

log = logging.getLogger(__name__)

ROBOT_UTTERANCES = ("ask", "ask_where", "verify", "verify_want", "verify_a", "verify_b", "greet", "bye")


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
    kind: str   # "say" (utterance starts) or "end" (utterance ends) or "gesture_end"
    value: str


class People:
    """The person process; ``step(dt)`` advances it and returns what happened."""

    def __init__(self, behaviour: HumanBehaviour, rng: np.random.Generator) -> None:
        self.h = behaviour
        self.rng = rng
        self.t_s = 0.0
        self.present = False
        self.wants = False
        self.where = "a"
        self.utterance = "silence"     # being spoken now
        self.gesture = "leave"
        self.last_said = ""
        self._last_word_s = 0.0
        self._pending: list[_Pending] = []
        self.episode = 0

    # ---- what the robot does to the person -------------------------------------------------
    def hear(self, robot_utterance: str) -> None:
        """React to a robot utterance (``ROBOT_UTTERANCES``); nothing if nobody is there."""
        if robot_utterance not in ROBOT_UTTERANCES:
            close = difflib.get_close_matches(robot_utterance, ROBOT_UTTERANCES, n=1)
            hint = f"; did you mean '{close[0]}'?" if close else ""
            raise PeopleError(f"people: unknown robot utterance '{robot_utterance}'{hint}; expected one "
                              f"of {list(ROBOT_UTTERANCES)}")
        if not self.present or robot_utterance in ("greet", "bye"):
            return
        if self.rng.random() < self.h.p_leave_per_utterance:
            self._pending.append(_Pending(self.t_s + self.h.reply_delay_s, "leave", "mid-dialogue"))
            return
        if self.rng.random() >= self.h.p_answer:
            return
        truthful = self.rng.random() < self.h.p_say_consistent
        word, point = self._answer(robot_utterance, truthful)
        start = self.t_s + self.h.reply_delay_s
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
        h = self.h
        if not self.present:
            if self.rng.random() < 1.0 - np.exp(-h.arrival_rate_per_s * dt):
                self._arrive(out)
        else:
            if self.rng.random() < 1.0 - np.exp(-h.leave_rate_per_s * dt):
                self._leave(out, "wandered off")
            elif self.rng.random() < 1.0 - np.exp(-h.change_rate_per_s * dt):
                self._draw_intent()
                out.append(Event(self.t_s, "intent", self.intent))
        due = [p for p in self._pending if p.t_s <= self.t_s]
        self._pending = [p for p in self._pending if p.t_s > self.t_s]
        for p in sorted(due, key=lambda p: p.t_s):
            self._fire(p, out)
        if self.t_s - self._last_word_s >= h.silence_s and self.utterance == "silence":
            self._last_word_s = self.t_s
            out.append(Event(self.t_s, "utterance", "silence"))
        return out

    @property
    def intent(self) -> str:
        """``none`` or ``cup_a`` / ``cup_b``."""
        return f"cup_{self.where}" if self.wants else "none"

    # ---- internals -------------------------------------------------------------------------
    def _draw_intent(self) -> None:
        self.wants = bool(self.rng.random() < self.h.p_wants_cup)
        self.where = "a" if self.rng.random() < self.h.p_where_a else "b"

    def _arrive(self, out: list[Event]) -> None:
        self.present = True
        self.episode += 1
        self.last_said = ""
        self._draw_intent()
        out.append(Event(self.t_s, "arrive", self.intent))
        self._set_gesture("wave" if self.rng.random() < self.h.p_wave_on_arrival else "idle", out)
        if self.gesture == "wave":
            self._pending.append(_Pending(self.t_s + self.h.gesture_s, "gesture", "idle"))

    def _leave(self, out: list[Event], why: str) -> None:
        if not self.present:
            return
        self.present = False
        self._pending = []
        self.utterance = "silence"
        out.append(Event(self.t_s, "leave", why))
        self._set_gesture("leave", out)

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

    def _answer(self, u: str, truthful: bool) -> tuple[str, str]:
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
            if self.rng.random() < self.h.p_point:
                right = self.rng.random() < self.h.p_point_consistent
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
