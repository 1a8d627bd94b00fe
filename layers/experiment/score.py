"""What the robot did against what each person truly wanted: the waiter's score from ground truth.

Seed 001, section VI.C scores each controller by two tables, built here from the simulator's
truth (``sim/truth/intent``, ``sim/truth/cup``) and what the robot executed
(``sequencer/executed``), never from the robot's belief. The definitions (also in README.md):

**Request** at time ``t``: with the person there at ``t`` (the last ``sim/truth/intent`` at or
before ``t``) and whether the robot holds a cup (the last ``sim/truth/cup`` before ``t``):

- ``Other``: nobody is there, or the person wants no cup;
- ``Fetch cup``: the person wants a cup and the robot holds none;
- ``Put to A`` / ``Put to B``: the person wants a cup at that table and the robot holds one.

**Performed** (what happened, from the truth of the cups and the executed actions):

- ``Fetch cup``: a cup goes into the robot's hand (``held_by`` becomes ``robot``);
- ``Put to A`` / ``Put to B`` / ``Put elsewhere``: a cup leaves the robot's hand and comes to
  rest on table A, table B or anywhere else (the counter, the floor; our column, beyond the paper);
- ``Reassure``: a spoken question (:data:`QUESTIONS`) to a person beyond the first one of the
  same request: the first question to a person in each request phase (``Other``, ``Fetch cup``,
  ``Put to X``) is needed to learn what they want and is not counted, every further one is.
  Questions while nobody is there and watching (``monitor_activity``) are not counted.

The **summary**: ``correct`` = fetches requested (``Fetch cup`` x ``Fetch cup``) plus puts to the
requested table; ``incorrect`` = every other fetch or put; ``reassurance`` = the Reassure column.
Beyond the paper: per **person** (numbered by the simulator in order of arrival), ``served``
(left with reason ``served``: a correct delivery), ``unserved`` (left wanting a cup, not
served), ``present_at_end`` (still there when the run ended: neither); ``time_to_serve_s`` (from
the moment the person's intent became the one they were served, to the correct put);
``reward`` (:data:`REWARD`, fixed here so that a change to the kb's rewards never changes the
score) and ``reward_per_min``.

Pure: a :class:`~layers.experiment.trace.Trace` in, a :class:`Score` out.
"""

from __future__ import annotations

import bisect
import logging
from dataclasses import dataclass, field

from layers.experiment.trace import Trace

log = logging.getLogger(__name__)

ROWS = ("Other", "Fetch cup", "Put to A", "Put to B")
COLUMNS = ("Reassure", "Fetch cup", "Put to A", "Put to B", "Put elsewhere")
QUESTIONS = ("ask_want_cup", "ask_where", "verify_a", "verify_b")
"""The waiter's spoken questions (kb actions whose program says something to the person)."""
TABLES = {"table_a": "Put to A", "table_b": "Put to B"}
REWARD = {"correct_fetch": 10.0, "incorrect_fetch": -10.0, "correct_put": 20.0, "incorrect_put": -20.0,
          "action": -1.0, "question": -0.5}
"""The score's reward: per correct or incorrect fetch and put, per executed action (questions and
watching cost ``question``, idling nothing). The kb's reward rules of December 2026, frozen."""
CHEAP = QUESTIONS + ("monitor_activity",)


@dataclass(frozen=True)
class Event:
    """One scored thing the robot did: at ``t_ns``, for ``person`` (0: nobody), ``request`` x ``performed``."""

    t_ns: int
    person: int
    request: str
    performed: str
    action: str = ""


@dataclass(frozen=True)
class PersonOutcome:
    """One person: when they came and left (None: still there), what they wanted, and why they left."""

    person: int
    arrive_ns: int
    leave_ns: int | None
    intents: tuple[str, ...]
    reason: str
    served_ns: int | None = None
    waited_s: float | None = None

    @property
    def wanted_cup(self) -> bool:
        """Wanted a cup when they left (or were served), or still wants one at the end."""
        return self.reason == "served" or (bool(self.intents) and self.intents[-1].startswith("cup_"))


@dataclass
class Score:
    """The tables and counts of one run (see the module docstring)."""

    minutes: float
    table: dict[str, dict[str, int]]
    events: list[Event] = field(default_factory=list)
    people: list[PersonOutcome] = field(default_factory=list)
    reward: float = 0.0

    @property
    def correct(self) -> int:
        return sum(self.table[r][r] for r in ROWS[1:])

    @property
    def incorrect(self) -> int:
        return sum(n for r in ROWS for c, n in self.table[r].items() if c != "Reassure" and c != r)

    @property
    def reassurance(self) -> int:
        return sum(self.table[r]["Reassure"] for r in ROWS)

    @property
    def served(self) -> int:
        return sum(p.reason == "served" for p in self.people)

    @property
    def unserved(self) -> int:
        return sum(p.leave_ns is not None and p.reason != "served" and p.wanted_cup for p in self.people)

    @property
    def present_at_end(self) -> int:
        return sum(p.leave_ns is None for p in self.people)

    @property
    def time_to_serve_s(self) -> list[float]:
        return [p.waited_s for p in self.people if p.waited_s is not None]

    @property
    def reward_per_min(self) -> float:
        return self.reward / self.minutes if self.minutes > 0 else 0.0

    def summary(self) -> dict:
        """The counts of this run, under the keys of ``layers experiment --json`` (per run, not scaled)."""
        t = self.time_to_serve_s
        return {"correct": self.correct, "incorrect": self.incorrect, "reassurance": self.reassurance,
                "served": self.served, "unserved": self.unserved, "present_at_end": self.present_at_end,
                "people": len(self.people), "wanted_cup": sum(p.wanted_cup for p in self.people),
                "time_to_serve_s": (sum(t) / len(t)) if t else None, "serve_times_s": t, "reward": self.reward,
                "reward_per_min": self.reward_per_min, "minutes": self.minutes,
                "table": {r: dict(c) for r, c in self.table.items()}}


class _Timeline:
    """A step function of simulated time: the value of the last change at or before ``t``."""

    def __init__(self, initial) -> None:
        self.t: list[int] = []
        self.v: list = []
        self.initial = initial

    def set(self, t_ns: int, value) -> None:
        self.t.append(t_ns)
        self.v.append(value)

    def at(self, t_ns: int, strict: bool = False):
        i = (bisect.bisect_left if strict else bisect.bisect_right)(self.t, t_ns)
        return self.v[i - 1] if i else self.initial


def _people(trace: Trace) -> tuple[list[dict], _Timeline]:
    """Each person's arrival, intents and departure; and (person, intent) over time."""
    people: list[dict] = []
    now = _Timeline((0, "absent"))
    current: dict | None = None
    for m in trace.intents:
        if m.intent == "absent":
            if current is not None:
                current["leave_ns"], current["reason"] = m.stamp_ns, m.reason or "left"
                current = None
            now.set(m.stamp_ns, (0, "absent"))
            continue
        if current is None or m.person != current["person"]:
            current = {"person": m.person, "arrive_ns": m.stamp_ns, "leave_ns": None, "reason": "",
                       "intents": [], "since": []}
            people.append(current)
        current["intents"].append(m.intent)
        current["since"].append(m.stamp_ns)
        now.set(m.stamp_ns, (m.person, m.intent))
    return people, now


def request(intent: str, holding: bool) -> str:
    """The row of a request: what a person with ``intent`` wants done, given the robot's hands."""
    if not intent.startswith("cup_"):
        return "Other"
    if not holding:
        return "Fetch cup"
    return "Put to A" if intent == "cup_a" else "Put to B"


def score(trace: Trace) -> Score:
    """The score of one run (module docstring)."""
    people, now = _people(trace)
    holding = _Timeline(False)
    events: list[Event] = []
    held: dict[str, bool] = {}
    releasing: dict[str, int] = {}           # cup -> stamp it left the hand, until it rests somewhere
    for c in trace.cups:
        was = held.get(c.cup, False)
        is_held = c.held_by == "robot"
        if is_held and not was:
            person, intent = now.at(c.stamp_ns)
            events.append(Event(c.stamp_ns, person, request(intent, holding.at(c.stamp_ns, strict=True)), "Fetch cup"))
        if was and not is_held:
            releasing[c.cup] = c.stamp_ns
        if c.cup in releasing and (is_held or c.on):        # at rest (or taken again before)
            t = releasing.pop(c.cup)
            person, intent = now.at(t)
            on = "" if is_held else c.on
            events.append(Event(t, person, request(intent, True), TABLES.get(on, "Put elsewhere")))
        held[c.cup] = is_held
        holding.set(c.stamp_ns, any(held.values()))
    for cup, t in releasing.items():         # never came to rest in the recording
        person, intent = now.at(t)
        events.append(Event(t, person, request(intent, True), "Put elsewhere"))
    asked: set[tuple[int, str]] = set()
    reward = 0.0
    for x in trace.executed:
        reward += REWARD["question"] if x.action in CHEAP else (0.0 if x.action == "idle" else REWARD["action"])
        if x.action not in QUESTIONS or x.outcome == "aborted":
            continue
        person, intent = now.at(x.start_ns)
        if person == 0:
            continue
        row = request(intent, holding.at(x.start_ns))
        if (person, row) in asked:
            events.append(Event(x.start_ns, person, row, "Reassure", x.action))
        asked.add((person, row))
    events.sort(key=lambda e: (e.t_ns, e.performed))
    table = {r: {c: 0 for c in COLUMNS} for r in ROWS}
    for e in events:
        table[e.request][e.performed] += 1
        if e.performed == "Fetch cup":
            reward += REWARD["correct_fetch" if e.request == "Fetch cup" else "incorrect_fetch"]
        elif e.performed != "Reassure":
            reward += REWARD["correct_put" if e.request == e.performed else "incorrect_put"]
    outcomes = []
    for p in people:
        served_ns = waited = None
        if p["reason"] == "served":
            puts = [e for e in events if e.person == p["person"] and e.performed == e.request
                    and e.performed.startswith("Put")]
            if puts:  # waited from the moment they came to want what they were served
                served_ns = puts[-1].t_ns
                start = max(t for t in p["since"] if t <= served_ns)
                waited = (served_ns - start) / 1e9
        outcomes.append(PersonOutcome(p["person"], p["arrive_ns"], p["leave_ns"], tuple(p["intents"]),
                                      p["reason"], served_ns, waited))
    return Score(trace.minutes, table, events, outcomes, reward)
