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

The feature filters themselves, their robot acts, answers, time and rejections, are
:mod:`layers.filter.tracker`'s.

Pure: numpy in, numpy out, no I/O and no clock; time comes in as arguments.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import Protocol, Sequence

import numpy as np

from layers.filter.features import LOCALIZATION, FeatureFilters
from layers.filter.fusion import InconsistentFeatures, fuse
from layers.filter.tracker import FeatureReport, FeatureTracker, Rejected, TimeConfig
from layers.pomdp import belief as pomdp_belief
from layers.pomdp.model import ImpossibleObservation, Pomdp
from layers.suggest import suggest

log = logging.getLogger(__name__)

MODES = ("fpomdp", "pomdp", "mdp")
#: most likely labels kept per source for the classic POMDP's observation of an action
WINDOW = 20_000


class Mode(Protocol):
    """What the filter node drives: measurements and executed actions in, (features, belief) out."""

    name: str
    tracker: FeatureTracker

    def on_localization(self, stamp_ns: int, mean: Sequence[float], cov: Sequence[Sequence[float]]) -> None: ...

    def on_labels(self, stream: str, stamp_ns: int, labels: Sequence[str], probs: Sequence[float],
                  heard: bool = True) -> None: ...

    def on_force_torque(self, stamp_ns: int, wrench: Sequence[float]) -> None: ...

    def on_act(self, stamp_ns: int, act: str) -> None: ...

    def on_executed(self, action: str, outcome: str, start_ns: int = 0, end_ns: int = 0) -> None: ...

    def tick(self, now_ns: int) -> tuple[FeatureReport, np.ndarray]: ...


class FpomdpMode:
    """filterPOMDP: the belief is the fusion (eq. 2) of the feature filters at every tick."""

    name = "fpomdp"

    def __init__(self, ff: FeatureFilters, config: TimeConfig = TimeConfig()) -> None:
        self.tracker = FeatureTracker(ff, config)
        self.belief = fuse(ff.fusion, self.tracker.factors)

    def on_localization(self, stamp_ns: int, mean: Sequence[float], cov: Sequence[Sequence[float]]) -> None:
        self.tracker.on_localization(stamp_ns, mean, cov)

    def on_labels(self, stream: str, stamp_ns: int, labels: Sequence[str], probs: Sequence[float],
                  heard: bool = True) -> None:
        self.tracker.on_labels(stream, stamp_ns, labels, probs, heard)

    def on_force_torque(self, stamp_ns: int, wrench: Sequence[float]) -> None:
        self.tracker.on_force_torque(stamp_ns, wrench)

    def on_act(self, stamp_ns: int, act: str) -> None:
        self.tracker.on_act(stamp_ns, act)

    def on_executed(self, action: str, outcome: str, start_ns: int = 0, end_ns: int = 0) -> None:
        self.tracker.on_executed(action, outcome, end_ns)

    def tick(self, now_ns: int) -> tuple[FeatureReport, np.ndarray]:
        report = self.tracker.tick(now_ns)
        try:
            self.belief = fuse(self.tracker.ff.fusion, self.tracker.factors)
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

    def on_labels(self, stream: str, stamp_ns: int, labels: Sequence[str], probs: Sequence[float],
                  heard: bool = True) -> None:
        p = self.tracker.on_labels(stream, stamp_ns, labels, probs, heard)
        src = self._of_stream.get(stream)
        # a sensor that detected nothing observed its background category (speech: silence) if its
        # source has one; otherwise (a camera that did not look) it observed nothing
        if heard or (src is not None and src.background is not None):
            self._record(stream, stamp_ns, p)

    def on_force_torque(self, stamp_ns: int, wrench: Sequence[float]) -> None:
        self.tracker.on_force_torque(stamp_ns, wrench)  # the classic model has no holding observation

    def on_act(self, stamp_ns: int, act: str) -> None:
        self.tracker.on_act(stamp_ns, act)  # the features only: the classic belief steps per action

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
        self.tracker.on_executed(action, outcome, end_ns)
        a = self.model.actions.index(action)
        obs = self.observation(start_ns, end_ns)
        self.last_observation = tuple(None if o is None else s.categories[o] for s, o in zip(self.sources, obs))
        try:
            known = [o for o in obs if o is not None]
            if len(known) == len(obs):
                self.b = pomdp_belief.update(self.model, self.b, a, int(np.ravel_multi_index(known, self.sizes)))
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
