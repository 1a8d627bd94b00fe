"""Typed, frozen objects of a scenario (seed 001, sections IV.B and V); each layer takes its slice.

- :class:`Feature`: a feature and its categories ``c_{i,j}`` (eq. 1).
- :class:`State`: a POMDP state as a *box*, at least one category of every feature (eq. 2);
  its categories are aligned with ``Scenario.features``.
- :class:`Action`: a POMDP action and the Flexible Program (with parameters) that executes it.
- :class:`Source`: an observation source (localisation, speech, activity) and its categories;
  the classic POMDP's observation is the tuple of one category per source.
- :class:`Regions`: rectangles in the map frame per location category (eqs. 3-4).
- :class:`Hmm`: a dialogue or activity HMM, ``T[u, s, s'] = T(s' | u, s)``, ``O[s, m] = O(m | s)`` (eq. 5).
- :class:`Holding`: the holding feature's sensor model (force-torque load, slip, skill outcomes).
- :class:`NavGraph`: the topological navigation graph used by the Goto rules (section V).
- ``hierarchy``: the H-POMDP action hierarchy (:class:`layers.pomdp.hierarchy.Hierarchy`), if any.
- :class:`Rule`: one model rule ``{M, S, S', F, Op, P}`` (section V), compiled by :mod:`layers.kb.rules`.

Every object records ``where`` (file and key) so that later errors can point back at the kb.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Any, Mapping

import numpy as np

from layers.kb.errors import Key, KbError
from layers.suggest import suggest
from layers.pomdp.hierarchy import Hierarchy


@dataclass(frozen=True)
class Where:
    """A place in the knowledge base: file and key path (the line is found when needed)."""

    path: Path
    key: Key

    def error(self, problem: str, *more: str | int) -> KbError:
        return KbError(self.path, (*self.key, *more), problem)


@dataclass(frozen=True)
class Feature:
    """A feature and its categories (seed 001, eq. 1)."""

    name: str
    categories: tuple[str, ...]

    def index(self, category: str) -> int:
        return self.categories.index(category)


@dataclass(frozen=True)
class State:
    """A state as a box: a non-empty set of categories for each feature (aligned with features)."""

    name: str
    categories: tuple[tuple[str, ...], ...]
    where: Where


@dataclass(frozen=True)
class Action:
    """A POMDP action, the Flexible Program that executes it and the program's parameters."""

    name: str
    program: str
    params: Mapping[str, object]
    where: Where


@dataclass(frozen=True)
class Source:
    """An observation source and its categories; ``feature`` is the feature it measures, if any."""

    name: str
    categories: tuple[str, ...]
    feature: str | None
    where: Where


@dataclass(frozen=True)
class Cell:
    """One rectangle ``[x_min, x_max] x [y_min, y_max]`` (map frame, metres) of a category (eq. 3)."""

    category: str
    x_min_m: float
    x_max_m: float
    y_min_m: float
    y_max_m: float


@dataclass(frozen=True)
class Holding:
    """The holding feature's filter (``[holding]``): its (held, empty) categories and the numbers
    of :class:`layers.filter.holding.HoldingModel` the kb gives (``params``, same names; SI units,
    ``slip`` and ``pickup`` per 50 ms filter tick; ``cup_mass_kg`` is required). Fields the kb
    leaves out keep the filter's defaults."""

    feature: str
    held: str
    empty: str
    params: Mapping[str, float]
    where: Where
    attempts: Mapping[str, str] = field(default_factory=lambda: MappingProxyType({}))
    """Program -> ``grasp`` or ``place``: the programs whose outcome is a grasp or place attempt's
    (``[holding]`` ``grasp = [...]``, ``place = [...]``)."""


@dataclass(frozen=True)
class Regions:
    """Region cells of the location feature (eq. 4: a category is the sum of its cells).

    ``outside`` is ``"elsewhere"`` (mass outside every cell goes to category ``elsewhere``) or
    ``"renormalise"`` (the in-region masses are divided by their sum).
    """

    feature: str
    cells: tuple[Cell, ...]
    outside: str
    elsewhere: str | None
    where: Where


@dataclass(frozen=True)
class ActSource:
    """A skill whose succeeded goals are robot acts: the act is the goal's ``param`` value, renamed
    by ``rename`` where it lists the value (hmm.toml's ``acts``)."""

    skill: str
    param: str
    rename: Mapping[str, str] = field(default_factory=lambda: MappingProxyType({}))

    def act(self, value: str) -> str:
        return self.rename.get(value, value)


@dataclass(frozen=True)
class Hmm:
    """A feature HMM (seed 001, eq. 5): f'(s') = α (Σ_m P(m) O[s', m]) (Σ_s T[u, s, s'] f(s)).

    ``states`` are the categories of ``feature``, ``observations`` (M) those of ``source``,
    ``utterances`` (U) the robot's utterances or actions; ``utterance_of`` maps each POMDP
    action to its utterance (actions not listed map to ``utterances[0]``, the idle one).
    ``step_s`` is the time one transition step stands for.

    Beyond eq. 5, as documented in hmm.toml: ``acts``, the skills (:class:`ActSource`) whose
    goals say the robot's acts (said when the goal succeeds), rather than the executed actions
    (``acts`` empty); ``answers[u]`` is O[s, m] of what is heard within ``answer_s`` seconds
    after the robot said ``u`` (the answer to a question), its ``silence`` column also the
    likelihood of hearing nothing in that time; ``given`` names a feature this one depends on
    (the two are filtered jointly), and ``T_given[c]`` is T when that feature is ``c`` next.
    """

    name: str
    feature: str
    source: str
    states: tuple[str, ...]
    utterances: tuple[str, ...]
    observations: tuple[str, ...]
    T: np.ndarray
    O: np.ndarray
    initial: np.ndarray
    utterance_of: Mapping[str, str]
    step_s: float
    where: Where
    acts: tuple[ActSource, ...] = ()
    answers: Mapping[str, np.ndarray] = field(default_factory=lambda: MappingProxyType({}))
    answer_s: float = 3.0
    given: str | None = None
    T_given: Mapping[str, np.ndarray] = field(default_factory=lambda: MappingProxyType({}))

    def utterance(self, action: str) -> int:
        """Index of the utterance a POMDP action makes."""
        return self.utterances.index(self.utterance_of.get(action, self.utterances[0]))


@dataclass(frozen=True)
class Node:
    """A node of the navigation graph, in the map frame; ``category`` is its location category."""

    name: str
    x_m: float
    y_m: float
    category: str


@dataclass(frozen=True)
class Edge:
    """An undirected edge of the navigation graph."""

    a: str
    b: str
    length_m: float


@dataclass(frozen=True)
class NavGraph:
    """Topological navigation graph over the location feature (seed 001, section V)."""

    feature: str
    nodes: tuple[Node, ...]
    edges: tuple[Edge, ...]
    where: Where

    def node(self, name: str) -> Node:
        for n in self.nodes:
            if n.name == name:
                return n
        raise KeyError(name)

    def node_of(self, category: str) -> Node | None:
        """The first node listed for a location category (its representative), or None."""
        return next((n for n in self.nodes if n.category == category), None)


@dataclass(frozen=True)
class Rule:
    """A model rule {M, S, S', F, Op, P} (seed 001, section V), already checked for names.

    ``matrix`` is T, O or R; ``actions`` the actions it applies to (the wildcard part of M,
    resolved to names); ``origin`` the states matched by the pattern S (T: origin states, O: the
    states s' observed in, R: the states); ``target`` the pattern S' resolved per member of
    ``space`` to a set of categories or ``"="`` (T: ``space`` is the feature group F in scenario
    order; O: one observation source; R: empty); ``params`` the operation's parameters with
    [params] names resolved to numbers.
    """

    index: int
    name: str
    matrix: str
    op: str
    actions: tuple[str, ...]
    origin: tuple[str, ...]
    target: Mapping[str, frozenset[str] | str]
    space: tuple[str, ...]
    params: Mapping[str, Any]  # the operation's numbers and tables, by op (layers/kb/rule.py)
    where: Where

    def label(self) -> str:
        return f"rules.{self.index}" + (f" '{self.name}'" if self.name else "")


@dataclass(frozen=True)
class Scenario:
    """A loaded, validated scenario. Layers take what they need: the filter ``features``,
    ``states``, ``regions`` and ``hmms``; the sequencer ``actions``; the compiler ``rules``."""

    name: str
    root: Path
    discount: float
    initial: Mapping[str, float]
    features: tuple[Feature, ...]
    states: tuple[State, ...]
    excluded: tuple[tuple[tuple[str, ...], ...], ...]
    actions: tuple[Action, ...]
    sources: tuple[Source, ...]
    params: Mapping[str, float]
    rules: tuple[Rule, ...]
    regions: Regions | None
    navigation: NavGraph | None
    hmms: Mapping[str, Hmm]
    holding: Holding | None = None
    hierarchy: Hierarchy | None = None
    reserved: Mapping[str, Mapping[str, object]] = field(default_factory=lambda: MappingProxyType({}))
    files: Mapping[str, Path] = field(default_factory=lambda: MappingProxyType({}))

    # names ------------------------------------------------------------------------------
    @property
    def state_names(self) -> tuple[str, ...]:
        return tuple(s.name for s in self.states)

    @property
    def action_names(self) -> tuple[str, ...]:
        return tuple(a.name for a in self.actions)

    @property
    def feature_names(self) -> tuple[str, ...]:
        return tuple(f.name for f in self.features)

    def feature(self, name: str) -> Feature:
        for f in self.features:
            if f.name == name:
                return f
        raise KeyError(f"unknown feature '{name}'{suggest(name, self.feature_names)}")

    def feature_index(self, name: str) -> int:
        return self.feature_names.index(name)

    def source(self, name: str) -> Source:
        for s in self.sources:
            if s.name == name:
                return s
        raise KeyError(f"unknown source '{name}'{suggest(name, [s.name for s in self.sources])}")

    def action(self, name: str) -> Action:
        for a in self.actions:
            if a.name == name:
                return a
        raise KeyError(f"unknown action '{name}'{suggest(name, self.action_names)}")

    # eq. 2 ------------------------------------------------------------------------------
    def membership(self, feature: str) -> np.ndarray:
        """0/1 matrix (states, categories of ``feature``): 1 where the state contains the category.

        With these, eq. 2 is ``b = Π_i membership(f_i) @ p_i`` (then normalised when the states
        cover only part of the category space, see ``excluded``).
        """
        f = self.feature(feature)
        i = self.feature_index(feature)
        M = np.zeros((len(self.states), len(f.categories)))
        for k, s in enumerate(self.states):
            for c in s.categories[i]:
                M[k, f.index(c)] = 1.0
        return M

    def initial_belief(self) -> np.ndarray:
        """The initial belief b0 over ``states`` (order of ``state_names``)."""
        return np.array([self.initial.get(s, 0.0) for s in self.state_names], dtype=float)

    def observation_names(self) -> tuple[str, ...]:
        """Names of the joint observations: one category per source, joined by '-', first source slowest."""
        names: list[str] = [""]
        for src in self.sources:
            names = [f"{n}-{c}" if n else c for n in names for c in src.categories]
        return tuple(names)
