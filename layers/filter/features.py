"""The feature filters of a scenario, built once from the knowledge base (seed 001, IV.B).

:func:`build` turns a loaded :class:`~layers.kb.Scenario` into a frozen :class:`FeatureFilters`:

- the region map of the location feature (eqs. 3-4) from ``[regions]``; ``outside =
  "renormalise"`` divides the in-region mass by its sum, ``outside = "elsewhere"`` gives the
  mass outside every cell to the kb's ``elsewhere`` category;
- one action-driven HMM (eq. 5) per ``[hmm.NAME]`` table, with ``T[u, s, s']`` as the kb gives
  it and ``O[m, s]`` the kb's ``O[s, m]`` transposed (the layout of :mod:`layers.filter.hmm`);
  the first utterance of the table is the idle one;
- the holding filter (:mod:`layers.filter.holding`) for the holding feature, whose categories,
  sensor-model numbers (the held mass among them) and grasp and place programs are the kb's
  ``[holding]`` table's; ``attempt_success`` is the kb's ``p_grasp`` parameter when there is one
  and ``[holding]`` does not give it;
- the fusion (eq. 2) from the kb states' category membership.

It also maps each measurement stream to what it feeds: ``localization`` to the region map,
``speech`` and ``activity`` (the recognisers, by ``streams``) to the HMM whose observation
source they are, with the index of each recogniser label among the HMM's observations ``M``;
``force_torque`` to the holding filter. When the recogniser's vocabulary is given and differs
from the kb's source categories, :class:`FeatureError` names the kb file and the labels.

Pure: a function of the Scenario (and the optional recogniser vocabularies), no I/O.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from types import MappingProxyType
from typing import Any, Mapping, Sequence

import numpy as np

from layers.filter import joint
from layers.filter.fusion import Fusion
from layers.filter.hmm import Hmm, HmmError
from layers.filter.joint import FeatureTables, JointHmm
from layers.filter.holding import HoldingError, HoldingModel
from layers.filter.region import RegionMap
from layers.kb.errors import KbError
from layers.suggest import suggest
from layers.kb.scenario import ActSource, Scenario
from layers.kb.space import excluded_grid

log = logging.getLogger(__name__)

#: measurement stream -> kb observation source it delivers (the recognisers)
STREAMS: Mapping[str, str] = MappingProxyType({"speech": "speech", "activity": "activity"})
LOCALIZATION = "localization"
FORCE_TORQUE = "force_torque"


class FeatureError(KbError):
    """The kb cannot drive the feature filters, or disagrees with a recogniser's vocabulary."""


@dataclass(frozen=True, eq=False)
class HmmFeature:
    """An HMM feature filter and how its inputs reach it.

    ``label_index[label]`` is the index in ``hmm.human_acts`` of a recogniser label;
    ``act_of[action]`` the index in ``hmm.robot_acts`` of what a POMDP action says or does
    (actions the kb does not list: the idle act); ``step_ns`` the time of one transition.
    """

    feature: str
    stream: str
    source: str
    hmm: Hmm
    label_index: Mapping[str, int]
    act_of: Mapping[str, int]
    step_ns: int


@dataclass(frozen=True, eq=False)
class LocationFeature:
    """The region map and, for each entry of ``regions.names``, its category in the feature."""

    feature: str
    regions: RegionMap
    category_index: np.ndarray


@dataclass(frozen=True, eq=False)
class HoldingFeature:
    """The holding filter: ``order[j]`` is the feature category index of the model's ``j``-th
    category (held, empty); ``skill_of[action]`` is ``grasp`` or ``place`` for the actions
    whose program attempts one."""

    feature: str
    model: HoldingModel
    order: np.ndarray
    skill_of: Mapping[str, str]


@dataclass(frozen=True, eq=False)
class SourceSpec:
    """A classic-POMDP observation source, the stream that measures it and its categories.

    ``background`` is the category taken only when nothing else was the most likely label
    during an action (speech: silence), or None.
    """

    name: str
    stream: str
    categories: tuple[str, ...]
    background: str | None


@dataclass(frozen=True, eq=False)
class FeatureFilters:
    """Everything the filter node needs from the kb, in ``features`` (kb) order.

    The belief fuses *factors* (eq. 2): the location, the holding feature, and each HMM group
    (:class:`~layers.filter.joint.JointHmm`: one HMM feature, or several filtered jointly), whose
    categories are its joint states; ``fusion`` is over ``factors`` and ``initial`` per factor.
    """

    scenario: str
    features: tuple[str, ...]
    categories: tuple[tuple[str, ...], ...]
    fusion: Fusion
    location: LocationFeature
    hmms: tuple[HmmFeature, ...]
    holding: HoldingFeature
    initial: tuple[np.ndarray, ...]
    sources: tuple[SourceSpec, ...]
    actions: tuple[str, ...]
    groups: tuple[JointHmm, ...] = ()
    factors: tuple[str, ...] = ()

    def factor(self, name: str) -> int:
        """Position of factor ``name`` (a feature, or a group's name) in ``factors``."""
        return self.factors.index(name)

    def onehot(self, cats: Mapping[str, str]) -> list[np.ndarray]:
        """The factors' distributions that put all mass on ``cats`` (one category per feature)."""
        out = []
        for name, categories in zip(self.fusion.features, self.fusion.categories):
            want = "|".join(cats[f] for f in name.split("+"))
            out.append(np.array([1.0 if c == want else 0.0 for c in categories]))
        return out

    def group_for(self, stream: str) -> JointHmm:
        """The HMM group a recogniser stream measures."""
        for g in self.groups:
            if stream in g.channels:
                return g
        raise KeyError(f"no HMM group is measured by stream '{stream}'")

    def index(self, feature: str) -> int:
        """Position of ``feature`` in ``features``, with a suggestion."""
        if feature not in self.features:
            raise KeyError(f"no feature '{feature}'{suggest(feature, self.features)}")
        return self.features.index(feature)

    def hmm_for(self, stream: str) -> HmmFeature:
        """The HMM feature fed by measurement stream ``stream``."""
        for h in self.hmms:
            if h.stream == stream:
                return h
        raise KeyError(f"no HMM is fed by stream '{stream}'{suggest(stream, [h.stream for h in self.hmms])}")

    @property
    def feature_of_stream(self) -> Mapping[str, str]:
        """``{stream: feature}`` for every measurement stream."""
        out = {LOCALIZATION: self.location.feature, FORCE_TORQUE: self.holding.feature}
        out.update({h.stream: h.feature for h in self.hmms})
        return MappingProxyType(out)


def initial_marginal(sc: Scenario, feature: str) -> np.ndarray:
    """The kb initial belief as a distribution over ``feature``'s categories.

    A state that merges several categories of the feature spreads its mass equally over them:
    p(c) = Σ_k b0(k) [c ∈ s_k] / |{c' ∈ s_k}|.
    """
    M = sc.membership(feature)
    p = sc.initial_belief() @ (M / M.sum(axis=1, keepdims=True))
    return p / p.sum()


def _location(sc: Scenario) -> LocationFeature:
    r = sc.regions
    if r is None:
        raise FeatureError(sc.root, None, "no [regions] table: the location feature's region map is missing")
    cats = sc.feature(r.feature).categories
    with_cells = tuple(c for c in cats if any(cell.category == c for cell in r.cells))
    cells = {c: [(x.x_min_m, x.x_max_m, x.y_min_m, x.y_max_m) for x in r.cells if x.category == c] for c in with_cells}
    outside = r.outside == "elsewhere"
    regions = RegionMap.from_regions(cells, elsewhere=outside)
    index = [cats.index(c) for c in with_cells] + ([cats.index(r.elsewhere)] if outside else [])
    if sorted(index) != list(range(len(cats))):
        missing = [c for i, c in enumerate(cats) if i not in index]
        raise r.where.error(f"categories {missing} of feature '{r.feature}' are neither a region nor 'elsewhere'")
    return LocationFeature(r.feature, regions, np.array(index, dtype=np.intp))


def _hmm(sc: Scenario, name: str, streams: Mapping[str, str], vocabulary: Mapping[str, Sequence[str]]) -> HmmFeature:
    k = sc.hmms[name]
    stream = next((s for s, src in streams.items() if src == k.source), None)
    if stream is None:
        raise k.where.error(f"source '{k.source}' is delivered by no measurement stream "
                            f"(streams: {dict(streams)})", "source")
    if stream in vocabulary:
        labels = tuple(vocabulary[stream])
        missing = [m for m in k.observations if m not in labels]
        extra = [m for m in labels if m not in k.observations]
        if missing or extra:
            src = sc.source(k.source)
            raise FeatureError(src.where.path, src.where.key,
                               f"the {stream} recogniser's labels {list(labels)} differ from the kb's categories "
                               f"{list(k.observations)}: not recognised {missing}, unknown to the kb {extra}")
    hmm = Hmm(name=name, states=k.states, robot_acts=k.utterances, human_acts=k.observations,
              T=k.T, O=np.asarray(k.O).T, initial=k.initial, idle=k.utterances[0])
    step_ns = int(round(k.step_s * 1e9))
    if step_ns <= 0:
        raise k.where.error(f"step_s = {k.step_s!r}: expected a positive duration", "step_s")
    act_of = {a: k.utterance(a) for a in sc.action_names}
    return HmmFeature(k.feature, stream, k.source, hmm, MappingProxyType({m: i for i, m in enumerate(k.observations)}),
                      MappingProxyType(act_of), step_ns)


def _holding(sc: Scenario, used: set[str]) -> HoldingFeature:
    left = [f for f in sc.feature_names if f not in used]
    spec = sc.holding
    if spec is None:
        raise FeatureError(sc.root, ("holding",), f"no [holding] table: the holding filter of feature(s) {left} "
                           "needs its feature, held and empty categories and cup_mass_kg")
    if len(left) != 1 or spec.feature != left[0]:
        raise FeatureError(spec.where.path, ("holding",),
                           f"features {left} are measured by no region map or HMM; expected exactly one "
                           "(the holding feature, measured by the force-torque sensor)"
                           f", the one [holding] names ('{spec.feature}')")
    f = sc.feature(left[0])
    categories = (spec.held, spec.empty)
    for c in categories:
        if c not in f.categories:
            raise FeatureError(sc.files.get("features", sc.root), ("features", f.name),
                               f"holding category '{c}' is not a category of feature '{f.name}'"
                               f"{suggest(c, f.categories)}")
    if len(f.categories) != 2:
        raise FeatureError(sc.files.get("features", sc.root), ("features", f.name),
                           f"the holding filter has two categories {list(categories)}, the kb {list(f.categories)}")
    kw: dict[str, Any] = {"categories": tuple(categories)}
    if "p_grasp" in sc.params:
        kw["attempt_success"] = float(sc.params["p_grasp"])
    kw.update(spec.params)
    try:
        model = HoldingModel(**kw)
    except HoldingError as e:
        raise spec.where.error(str(e)) from None   # only the kb's numbers can be out of range
    programs = {a.program for a in sc.actions}
    for program, kind in spec.attempts.items():
        if program not in programs:
            raise spec.where.error(f"'{program}' is the program of no action{suggest(program, programs)}", kind)
    skill_of = {a.name: spec.attempts[a.program] for a in sc.actions if a.program in spec.attempts}
    return HoldingFeature(f.name, model, np.array([f.index(c) for c in categories], dtype=np.intp),
                          MappingProxyType(skill_of))


def _sources(sc: Scenario, location: LocationFeature, hmms: tuple[HmmFeature, ...],
             background: Mapping[str, str]) -> tuple[SourceSpec, ...]:
    out = []
    for src in sc.sources:
        if src.feature == location.feature:
            stream = LOCALIZATION
            cats = sc.feature(location.feature).categories
            if src.categories != cats:
                raise src.where.error(f"categories {list(src.categories)} differ from the location feature's "
                                      f"{list(cats)} (the region filter's most likely category is the observation)",
                                      "categories")
        else:
            h = next((h for h in hmms if h.source == src.name), None)
            if h is None:
                raise src.where.error("no measurement stream delivers this source")
            stream = h.stream
        bg = background.get(src.name)
        if bg is not None and bg not in src.categories:
            bg = None
        out.append(SourceSpec(src.name, stream, src.categories, bg))
    return tuple(out)


def _allowed(sc: Scenario, features: tuple[str, ...]):
    """Whether a combination of ``features``' categories is in some covered combination of all."""
    out = excluded_grid(sc.features, sc.excluded)
    axes = [sc.feature_index(f) for f in features]
    other = tuple(i for i in range(out.ndim) if i not in axes)
    covered: np.ndarray = np.asarray((~out).any(axis=other)) if other else ~out
    covered = np.moveaxis(covered, np.argsort(np.argsort(axes)), range(len(axes))) if len(axes) > 1 else covered

    def allowed(cats: dict[str, str]) -> bool:
        idx = tuple(sc.feature(f).index(cats[f]) for f in features)
        return bool(covered[idx])

    return allowed


def _groups(sc: Scenario, hmms: tuple[HmmFeature, ...], background: Mapping[str, str]) -> tuple[JointHmm, ...]:
    """One joint HMM per HMM that is given no other feature, with the HMMs given it."""
    spec = {h.hmm.name: sc.hmms[h.hmm.name] for h in hmms}
    out = []
    for h in hmms:
        k = spec[h.hmm.name]
        if k.given is not None:
            continue
        members = [h] + [g for g in hmms if spec[g.hmm.name].given == h.feature]
        tables = []
        for m in members:
            km = spec[m.hmm.name]
            tables.append(FeatureTables(
                m.feature, km.states, km.utterances, np.asarray(km.T), dict(km.T_given), np.asarray(km.initial),
                m.stream, m.source, km.observations, np.asarray(km.O), dict(km.answers), background.get(m.source)))
        acts: dict[str, ActSource] = {}
        for a in (a for m in members for a in spec[m.hmm.name].acts):
            if acts.setdefault(a.skill, a) != a:
                raise k.where.error(f"the HMMs filtered jointly with '{h.feature}' read their acts off skill "
                                    f"'{a.skill}' differently ({acts[a.skill]} and {a})", "acts")
        act_of = {a: spec[h.hmm.name].utterances[k.utterance(a)] for a in sc.action_names}
        for m in members[1:]:   # an action the first HMM does not know may be an act of another
            km = spec[m.hmm.name]
            act_of.update({a: km.utterances[km.utterance(a)] for a in sc.action_names
                           if act_of[a] == k.utterances[0] and km.utterance(a) != 0})
        name = "+".join(m.feature for m in members)
        try:
            out.append(joint.build(name, tables, _allowed(sc, tuple(m.feature for m in members)), h.step_ns,
                                   int(round(k.answer_s * 1e9)), act_of, tuple(acts.values())))
        except HmmError as e:
            raise k.where.error(str(e)) from None
    return tuple(out)


def build(sc: Scenario, vocabulary: Mapping[str, Sequence[str]] | None = None,
          streams: Mapping[str, str] = STREAMS,
          background: Mapping[str, str] = MappingProxyType({"speech": "silence"})) -> FeatureFilters:
    """The feature filters of scenario ``sc`` (see the module docstring).

    ``vocabulary`` maps a recogniser stream (``speech``, ``activity``) to its labels, checked
    against the kb; ``streams`` maps each recogniser stream to the kb source it delivers;
    ``background`` names, per kb source, its "nothing happened" category (for the classic
    POMDP's observation of an action, see :mod:`layers.filter.modes`, and the no-answer label).
    """
    vocabulary = vocabulary or {}
    for stream in vocabulary:
        if stream not in streams:
            raise FeatureError(sc.root, None, f"vocabulary for unknown stream '{stream}'{suggest(stream, streams)}")
    location = _location(sc)
    hmms = tuple(_hmm(sc, name, streams, vocabulary) for name in sc.hmms)
    used = {location.feature}
    for h in hmms:
        if h.feature in used:
            raise sc.hmms[h.hmm.name].where.error(f"feature '{h.feature}' already has a filter", "feature")
        used.add(h.feature)
    for stream in streams:
        if not any(h.stream == stream for h in hmms):
            raise FeatureError(sc.files.get("hmm", sc.root), ("hmm",),
                               f"no [hmm.NAME] table has source '{streams[stream]}' (for the {stream} stream)")
    holding = _holding(sc, used)
    groups = _groups(sc, hmms, background)
    factors = (location.feature, holding.feature) + tuple(g.name for g in groups)
    masks = [sc.membership(location.feature).astype(bool), sc.membership(holding.feature).astype(bool)]
    for g in groups:
        mask = np.ones((len(sc.states), g.n), dtype=bool)
        for i, f in enumerate(g.features):
            mask &= sc.membership(f).astype(bool)[:, g.states[:, i]]
        masks.append(mask)
    fusion = Fusion(factors, (sc.feature(location.feature).categories, sc.feature(holding.feature).categories)
                    + tuple(g.names for g in groups), sc.state_names, tuple(masks))
    initial = [initial_marginal(sc, location.feature), initial_marginal(sc, holding.feature)]
    initial += [np.array(g.initial) for g in groups]
    for p in initial:
        p.setflags(write=False)
    return FeatureFilters(
        scenario=sc.name, features=sc.feature_names, categories=tuple(f.categories for f in sc.features),
        fusion=fusion, location=location, hmms=hmms, holding=holding, initial=tuple(initial),
        sources=_sources(sc, location, hmms, background), actions=sc.action_names, groups=groups, factors=factors,
    )
