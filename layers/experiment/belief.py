"""How good the robot's belief is, tick by tick, against the simulator's ground truth.

A decision can only be as good as the belief it is made on, so the belief is scored on its own.
At every tick (each ``sim/truth/robot_pose``) the true category of every feature is known: the
location whose region holds the true pose, whether a cup is in the robot's hand, the person's
intent and gesture (:func:`sim.scenario.true_categories`), hence the true kb state (the one
whose box holds them; none when the scenario's coverage excludes the combination). Each
``filter/belief`` and ``filter/features`` of that tick is then scored:

- ``log_loss``: mean of ``-ln P(true state)`` (clipped at :data:`FLOOR`), fused, and per feature
  ``-ln p(true category)``; ``top1``: the most likely state (category) is the true one;
- ``consistent``: the most likely state's dialogue categories include the true intent (a state
  that merges cup_a and cup_b counts as right for either), over all ticks;
- ``other_table``: over the ticks where a person wants a cup at one table, the most likely
  state says the other table (its dialogue category is exactly the other one);
- ``absent_detected``: over the ticks where nobody is there, the most likely state says so;
- ``confusion``: ticks by true intent (rows) and the dialogue feature's most likely category.

Pure: a :class:`~layers.experiment.trace.Trace` and the scenario's feature filters in, a
:class:`BeliefScore` out (with the series for a plot of P(true state) over time).
"""

from __future__ import annotations

import bisect
from dataclasses import dataclass, field

import numpy as np

from layers.experiment.trace import Trace
from layers.filter.features import FeatureFilters
from layers.filter.fusion import InconsistentFeatures, fuse
from layers.filter.region import occupancy
from sim.scenario import true_categories

FLOOR = 1e-6
DIALOGUE = "dialogue"
ABSENT = "absent"


class _Steps:
    """The last value set at or before a time (a step function)."""

    def __init__(self, initial) -> None:
        self.t: list[int] = []
        self.v: list = []
        self.initial = initial

    def set(self, t: int, v) -> None:
        self.t.append(t)
        self.v.append(v)

    def at(self, t: int):
        i = bisect.bisect_right(self.t, t)
        return self.v[i - 1] if i else self.initial


def locator(ff: FeatureFilters):
    """``(x, y) -> location category`` whose region cells hold the point."""
    names = ff.categories[ff.index(ff.location.feature)]
    tiny = np.diag([1e-8, 1e-8, 1e-8])

    def locate(x: float, y: float) -> str:
        p = np.zeros(len(names))
        np.add.at(p, ff.location.category_index, occupancy(ff.location.regions, np.array([x, y, 0.0]), tiny))
        return names[int(np.argmax(p))]

    return locate


def truth_per_tick(trace: Trace, ff: FeatureFilters) -> dict[int, dict[str, str]]:
    """Tick stamp -> the true category of every feature (see the module docstring)."""
    intent, gesture = _Steps("absent"), _Steps("leave")
    for m in trace.intents:
        intent.set(m.stamp_ns, m.intent)
    for g in trace.gestures:
        gesture.set(g.stamp_ns, g.gesture)
    held: dict[str, bool] = {}
    holding = _Steps(False)
    for c in trace.cups:
        held[c.cup] = c.held_by == "robot"
        holding.set(c.stamp_ns, any(held.values()))
    locate = locator(ff)
    return {p.stamp_ns: true_categories(location=locate(p.x_m, p.y_m), holding=holding.at(p.stamp_ns),
                                        intent=intent.at(p.stamp_ns), gesture=gesture.at(p.stamp_ns))
            for p in trace.poses}


def true_state(ff: FeatureFilters, cats: dict[str, str]) -> int | None:
    """Index of the kb state whose box holds ``cats``; None if the coverage excludes it."""
    try:
        return int(np.argmax(fuse(ff.fusion, ff.onehot(cats))))
    except InconsistentFeatures:
        return None


@dataclass
class BeliefScore:
    """The belief's score over one run (module docstring)."""

    ticks: int = 0
    uncovered: int = 0
    log_loss: float = float("nan")
    top1: float = float("nan")
    consistent: float = float("nan")
    other_table: float | None = None
    absent_detected: float | None = None
    features: dict[str, dict[str, float]] = field(default_factory=dict)
    confusion: dict[str, dict[str, int]] = field(default_factory=dict)
    t_s: list[float] = field(default_factory=list)
    p_true: list[float] = field(default_factory=list)

    def summary(self) -> dict:
        """The numbers (no series), for the ``belief`` section of the JSON."""
        return {"ticks": self.ticks, "uncovered": self.uncovered, "log_loss": self.log_loss, "top1": self.top1,
                "consistent": self.consistent, "other_table": self.other_table,
                "absent_detected": self.absent_detected, "features": self.features, "confusion": self.confusion}


def _holds(ff: FeatureFilters, k: int, category: str) -> bool:
    """Whether state ``k`` includes dialogue ``category`` (in the factor that holds the dialogue)."""
    for name, cats, mask in zip(ff.fusion.features, ff.fusion.categories, ff.fusion.membership):
        parts = name.split("+")
        if DIALOGUE in parts:
            j = parts.index(DIALOGUE)
            return any(m and c.split("|")[j] == category for c, m in zip(cats, mask[k]))
    raise KeyError(f"no factor of the fusion holds feature '{DIALOGUE}'")


def score_beliefs(trace: Trace, ff: FeatureFilters) -> BeliefScore:
    """Score every belief and feature state of ``trace`` whose tick has a truth."""
    truth = truth_per_tick(trace, ff)
    out = BeliefScore()
    if not truth:
        return out
    i = ff.index(DIALOGUE)
    dialogue = ff.categories[i]
    sets = [frozenset(c for c in dialogue if _holds(ff, k, c)) for k in range(len(ff.fusion.states))]
    index = {s: k for k, s in enumerate(ff.fusion.states)}
    losses, tops, consistent, other, absent = [], [], [], [], []
    for b in trace.beliefs:
        cats = truth.get(b.stamp_ns)
        if cats is None:
            continue
        out.ticks += 1
        s = true_state(ff, cats)
        probs = np.zeros(len(ff.fusion.states))
        for name, p in zip(b.states, b.probs):
            probs[index[name]] = p
        top = int(np.argmax(probs))
        want = cats[DIALOGUE]
        consistent.append(want in sets[top])
        if want.startswith("cup_"):
            other.append(sets[top] == {("cup_b" if want == "cup_a" else "cup_a")})
        if want == ABSENT:
            absent.append(ABSENT in sets[top])
        if s is None:
            out.uncovered += 1
            continue
        p_true = float(probs[s])
        losses.append(-np.log(max(p_true, FLOOR)))
        tops.append(top == s)
        out.t_s.append(b.stamp_ns / 1e9)
        out.p_true.append(p_true)
    out.log_loss = float(np.mean(losses)) if losses else float("nan")
    out.top1 = float(np.mean(tops)) if tops else float("nan")
    out.consistent = float(np.mean(consistent)) if consistent else float("nan")
    out.other_table = float(np.mean(other)) if other else None
    out.absent_detected = float(np.mean(absent)) if absent else None
    feats: dict[str, tuple[list[float], list[bool]]] = {f: ([], []) for f in ff.features}
    confusion: dict[str, dict[str, int]] = {}
    for m in trace.features:
        cats = truth.get(m.stamp_ns)
        if cats is None:
            continue
        for f in ff.features:
            dist = m.features.get(f, {})
            feats[f][0].append(-np.log(max(dist.get(cats[f], 0.0), FLOOR)))
            feats[f][1].append(bool(dist) and max(dist, key=dist.__getitem__) == cats[f])
        d = m.features.get(DIALOGUE, {})
        if d:
            row = confusion.setdefault(cats[DIALOGUE], {c: 0 for c in ff.categories[ff.index(DIALOGUE)]})
            row[max(d, key=d.__getitem__)] += 1
    out.features = {f: {"log_loss": float(np.mean(v[0])), "top1": float(np.mean(v[1]))} for f, v in feats.items() if v[0]}
    out.confusion = confusion
    return out
