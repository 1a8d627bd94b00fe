"""Feature state (eq. 1) and its fusion into a belief over the POMDP's states (eq. 2).

Seed 001, section IV.B. After every measurement the feature filters hold a *feature state*:
one discrete distribution ``p(c_{i,j})`` over the categories ``c_{i,1..n_i}`` of each feature
``i``. Each POMDP state ``s_k`` is defined by at least one category of every feature, and

    b(s_k) = α Π_i Σ_{j: c_{i,j} ∈ s_k} p(c_{i,j})                            (eq. 2)

When the states partition the product of the categories (each combination belongs to
exactly one state) the unnormalised ``b`` already sums to one; ``α`` normalises otherwise.

:class:`Fusion` precomputes, at construction, one 0/1 matrix ``(K, Σ_i n_i)`` for all
features side by side, so that one fusion is a product with the concatenated feature state,
a segment sum per feature and a product over features.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import Mapping, Sequence

import numpy as np

from layers.suggest import suggest

log = logging.getLogger(__name__)

TOLERANCE = 1e-6


class FusionError(ValueError):
    """A state model or a feature state is malformed; the message names feature and state."""


class InconsistentFeatures(ValueError):
    """The feature state gives probability zero to every state; no belief can be formed."""

    def __init__(self, ruled_out: dict[str, int], n_states: int) -> None:
        worst = ", ".join(f"'{f}' rules out {n} of {n_states}" for f, n in ruled_out.items() if n)
        super().__init__(f"feature state is inconsistent with every state ({worst} states); "
                         "the belief is not updated")
        self.ruled_out = ruled_out


def _distribution(label: str, p: object, n: int) -> np.ndarray:
    arr = np.asarray(p, dtype=float)
    if arr.shape != (n,):
        raise FusionError(f"{label}: {arr.shape} probabilities, expected ({n},)")
    if not np.isfinite(arr).all() or (arr < 0.0).any() or abs(arr.sum() - 1.0) > TOLERANCE:
        raise FusionError(f"{label}: not a distribution (finite, >= 0, sum {arr.sum():.6g}, expected 1)")
    return arr


@dataclass(frozen=True, eq=False)
class FeatureState:
    """Eq. 1: ``probs[i][j] = p(c_{i,j})``, one distribution per feature, validated."""

    features: tuple[str, ...]
    categories: tuple[tuple[str, ...], ...]
    probs: tuple[np.ndarray, ...]

    def __post_init__(self) -> None:
        features = tuple(self.features)
        categories = tuple(tuple(c) for c in self.categories)
        if not (len(features) == len(categories) == len(self.probs)):
            raise FusionError(f"feature state: {len(features)} features, {len(categories)} category lists "
                              f"and {len(self.probs)} distributions, expected the same number")
        probs = tuple(_distribution(f"feature state [{f}]", p, len(c))
                      for f, c, p in zip(features, categories, self.probs))
        for p in probs:
            p.setflags(write=False)
        object.__setattr__(self, "features", features)
        object.__setattr__(self, "categories", categories)
        object.__setattr__(self, "probs", probs)

    def to_dict(self) -> dict[str, dict[str, float]]:
        """``{feature: {category: probability}}``, as the features message carries it."""
        return {f: self[f] for f in self.features}

    def __getitem__(self, feature: str) -> dict[str, float]:
        """``{category: probability}`` of one feature."""
        if feature not in self.features:
            raise KeyError(f"no feature '{feature}'{suggest(feature, self.features)}")
        i = self.features.index(feature)
        return dict(zip(self.categories[i], (float(v) for v in self.probs[i])))


@dataclass(frozen=True, eq=False)
class Fusion:
    """The state model of eq. 2: ``membership[i][k, j]`` is true when state ``k`` includes
    category ``j`` of feature ``i``. Every state includes at least one category per feature.
    """

    features: tuple[str, ...]
    categories: tuple[tuple[str, ...], ...]
    states: tuple[str, ...]
    membership: tuple[np.ndarray, ...]
    _matrix: np.ndarray = field(init=False, repr=False)
    _starts: np.ndarray = field(init=False, repr=False)
    _sizes: tuple[int, ...] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        features = tuple(str(f) for f in self.features)
        categories = tuple(tuple(str(c) for c in cs) for cs in self.categories)
        states = tuple(str(s) for s in self.states)
        if not features or not states:
            raise FusionError("state model: at least one feature and one state are needed")
        if len(categories) != len(features) or len(self.membership) != len(features):
            raise FusionError(f"state model: {len(features)} features but {len(categories)} category lists "
                              f"and {len(self.membership)} membership masks")
        for kind, names in (("feature", features), ("state", states)):
            for i, n in enumerate(names):
                if n in names[:i]:
                    raise FusionError(f"state model: {kind} '{n}' appears twice")
        masks = []
        for f, cs, mask in zip(features, categories, self.membership):
            mask = np.asarray(mask)
            if mask.shape != (len(states), len(cs)) or mask.dtype != bool:
                raise FusionError(f"state model [{f}]: membership has shape {mask.shape} and dtype {mask.dtype}, "
                                  f"expected ({len(states)}, {len(cs)}) booleans")
            none = np.flatnonzero(~mask.any(axis=1))
            if none.size:
                raise FusionError(f"state model [{states[none[0]]}]: includes no category of feature '{f}' "
                                  "(eq. 2 needs at least one per feature)")
            masks.append(mask)
        sizes = tuple(len(cs) for cs in categories)
        matrix = np.concatenate(masks, axis=1).astype(float)
        matrix.setflags(write=False)
        for key, value in (("features", features), ("categories", categories), ("states", states),
                           ("membership", tuple(masks)), ("_matrix", matrix),
                           ("_starts", np.cumsum((0,) + sizes[:-1])), ("_sizes", sizes)):
            object.__setattr__(self, key, value)

    @classmethod
    def from_names(cls, features: Mapping[str, Sequence[str]],
                   states: Mapping[str, Mapping[str, Sequence[str]]]) -> Fusion:
        """Build from ``{feature: [category, ...]}`` and ``{state: {feature: [category, ...]}}``.

        A feature a state does not mention, or the wildcard ``["*"]``, means every category.
        """
        names = tuple(features)
        masks = [np.zeros((len(states), len(features[f])), dtype=bool) for f in names]
        for k, (state, spec) in enumerate(states.items()):
            for f in spec:
                if f not in features:
                    raise FusionError(f"state model [{state}]: unknown feature '{f}'{suggest(f, names)}")
            for i, f in enumerate(names):
                cats = list(features[f])
                for c in spec.get(f, ["*"]):
                    if c == "*":
                        masks[i][k, :] = True
                    elif c in cats:
                        masks[i][k, cats.index(c)] = True
                    else:
                        raise FusionError(f"state model [{state}]: category '{c}' is not a category of "
                                          f"feature '{f}'{suggest(c, cats)}")
        return cls(names, tuple(tuple(features[f]) for f in names), tuple(states), tuple(masks))


def fuse(fu: Fusion, feature_state: FeatureState | Sequence[np.ndarray]) -> np.ndarray:
    """Eq. 2: the belief ``(K,)`` over ``fu.states`` from one distribution per feature.

    ``feature_state`` is a :class:`FeatureState` with the same features and categories, or the
    distributions themselves in ``fu.features`` order (trusted, only their lengths are checked).
    Raises :class:`InconsistentFeatures` when every state gets probability zero.
    """
    if isinstance(feature_state, FeatureState):
        if feature_state.features != fu.features or feature_state.categories != fu.categories:
            raise FusionError(f"feature state has features {list(feature_state.features)} (or categories) "
                              f"that differ from the state model's {list(fu.features)}")
        probs: Sequence[np.ndarray] = feature_state.probs
    else:
        probs = feature_state
    if len(probs) != len(fu.features):
        raise FusionError(f"{len(probs)} distributions, expected one per feature {list(fu.features)}")
    for f, n, p in zip(fu.features, fu._sizes, probs):
        if len(p) != n:
            raise FusionError(f"feature '{f}': {len(p)} probabilities, expected {n}")
    sums = np.add.reduceat(fu._matrix * np.concatenate(probs), fu._starts, axis=1)  # (K, features)
    b = sums.prod(axis=1)
    total = b.sum()
    if not total > 0.0:
        raise InconsistentFeatures({f: int(n) for f, n in zip(fu.features, (sums <= 0.0).sum(axis=0))},
                                   len(fu.states))
    return b / total
