"""The feature filters of a scenario over simulated time: measurements, robot acts, prediction.

:class:`FeatureTracker` keeps one distribution per *factor* of the belief
(:class:`~layers.filter.features.FeatureFilters`): the location (eqs. 3-4), holding, and each HMM
group (:mod:`layers.filter.joint`: the dialogue and activity HMMs of eq. 5, filtered jointly
where the kb says one is given the other). Its feature state (eq. 1) is the marginal of each
feature.

**Utterances are steps.** A recogniser report that heard an utterance is the measurement of
eq. 5 for the HMM step it falls in; a report with ``heard=False`` (speech between utterances, a
camera that did not look) only says that the sensor is alive, and the HMM keeps predicting,
except in one case: **no answer**. When the robot asked something (a robot act with an answer
table) and nothing was heard within the answer window, that silence is measured once, with the
answer table's no-answer label: nobody answers when nobody is there.

**Robot acts** (eq. 5's u) are the robot's utterances: :meth:`FeatureTracker.on_act` (the
node reads them off the kb's skill goals, e.g. SpeakText's ``utterance``, when the goal
succeeds), or, for an HMM whose acts the kb does not read off a skill, the act of an executed
action (:meth:`FeatureTracker.on_executed`). An act drives the HMM's next transition, and the
answers heard within ``answer_ns`` after it are measured with its answer table.

**Time** (:class:`TimeConfig`). Each HMM makes one transition per ``step_ns`` of clock time; a
tick without a measurement predicts with the pending robot act (once) or the idle act. The
holding filter predicts once per ``tick_ns``. The localisation filter has no motion model: it
keeps the last Gaussian and inflates its (x, y) variances by ``location_diffusion_m2_per_s``
times its age. A feature whose sensor has been silent for more than ``stale_after_ns`` is
reported in ``stale``; it keeps predicting, so its distribution flattens.

**Rejection.** ``on_*`` raise :class:`Rejected` (with a short ``reason``) and change nothing
when a measurement is not finite, not a distribution, names a label the kb does not know, has
likelihood zero everywhere, or would make every state impossible.

Pure: numpy in, numpy out, no I/O and no clock; time comes in as arguments.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from layers.clock import TICK_NS
from layers.control.skills import OUTCOMES
from layers.filter import holding as holding_math
from layers.filter import joint
from layers.filter.features import FORCE_TORQUE, LOCALIZATION, FeatureFilters
from layers.filter.fusion import FeatureState, InconsistentFeatures, fuse
from layers.filter.hmm import ImpossibleMeasurement
from layers.filter.holding import HoldingError
from layers.filter.region import CovarianceError, occupancy
from layers.kb.scenario import ActSource
from layers.suggest import suggest

log = logging.getLogger(__name__)

UNKNOWN = {"speech": "unknown utterance", "activity": "unknown activity"}
TOLERANCE = 1e-6


class Rejected(ValueError):
    """A measurement or event was refused; ``reason`` is short and fixed (a counter key)."""

    def __init__(self, reason: str, detail: str) -> None:
        super().__init__(f"{reason}: {detail}")
        self.reason = reason
        self.detail = detail


@dataclass(frozen=True)
class TimeConfig:
    """Simulated-time behaviour of the filters (nanoseconds, SI rates)."""

    tick_ns: int = TICK_NS
    stale_after_ns: int = 1_000_000_000
    location_diffusion_m2_per_s: float = 0.05

    def __post_init__(self) -> None:
        if not self.tick_ns > 0:
            raise ValueError(f"time: tick_ns = {self.tick_ns}, expected > 0")
        if not self.stale_after_ns > 0:
            raise ValueError(f"time: stale_after_ns = {self.stale_after_ns}, expected > 0")
        d = self.location_diffusion_m2_per_s
        if not (math.isfinite(d) and d >= 0.0):
            raise ValueError(f"time: location_diffusion_m2_per_s = {d}, expected a finite number >= 0")


@dataclass(frozen=True)
class FeatureReport:
    """The feature state at ``stamp_ns`` (eq. 1) and the features whose sensor is stale."""

    stamp_ns: int
    state: FeatureState
    stale: tuple[str, ...]


def _steps(dt_ns: int, step_ns: int) -> int:
    return int(round(dt_ns / step_ns)) if dt_ns > 0 else 0


def check_distribution(labels: Sequence[str], probs: Sequence[float]) -> np.ndarray:
    """``probs`` over ``labels`` as an array, or :class:`Rejected` saying what is wrong."""
    p = np.asarray(probs, dtype=float)
    if p.shape != (len(labels),) or p.size == 0:
        raise Rejected("not a distribution", f"{p.size} probabilities for {len(labels)} labels")
    if not np.isfinite(p).all():
        raise Rejected("not finite", f"probabilities {p.tolist()}")
    if (p < 0.0).any() or abs(p.sum() - 1.0) > TOLERANCE:
        raise Rejected("not a distribution", f"probabilities {p.tolist()} (>= 0, sum {p.sum():.6g}, expected 1)")
    if len(set(labels)) != len(labels):
        raise Rejected("not a distribution", f"labels {list(labels)} repeat a name")
    return p


@dataclass
class _Dialogue:
    """What an HMM group is doing: the act of its next transition, the last question asked."""

    pending: int = 0                 # robot act of the next transition (0: idle)
    measured: bool = False           # a measurement made this tick's transition
    asked: int = 0                   # the last robot act with an answer table (0: none pending)
    asked_ns: int = 0
    answered: frozenset[str] = frozenset()   # channels that heard (or missed) the answer


class FeatureTracker:
    """The feature filters of a scenario over simulated time (see the module docstring)."""

    def __init__(self, ff: FeatureFilters, config: TimeConfig = TimeConfig()) -> None:
        self.ff = ff
        self.config = config
        self.factors: list[np.ndarray] = [np.array(p, dtype=float) for p in ff.initial]
        self._loc = ff.factor(ff.location.feature)
        self._hold = ff.factor(ff.holding.feature)
        self._group = {g.name: ff.factor(g.name) for g in ff.groups}
        self._of_stream = {s: g for g in ff.groups for s in g.channels}
        self._state = {g.name: _Dialogue() for g in ff.groups}
        self._gaussian: tuple[np.ndarray, np.ndarray, int] | None = None
        self._gaussian_probs: np.ndarray | None = None  # occupancy of the last Gaussian, uninflated
        self._last_ns: dict[str, int | None] = {s: None for s in ff.feature_of_stream}
        self._tick_ns: int | None = None
        self._hold_T = np.asarray(ff.holding.model.T)  # per tick, (held, empty) order

    # -- the feature state (eq. 1) ---------------------------------------------------------------
    @property
    def probs(self) -> list[np.ndarray]:
        """One distribution per kb feature (``ff.features`` order): each factor's marginals."""
        out: list[np.ndarray | None] = [None] * len(self.ff.features)
        out[self.ff.index(self.ff.location.feature)] = self.factors[self._loc]
        out[self.ff.index(self.ff.holding.feature)] = self.factors[self._hold]
        for g in self.ff.groups:
            f = self.factors[self._group[g.name]]
            for i, feature in enumerate(g.features):
                out[self.ff.index(feature)] = g.marginal(f, i)
        return out  # type: ignore[return-value]

    def feature_state(self) -> FeatureState:
        return FeatureState(self.ff.features, self.ff.categories, tuple(np.array(p) for p in self.probs))

    # -- helpers ------------------------------------------------------------------------------
    def _holding_model_f(self) -> np.ndarray:
        """The holding distribution in the model's (held, empty) order."""
        return self.factors[self._hold][self.ff.holding.order]

    def _set_holding(self, factors: list[np.ndarray], f_model: np.ndarray) -> None:
        out = np.empty(2)
        out[self.ff.holding.order] = f_model
        factors[self._hold] = out

    def _commit(self, factors: list[np.ndarray], stream: str | None, stamp_ns: int) -> None:
        """Accept ``factors`` unless they make every state impossible (eq. 2 sums to 0). Which
        states are possible depends only on the supports: a distribution that keeps every
        category the old one allowed needs no check."""
        changed = [i for i, (new, old) in enumerate(zip(factors, self.factors)) if new is not old]
        if not all(np.all(factors[i][self.factors[i] > 0.0] > 0.0) for i in changed):
            try:
                fuse(self.ff.fusion, factors)
            except InconsistentFeatures as e:
                raise Rejected("every state impossible", str(e)) from None
        self.factors = factors
        if stream is not None:
            self._seen(stream, stamp_ns)

    def _seen(self, stream: str, stamp_ns: int) -> None:
        """The sensor of ``stream`` reported at ``stamp_ns`` (for staleness)."""
        last = self._last_ns[stream]
        self._last_ns[stream] = stamp_ns if last is None else max(last, stamp_ns)

    def _location_probs(self, mean: np.ndarray, cov: np.ndarray) -> np.ndarray:
        loc = self.ff.location
        p = np.zeros(len(self.ff.categories[self.ff.index(loc.feature)]))
        np.add.at(p, loc.category_index, occupancy(loc.regions, mean, cov))
        return p

    # -- measurements -------------------------------------------------------------------------
    def on_localization(self, stamp_ns: int, mean: Sequence[float], cov: Sequence[Sequence[float]]) -> np.ndarray:
        """A pose Gaussian ``(x, y, yaw)``, 3x3 covariance; returns the location distribution."""
        mu, sigma = np.asarray(mean, dtype=float), np.asarray(cov, dtype=float)
        if not (np.isfinite(mu).all() and np.isfinite(sigma).all()):
            raise Rejected("not finite", f"mean {mu.tolist()} or covariance is not finite")
        if sigma.shape == (3, 3) and np.linalg.eigvalsh(0.5 * (sigma + sigma.T)).min() < -1e-9 * max(1.0, np.abs(sigma).max()):
            raise Rejected("covariance not positive semi-definite", f"covariance {sigma.tolist()}")
        try:
            p = self._location_probs(mu, sigma)
        except CovarianceError as e:
            raise Rejected("bad covariance", str(e)) from None
        except ImpossibleMeasurement as e:
            raise Rejected("outside every region", str(e)) from None
        factors = list(self.factors)
        factors[self._loc] = p
        self._commit(factors, LOCALIZATION, stamp_ns)
        self._gaussian = (mu, sigma, stamp_ns)
        self._gaussian_probs = p
        return p

    def on_labels(self, stream: str, stamp_ns: int, labels: Sequence[str], probs: Sequence[float],
                  heard: bool = True) -> np.ndarray:
        """A recogniser's distribution (eq. 5's P(m)); returns it over the HMM's labels M.

        Labels the list leaves out (an n-best cut) have probability 0. ``heard=False`` is a report
        of a period in which the recogniser detected nothing: it counts as the sensor being alive
        and, after an unanswered question whose window has passed, as its no-answer (module
        docstring); otherwise the HMM keeps predicting.
        """
        g = self._of_stream[stream]
        ch = g.channels[stream]
        p = check_distribution(labels, probs)
        unknown = [x for x in labels if x not in ch.label_index]
        if unknown:
            raise Rejected(UNKNOWN.get(stream, "unknown label"),
                           f"'{unknown[0]}' is not one of the kb's {stream} labels {list(ch.labels)}"
                           f"{suggest(unknown[0], ch.labels)}")
        p_m = np.zeros(len(ch.labels))
        p_m[[ch.label_index[x] for x in labels]] = p
        st = self._state[g.name]
        question = st.asked if st.asked and stream not in st.answered and st.asked in ch.answers else 0
        in_window = question and stamp_ns - st.asked_ns <= g.answer_ns
        if not heard:
            if question and not in_window and ch.silence is not None:   # the answer never came
                self._measure(g, stream, stamp_ns, ch.answers[question][ch.silence])
                st.answered = st.answered | {stream}
            else:
                self._seen(stream, stamp_ns)
            return p_m
        O = ch.answers[question] if in_window else ch.O
        self._measure(g, stream, stamp_ns, joint.likelihood(O, p_m))
        if in_window:
            st.answered = st.answered | {stream}
        return p_m

    def _measure(self, g: joint.JointHmm, stream: str, stamp_ns: int, like: np.ndarray) -> None:
        """Eq. 5 on group ``g`` with a likelihood over its joint states (the transition first,
        unless a measurement of this tick made it already)."""
        st = self._state[g.name]
        i = self._group[g.name]
        f = self.factors[i] if st.measured else joint.predict(g, self.factors[i], st.pending)
        try:
            f_new = joint.measure(g, f, like)
        except ImpossibleMeasurement as e:
            raise Rejected("impossible measurement", str(e)) from None
        factors = list(self.factors)
        factors[i] = f_new
        self._commit(factors, stream, stamp_ns)
        if not st.measured:
            st.measured = True
            st.pending = 0

    def on_force_torque(self, stamp_ns: int, wrench: Sequence[float]) -> None:
        """A wrist wrench ``(fx, fy, fz, tx, ty, tz)`` (N, N m): Bayes' rule on holding."""
        w = np.asarray(wrench, dtype=float)
        if not np.isfinite(w).all():
            raise Rejected("not finite", f"wrench {w.tolist()}")
        try:
            f = holding_math.update_wrench(self.ff.holding.model, self._holding_model_f(), w)
        except HoldingError as e:
            raise Rejected("bad wrench", str(e)) from None
        except ImpossibleMeasurement as e:
            raise Rejected("impossible measurement", str(e)) from None
        factors = list(self.factors)
        self._set_holding(factors, f)
        self._commit(factors, FORCE_TORQUE, stamp_ns)

    # -- the robot's acts ---------------------------------------------------------------------------
    def acts_from(self) -> tuple[ActSource, ...]:
        """The skills whose succeeded goals are robot acts (for the node), one per skill."""
        out: dict[str, ActSource] = {}
        for a in (a for g in self.ff.groups for a in g.act_skills):
            if out.setdefault(a.skill, a) != a:
                raise ValueError(f"two HMM groups read acts off skill '{a.skill}' differently: {out[a.skill]}, {a}")
        return tuple(out[k] for k in sorted(out))

    def on_act(self, stamp_ns: int, act: str) -> None:
        """The robot said ``act`` at ``stamp_ns``: the next transition of every group whose acts
        come from the robot's utterances, and the question their answers answer."""
        for g in self.ff.groups:
            if g.act_skills:
                self._acted(g, g.act(act), stamp_ns)

    def _acted(self, g: joint.JointHmm, u: int, stamp_ns: int) -> None:
        st = self._state[g.name]
        st.pending = u
        if any(u in ch.answers for ch in g.channels.values()):
            st.asked, st.asked_ns, st.answered = u, stamp_ns, frozenset()

    def on_executed(self, action: str, outcome: str, stamp_ns: int = 0) -> None:
        """An executed action: a grasp or a place updates holding (an aborted action changes
        nothing); for a group whose acts are not read off a skill, its act drives the next transition."""
        if action not in self.ff.actions:
            raise Rejected("unknown action", f"'{action}' is not an action of the kb{suggest(action, self.ff.actions)}")
        if outcome not in OUTCOMES:
            raise Rejected("unknown outcome", f"'{outcome}', expected one of {OUTCOMES}")
        if outcome == "aborted":
            return
        skill = self.ff.holding.skill_of.get(action)
        if skill is not None:
            f = holding_math.update_skill(self.ff.holding.model, self._holding_model_f(), skill, outcome == "succeeded")
            factors = list(self.factors)
            self._set_holding(factors, f)
            try:
                fuse(self.ff.fusion, factors)
            except InconsistentFeatures as e:
                raise Rejected("every state impossible", str(e)) from None
            self.factors = factors
        for g in self.ff.groups:
            if not g.act_skills:
                self._acted(g, g.act_of.get(action, 0), stamp_ns)

    # -- time ---------------------------------------------------------------------------------
    def tick(self, now_ns: int) -> FeatureReport:
        """Advance to ``now_ns``: predict every filter without a measurement, report staleness."""
        if self._tick_ns is not None and now_ns < self._tick_ns:
            raise Rejected("clock went backwards", f"{now_ns} < {self._tick_ns}")
        dt = 0 if self._tick_ns is None else now_ns - self._tick_ns
        if self._tick_ns is None:
            for s, last in self._last_ns.items():
                if last is None:
                    self._last_ns[s] = now_ns  # staleness counts from the first tick
        factors = list(self.factors)
        for g in self.ff.groups:
            st = self._state[g.name]
            i = self._group[g.name]
            k = _steps(dt, g.step_ns) - (1 if st.measured else 0)
            if k > 0:
                factors[i] = joint.predict(g, factors[i], st.pending, k)
                st.pending = 0
            st.measured = False
        k = _steps(dt, self.config.tick_ns)
        if k > 0:
            f = self._holding_model_f() @ np.linalg.matrix_power(self._hold_T, k)
            self._set_holding(factors, f / f.sum())
        if self._gaussian is not None:
            mean, cov, stamp = self._gaussian
            grow = self.config.location_diffusion_m2_per_s * max(0, now_ns - stamp) * 1e-9
            if grow > 0.0:
                inflated = np.array(cov, dtype=float)
                inflated[[0, 1], [0, 1]] += grow
                try:
                    factors[self._loc] = self._location_probs(mean, inflated)
                except ImpossibleMeasurement:
                    pass  # keep the last location distribution
            else:
                factors[self._loc] = self._gaussian_probs  # type: ignore[assignment]  # set with _gaussian
        try:
            fuse(self.ff.fusion, factors)
            self.factors = factors
        except InconsistentFeatures as e:
            log.warning("prediction to %d ns made every state impossible; features kept: %s", now_ns, e)
        self._tick_ns = now_ns
        return FeatureReport(now_ns, self.feature_state(), self.stale(now_ns))

    def stale(self, now_ns: int) -> tuple[str, ...]:
        """Features whose sensor has been silent for more than ``stale_after_ns``."""
        of = self.ff.feature_of_stream
        out = {of[s] for s, last in self._last_ns.items()
               if last is not None and now_ns - last > self.config.stale_after_ns}
        return tuple(f for f in self.ff.features if f in out)
