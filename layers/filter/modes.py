"""The belief of each controller (seed 001, section VI.B), on simulated time.

Three modes share one interface (:class:`Mode`) and one :class:`FeatureTracker`, which runs
the feature filters of :mod:`layers.filter.features` over time:

- ``fpomdp``: the feature filters fused into the belief at every tick (eq. 2).
- ``pomdp``: the classic POMDP. The measurements' distributions are discarded; each sensor's
  most likely label is taken as a distinct observation and the belief is updated by Bayes'
  rule with the static model compiled by the kb, ``b'(s') ∝ Z[a, s', o] Σ_s T[a, s, s'] b(s)``
  (seed 000, eq. 2), once per *decision step*: when ``sequencer/executed`` reports the action
  ``a`` that ran from ``start_ns`` to ``end_ns``. The joint observation ``o`` is the kb's (one
  category per source, first source slowest, ``Scenario.observation_names``); each source's
  category is taken from the most likely labels of its measurements stamped in
  ``[start_ns, end_ns]``:

  - the localisation source: the region filter's most likely category of the last Gaussian
    at or before ``end_ns`` (where the action left the robot);
  - a source with a background category (speech: ``silence``): the label most often most
    likely during the action, ignoring the background unless nothing else was most likely
    (the static model's speech observation is the answer heard during the step);
  - any other source (activity): the label most often most likely during the action.

  Ties go to the label seen last. A source with no measurement during the action is left out
  (its factor of ``Z`` summed out). Between decision steps the belief does not change.
- ``mdp``: the most likely state of the ``pomdp`` belief, as a one-hot belief.

Every mode publishes the feature state of the filters as its features.

**Utterances are steps.** A recogniser report that heard an utterance is the measurement of
eq. 5 for the HMM step it falls in, so the kb's ``O(m | s)`` is per utterance; a report with
``heard=False`` (speech between utterances, a person keeping silent) only says that the sensor
is alive, and the HMM keeps predicting with the robot's idle act.

**Time** (:class:`TimeConfig`). Each HMM makes one transition per ``step_ns`` of clock time
(the kb's ``step_s``); a tick without a measurement predicts with the robot act of the last
executed action (once) or the idle act. The holding filter predicts once per ``tick_ns``. The
localisation filter has no motion model: it keeps the last Gaussian and inflates its (x, y)
variances by ``location_diffusion_m2_per_s`` times its age, a random walk. A feature whose
sensor has been silent for more than ``stale_after_ns`` is reported in ``stale``; it keeps
predicting, so its distribution flattens.

**Rejection.** ``on_*`` raise :class:`Rejected` (with a short ``reason``) and change nothing
when a measurement is not finite, not a distribution, names a label the kb does not know, has
likelihood zero everywhere, or would make every state impossible. The belief is always a
distribution.

Pure: numpy in, numpy out, no I/O and no clock; time comes in as arguments.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from typing import Protocol, Sequence

import numpy as np

from layers.filter import hmm as hmm_math
from layers.filter import holding as holding_math
from layers.filter.features import FORCE_TORQUE, LOCALIZATION, FeatureFilters, HmmFeature
from layers.filter.fusion import FeatureState, InconsistentFeatures, fuse
from layers.filter.hmm import ImpossibleMeasurement
from layers.filter.holding import HoldingError
from layers.filter.region import CovarianceError, occupancy
from layers.suggest import suggest
from layers.pomdp import belief as pomdp_belief
from layers.pomdp.model import ImpossibleObservation, Pomdp

log = logging.getLogger(__name__)

MODES = ("fpomdp", "pomdp", "mdp")
OUTCOMES = ("succeeded", "failed", "aborted")
UNKNOWN = {"speech": "unknown utterance", "activity": "unknown activity"}
TOLERANCE = 1e-6
#: most likely labels kept per source for the classic POMDP's observation of an action
WINDOW = 20_000


class Rejected(ValueError):
    """A measurement or event was refused; ``reason`` is short and fixed (a counter key)."""

    def __init__(self, reason: str, detail: str) -> None:
        super().__init__(f"{reason}: {detail}")
        self.reason = reason
        self.detail = detail


@dataclass(frozen=True)
class TimeConfig:
    """Simulated-time behaviour of the filters (nanoseconds, SI rates)."""

    tick_ns: int = 50_000_000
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


def _check_distribution(labels: Sequence[str], probs: Sequence[float]) -> np.ndarray:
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


class FeatureTracker:
    """The feature filters of a scenario over simulated time (see the module docstring)."""

    def __init__(self, ff: FeatureFilters, config: TimeConfig = TimeConfig()) -> None:
        self.ff = ff
        self.config = config
        self.probs: list[np.ndarray] = [np.array(p, dtype=float) for p in ff.initial]
        self._loc = ff.index(ff.location.feature)
        self._hold = ff.index(ff.holding.feature)
        self._hmm_index = {h.stream: ff.index(h.feature) for h in ff.hmms}
        self._hmms = {h.stream: h for h in ff.hmms}
        self._pending = {h.stream: h.hmm.idle_index for h in ff.hmms}  # robot act of the next transition
        self._measured = {h.stream: False for h in ff.hmms}  # a measurement made this tick's transition
        self._gaussian: tuple[np.ndarray, np.ndarray, int] | None = None
        self._gaussian_probs: np.ndarray | None = None  # occupancy of the last Gaussian, uninflated
        self._last_ns: dict[str, int | None] = {s: None for s in ff.feature_of_stream}
        self._tick_ns: int | None = None
        self._hold_T = np.asarray(ff.holding.model.T)  # per tick, (held, empty) order

    # -- helpers ------------------------------------------------------------------------------
    def _holding_model_f(self) -> np.ndarray:
        """The holding distribution in the model's (held, empty) order."""
        return self.probs[self._hold][self.ff.holding.order]

    def _set_holding(self, probs: list[np.ndarray], f_model: np.ndarray) -> None:
        out = np.empty(2)
        out[self.ff.holding.order] = f_model
        probs[self._hold] = out

    def _commit(self, probs: list[np.ndarray], stream: str, stamp_ns: int) -> None:
        """Accept ``probs`` unless they make every state impossible (eq. 2 sums to 0). Which
        states are possible depends only on the supports: a distribution that keeps every
        category the old one allowed needs no check."""
        changed = [i for i, (new, old) in enumerate(zip(probs, self.probs)) if new is not old]
        if not all(np.all(probs[i][self.probs[i] > 0.0] > 0.0) for i in changed):
            try:
                fuse(self.ff.fusion, probs)
            except InconsistentFeatures as e:
                raise Rejected("every state impossible", str(e)) from None
        self.probs = probs
        self._seen(stream, stamp_ns)

    def _seen(self, stream: str, stamp_ns: int) -> None:
        """The sensor of ``stream`` reported at ``stamp_ns`` (for staleness)."""
        last = self._last_ns[stream]
        self._last_ns[stream] = stamp_ns if last is None else max(last, stamp_ns)

    def _location_probs(self, mean: np.ndarray, cov: np.ndarray) -> np.ndarray:
        loc = self.ff.location
        p = np.zeros(len(self.ff.categories[self._loc]))
        np.add.at(p, loc.category_index, occupancy(loc.regions, mean, cov))
        return p

    # -- measurements -------------------------------------------------------------------------
    def on_localization(self, stamp_ns: int, mean: Sequence[float], cov: Sequence[Sequence[float]]) -> np.ndarray:
        """A pose Gaussian ``(x, y, yaw)``, 3x3 covariance; returns the location distribution."""
        mean = np.asarray(mean, dtype=float)
        cov = np.asarray(cov, dtype=float)
        if not (np.isfinite(mean).all() and np.isfinite(cov).all()):
            raise Rejected("not finite", f"mean {mean.tolist()} or covariance is not finite")
        if cov.shape == (3, 3) and np.linalg.eigvalsh(0.5 * (cov + cov.T)).min() < -1e-9 * max(1.0, np.abs(cov).max()):
            raise Rejected("covariance not positive semi-definite", f"covariance {cov.tolist()}")
        try:
            p = self._location_probs(mean, cov)
        except CovarianceError as e:
            raise Rejected("bad covariance", str(e)) from None
        except ImpossibleMeasurement as e:
            raise Rejected("outside every region", str(e)) from None
        probs = list(self.probs)
        probs[self._loc] = p
        self._commit(probs, LOCALIZATION, stamp_ns)
        self._gaussian = (mean, cov, stamp_ns)
        self._gaussian_probs = p
        return p

    def on_labels(self, stream: str, stamp_ns: int, labels: Sequence[str], probs: Sequence[float],
                  heard: bool = True) -> np.ndarray:
        """A recogniser's distribution (eq. 5's P(m)); returns it over the HMM's labels M.

        Labels the list leaves out (an n-best cut) have probability 0. ``heard=False`` is a report
        of a period in which the recogniser detected no utterance: it is checked, counts as the
        sensor being alive, and leaves the HMM to predict (eq. 5 steps per utterance; the silent
        gaps are the robot's idle utterances), instead of twenty silent "measurements" a second.
        """
        h: HmmFeature = self._hmms[stream]
        p = _check_distribution(labels, probs)
        unknown = [x for x in labels if x not in h.label_index]
        if unknown:
            raise Rejected(UNKNOWN.get(stream, "unknown label"),
                           f"'{unknown[0]}' is not one of the kb's {stream} labels {list(h.hmm.human_acts)}"
                           f"{suggest(unknown[0], h.hmm.human_acts)}")
        p_m = np.zeros(len(h.hmm.human_acts))
        p_m[[h.label_index[x] for x in labels]] = p
        if not heard:
            self._seen(stream, stamp_ns)
            return p_m
        i = self._hmm_index[stream]
        f = self.probs[i]
        try:
            if self._measured[stream]:  # a second measurement within one transition step
                un = hmm_math.likelihood(h.hmm, p_m) * f
                if not un.sum() > 0.0:
                    raise ImpossibleMeasurement(h.feature, "measurement has likelihood 0 for every state")
                f_new = un / un.sum()
            else:
                f_new = hmm_math.update(h.hmm, f, self._pending[stream], p_m)
        except ImpossibleMeasurement as e:
            raise Rejected("impossible measurement", str(e)) from None
        probs_new = list(self.probs)
        probs_new[i] = f_new
        self._commit(probs_new, stream, stamp_ns)
        if not self._measured[stream]:
            self._measured[stream] = True
            self._pending[stream] = h.hmm.idle_index
        return p_m

    def on_speech(self, stamp_ns: int, utterances: Sequence[str], probs: Sequence[float],
                  heard: bool = True) -> np.ndarray:
        """The speech recogniser's n-best list (see :meth:`on_labels`)."""
        return self.on_labels("speech", stamp_ns, utterances, probs, heard)

    def on_activity(self, stamp_ns: int, activities: Sequence[str], probs: Sequence[float],
                    seen: bool = True) -> np.ndarray:
        """The activity recogniser's distribution (see :meth:`on_labels`; ``seen=False``: the
        camera did not look at the person in this period)."""
        return self.on_labels("activity", stamp_ns, activities, probs, seen)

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
        probs = list(self.probs)
        self._set_holding(probs, f)
        self._commit(probs, FORCE_TORQUE, stamp_ns)

    def on_executed(self, action: str, outcome: str) -> None:
        """An executed action: its robot acts drive the HMMs' next transition, a grasp or a
        place updates holding (an aborted action changes nothing)."""
        if action not in self.ff.actions:
            raise Rejected("unknown action", f"'{action}' is not an action of the kb{suggest(action, self.ff.actions)}")
        if outcome not in OUTCOMES:
            raise Rejected("unknown outcome", f"'{outcome}', expected one of {OUTCOMES}")
        if outcome == "aborted":
            return
        skill = self.ff.holding.skill_of.get(action)
        if skill is not None:
            f = holding_math.update_skill(self.ff.holding.model, self._holding_model_f(), skill, outcome == "succeeded")
            probs = list(self.probs)
            self._set_holding(probs, f)
            try:
                fuse(self.ff.fusion, probs)
            except InconsistentFeatures as e:
                raise Rejected("every state impossible", str(e)) from None
            self.probs = probs
        for stream, h in self._hmms.items():
            self._pending[stream] = h.act_of[action]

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
        probs = list(self.probs)
        for stream, h in self._hmms.items():
            i = self._hmm_index[stream]
            k = _steps(dt, h.step_ns) - (1 if self._measured[stream] else 0)
            if k > 0:
                f = hmm_math.predict(h.hmm, probs[i], self._pending[stream])
                if k > 1:
                    f = f @ np.linalg.matrix_power(h.hmm.T[h.hmm.idle_index], k - 1)
                probs[i] = f / f.sum()
                self._pending[stream] = h.hmm.idle_index
            self._measured[stream] = False
        k = _steps(dt, self.config.tick_ns)
        if k > 0:
            f = self._holding_model_f() @ np.linalg.matrix_power(self._hold_T, k)
            self._set_holding(probs, f / f.sum())
        if self._gaussian is not None:
            mean, cov, stamp = self._gaussian
            grow = self.config.location_diffusion_m2_per_s * max(0, now_ns - stamp) * 1e-9
            if grow > 0.0:
                inflated = np.array(cov, dtype=float)
                inflated[[0, 1], [0, 1]] += grow
                try:
                    probs[self._loc] = self._location_probs(mean, inflated)
                except ImpossibleMeasurement:
                    pass  # keep the last location distribution
            else:
                probs[self._loc] = self._gaussian_probs
        try:
            fuse(self.ff.fusion, probs)
            self.probs = probs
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

    def feature_state(self) -> FeatureState:
        return FeatureState(self.ff.features, self.ff.categories, tuple(np.array(p) for p in self.probs))


class Mode(Protocol):
    """What the filter node drives: measurements and executed actions in, (features, belief) out."""

    name: str
    tracker: FeatureTracker

    def on_localization(self, stamp_ns: int, mean: Sequence[float], cov: Sequence[Sequence[float]]) -> None: ...

    def on_speech(self, stamp_ns: int, utterances: Sequence[str], probs: Sequence[float],
                  heard: bool = True) -> None: ...

    def on_activity(self, stamp_ns: int, activities: Sequence[str], probs: Sequence[float],
                    seen: bool = True) -> None: ...

    def on_force_torque(self, stamp_ns: int, wrench: Sequence[float]) -> None: ...

    def on_executed(self, action: str, outcome: str, start_ns: int = 0, end_ns: int = 0) -> None: ...

    def tick(self, now_ns: int) -> tuple[FeatureReport, np.ndarray]: ...


class FpomdpMode:
    """filterPOMDP: the belief is the fusion (eq. 2) of the feature filters at every tick."""

    name = "fpomdp"

    def __init__(self, ff: FeatureFilters, config: TimeConfig = TimeConfig()) -> None:
        self.tracker = FeatureTracker(ff, config)
        self.belief = fuse(ff.fusion, self.tracker.probs)

    def on_localization(self, stamp_ns: int, mean: Sequence[float], cov: Sequence[Sequence[float]]) -> None:
        self.tracker.on_localization(stamp_ns, mean, cov)

    def on_speech(self, stamp_ns: int, utterances: Sequence[str], probs: Sequence[float],
                  heard: bool = True) -> None:
        self.tracker.on_labels("speech", stamp_ns, utterances, probs, heard)

    def on_activity(self, stamp_ns: int, activities: Sequence[str], probs: Sequence[float],
                    seen: bool = True) -> None:
        self.tracker.on_labels("activity", stamp_ns, activities, probs, seen)

    def on_force_torque(self, stamp_ns: int, wrench: Sequence[float]) -> None:
        self.tracker.on_force_torque(stamp_ns, wrench)

    def on_executed(self, action: str, outcome: str, start_ns: int = 0, end_ns: int = 0) -> None:
        self.tracker.on_executed(action, outcome)

    def tick(self, now_ns: int) -> tuple[FeatureReport, np.ndarray]:
        report = self.tracker.tick(now_ns)
        try:
            self.belief = fuse(self.tracker.ff.fusion, report.state.probs)
        except InconsistentFeatures as e:  # only by underflow: the tracker keeps the supports consistent
            log.warning("fusion at %d ns: %s; the last belief is kept", now_ns, e)
        return report, self.belief


@dataclass
class _Window:
    """The most likely label of each measurement of one source: stamps and label indices."""

    stamps: list[int] = field(default_factory=list)
    labels: list[int] = field(default_factory=list)

    def add(self, stamp_ns: int, label: int) -> None:
        self.stamps.append(stamp_ns)
        self.labels.append(label)
        if len(self.stamps) > WINDOW:
            del self.stamps[: WINDOW // 2], self.labels[: WINDOW // 2]

    def drop_before(self, stamp_ns: int) -> None:
        keep = next((i for i, s in enumerate(self.stamps) if s >= stamp_ns), len(self.stamps))
        if keep:
            del self.stamps[:keep], self.labels[:keep]


def observe(labels: np.ndarray, n: int, background: int | None) -> int:
    """The label most often most likely (ties: the one seen last), ignoring ``background``
    unless nothing else occurs. ``labels`` is in time order and not empty."""
    counts = np.bincount(labels, minlength=n)
    if background is not None and counts.sum() > counts[background]:
        counts[background] = 0
    best = np.flatnonzero(counts == counts.max())
    last = np.array([np.flatnonzero(labels == b).max() for b in best])
    return int(best[int(np.argmax(last))])


class PomdpMode:
    """The classic POMDP: a Bayes step with the kb model per executed action (module docstring)."""

    name = "pomdp"

    def __init__(self, ff: FeatureFilters, model: Pomdp, config: TimeConfig = TimeConfig()) -> None:
        self.tracker = FeatureTracker(ff, config)
        self.model = model
        self.sources = ff.sources
        self.sizes = tuple(len(s.categories) for s in ff.sources)
        if model.states != ff.fusion.states or model.actions != ff.actions:
            raise ValueError(f"pomdp mode: model states/actions differ from the scenario's "
                             f"({len(model.states)} states, {len(model.actions)} actions)")
        if int(np.prod(self.sizes)) != model.n_observations:
            raise ValueError(f"pomdp mode: {model.n_observations} observations, expected the product "
                             f"{' x '.join(map(str, self.sizes))} of the sources {[s.name for s in ff.sources]}")
        self.windows = {s.name: _Window() for s in ff.sources}
        self._of_stream = {s.stream: s for s in ff.sources}
        self.b = np.array(model.initial, dtype=float)
        self.last_observation: tuple[str | None, ...] = ()

    def _record(self, stream: str, stamp_ns: int, p: np.ndarray) -> None:
        src = self._of_stream.get(stream)
        if src is not None:
            self.windows[src.name].add(stamp_ns, int(np.argmax(p)))

    def on_localization(self, stamp_ns: int, mean: Sequence[float], cov: Sequence[Sequence[float]]) -> None:
        self._record(LOCALIZATION, stamp_ns, self.tracker.on_localization(stamp_ns, mean, cov))

    def on_speech(self, stamp_ns: int, utterances: Sequence[str], probs: Sequence[float],
                  heard: bool = True) -> None:
        self._record("speech", stamp_ns, self.tracker.on_labels("speech", stamp_ns, utterances, probs, heard))

    def on_activity(self, stamp_ns: int, activities: Sequence[str], probs: Sequence[float],
                    seen: bool = True) -> None:
        p = self.tracker.on_labels("activity", stamp_ns, activities, probs, seen)
        if seen:  # a camera that did not look observed nothing (speech's "heard nothing" is silence)
            self._record("activity", stamp_ns, p)

    def on_force_torque(self, stamp_ns: int, wrench: Sequence[float]) -> None:
        self.tracker.on_force_torque(stamp_ns, wrench)  # the classic model has no holding observation

    def observation(self, start_ns: int, end_ns: int) -> tuple[int | None, ...]:
        """Each source's category index for the action in ``[start_ns, end_ns]`` (None: no data)."""
        out: list[int | None] = []
        for src in self.sources:
            w = self.windows[src.name]
            stamps = np.array(w.stamps, dtype=np.int64)
            labels = np.array(w.labels, dtype=np.intp)
            if src.stream == LOCALIZATION:
                upto = labels[stamps <= end_ns]
                out.append(int(upto[-1]) if upto.size else None)
                continue
            inside = labels[(stamps >= start_ns) & (stamps <= end_ns)]
            bg = src.categories.index(src.background) if src.background is not None else None
            out.append(observe(inside, len(src.categories), bg) if inside.size else None)
        return tuple(out)

    def on_executed(self, action: str, outcome: str, start_ns: int = 0, end_ns: int = 0) -> None:
        """The decision step: b' ∝ Z[a, s', o] Σ_s T[a, s, s'] b(s) with the executed action."""
        self.tracker.on_executed(action, outcome)
        a = self.model.actions.index(action)
        obs = self.observation(start_ns, end_ns)
        self.last_observation = tuple(None if o is None else s.categories[o] for s, o in zip(self.sources, obs))
        try:
            if all(o is not None for o in obs):
                self.b = pomdp_belief.update(self.model, self.b, a, int(np.ravel_multi_index(obs, self.sizes)))
            else:
                self.b = self._update_partial(a, obs)
        except ImpossibleObservation as e:
            self.b = pomdp_belief.predict(self.model, self.b, a)
            self.b = self.b / self.b.sum()
            raise Rejected("impossible observation", f"{e}; the belief was only predicted") from None
        finally:
            for w in self.windows.values():
                w.drop_before(end_ns)

    def _update_partial(self, a: int, obs: tuple[int | None, ...]) -> np.ndarray:
        """Bayes' rule with the sources without data summed out of Z[a, s', :]."""
        Z = self.model.obs_dense(a).reshape((self.model.n_states, *self.sizes))
        idx = tuple(slice(None) if o is None else o for o in obs)
        z = Z[(slice(None), *idx)].reshape(self.model.n_states, -1).sum(axis=1)
        un = pomdp_belief.predict(self.model, self.b, a) * z
        if not un.sum() > 0.0:
            raise ImpossibleObservation(self.model.actions[a], str(self.last_observation))
        return un / un.sum()

    def tick(self, now_ns: int) -> tuple[FeatureReport, np.ndarray]:
        return self.tracker.tick(now_ns), self.b


class MdpMode(PomdpMode):
    """The MDP controller's belief: the most likely state of the classic POMDP belief, one-hot."""

    name = "mdp"

    def tick(self, now_ns: int) -> tuple[FeatureReport, np.ndarray]:
        report, b = super().tick(now_ns)
        one_hot = np.zeros_like(b)
        one_hot[int(np.argmax(b))] = 1.0
        return report, one_hot


def make(mode: str, ff: FeatureFilters, model: Pomdp | None = None, config: TimeConfig = TimeConfig()) -> Mode:
    """The mode named ``mode`` (``fpomdp``, ``pomdp``, ``mdp``); the last two need the kb model."""
    if mode == "fpomdp":
        return FpomdpMode(ff, config)
    if mode in ("pomdp", "mdp"):
        if model is None:
            raise ValueError(f"mode '{mode}' needs the kb's compiled POMDP model")
        return PomdpMode(ff, model, config) if mode == "pomdp" else MdpMode(ff, model, config)
    raise ValueError(f"unknown mode '{mode}'{suggest(mode, MODES)}; expected one of {MODES}")
