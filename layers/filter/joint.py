"""HMM feature filters over one feature, or jointly over features that are not independent.

Seed 001's dialogue and activity filters (IV.B.2, eq. 5) are separate HMMs, fused by eq. 2 as
if independent. They are not: asked where, a person points at the table they want, so a
pointing gesture (seen for the two seconds it lasts, then rightly forgotten by the activity
filter) is evidence about what they want, which eq. 2 never carries over. A :class:`JointHmm`
filters such features together (a documented departure): its states are the combinations of
their categories that the scenario's coverage allows, and, for features ``F_1`` (the one the
others are *given*) and ``F_2 .. F_k``,

    T(s' | s, u) = T_1(c'_1 | c_1, u) · Π_{i>1} T_i(c'_i | c_i, u; c'_1)        (normalised over
                                                                                 the allowed c'_i)

where ``T_i(· | ·, u; c'_1)`` is feature i's table for its given feature's next category (the
kb's ``when`` rows). A measurement of feature i's recogniser multiplies the joint filter by
``Σ_m P(m) O_i(m | c_i)`` (eq. 5); the marginals are eq. 1's feature distributions, and the
belief is eq. 2 with the joint distribution in place of the product of its marginals
(:mod:`layers.filter.features` builds that fusion). A single feature is a JointHmm of one.

Answers: an observation model may depend on what the robot said last (``answers[u]``: what is
heard within ``answer_ns`` after the robot said ``u``); its ``silence`` label, the mass of no
answer, is also the likelihood of hearing nothing in that time.

Pure: numpy in, numpy out; built once from the kb's HMM tables, validated there.
"""

from __future__ import annotations

import itertools
import logging
from dataclasses import dataclass
from typing import Callable, Mapping, Sequence

import numpy as np

from layers.filter.hmm import HmmError, ImpossibleMeasurement
from layers.kb.scenario import ActSource

log = logging.getLogger(__name__)

TOLERANCE = 1e-9


@dataclass(frozen=True, eq=False)
class Channel:
    """How one recogniser measures a joint HMM: its labels and ``O[m, j]`` over the joint states,
    outside an answer window and as the answer to each robot act (``answers[act]``)."""

    stream: str
    source: str
    feature: str
    labels: tuple[str, ...]
    label_index: Mapping[str, int]
    O: np.ndarray
    answers: Mapping[int, np.ndarray]
    silence: int | None
    """Index of the label that means no answer (speech: ``silence``), if the source has one."""


@dataclass(frozen=True, eq=False)
class JointHmm:
    """An HMM over the allowed combinations of ``features``' categories (module docstring).

    ``states[j, i]`` is the category index of feature ``i`` in joint state ``j``; ``T[u, j, j']``;
    ``acts`` are the robot's acts U (the first is the idle one); ``act_of[action]`` the act of a
    kb action (when the acts are read off executed actions), ``act_skills`` the skills whose
    goals say the acts otherwise (none: the executed actions do).
    """

    name: str
    features: tuple[str, ...]
    categories: tuple[tuple[str, ...], ...]
    states: np.ndarray
    acts: tuple[str, ...]
    T: np.ndarray
    channels: Mapping[str, Channel]
    initial: np.ndarray
    step_ns: int
    answer_ns: int
    act_of: Mapping[str, int]
    act_skills: tuple[ActSource, ...]

    @property
    def n(self) -> int:
        return len(self.states)

    @property
    def names(self) -> tuple[str, ...]:
        """Joint state names, ``category|category``."""
        return tuple("|".join(self.categories[i][c] for i, c in enumerate(row)) for row in self.states)

    def act(self, name: str) -> int:
        """Index of robot act ``name`` (an act the HMM does not know is the idle one)."""
        return self.acts.index(name) if name in self.acts else 0

    def marginal(self, f: np.ndarray, i: int) -> np.ndarray:
        """The distribution of feature ``i`` (eq. 1) under the joint distribution ``f``."""
        return np.bincount(self.states[:, i], weights=f, minlength=len(self.categories[i]))

    def from_marginals(self, marginals: Sequence[np.ndarray]) -> np.ndarray:
        """The product of per-feature distributions, restricted to the allowed states, normalised."""
        p = np.ones(self.n)
        for i, m in enumerate(marginals):
            p = p * np.asarray(m, dtype=float)[self.states[:, i]]
        total = p.sum()
        if not total > 0:
            raise HmmError(f"{self.name} HMM: the distributions allow no joint state")
        return p / total


def predict(h: JointHmm, f: np.ndarray, u: int, steps: int = 1) -> np.ndarray:
    """``steps`` transitions from ``f``: the first with act ``u``, the others idle."""
    f = f @ h.T[u]
    if steps > 1:
        f = f @ np.linalg.matrix_power(h.T[0], steps - 1)
    return f / f.sum()


def likelihood(O: np.ndarray, p_m: np.ndarray) -> np.ndarray:
    """Σ_m P(m) O[m, j] for every joint state j (eq. 5's first factor)."""
    return np.asarray(p_m, dtype=float) @ O


def measure(h: JointHmm, f: np.ndarray, like: np.ndarray) -> np.ndarray:
    """Bayes' rule with a likelihood over the joint states; :class:`ImpossibleMeasurement` if it
    rules out every state ``f`` allows."""
    un = like * f
    total = un.sum()
    if not total > 0.0:
        raise ImpossibleMeasurement(h.name, "measurement has likelihood 0 for every state the filter allows")
    return un / total


# -- building from the kb's per-feature tables --------------------------------------------------------

@dataclass(frozen=True)
class FeatureTables:
    """One feature's HMM tables as the kb gives them (layers.kb.scenario.Hmm, by name)."""

    feature: str
    categories: tuple[str, ...]
    acts: tuple[str, ...]
    T: np.ndarray                          # (U_i, S_i, S_i)
    T_given: Mapping[str, np.ndarray]      # given feature's category -> (U_i, S_i, S_i)
    initial: np.ndarray
    stream: str
    source: str
    labels: tuple[str, ...]
    O: np.ndarray                          # (S_i, M): the kb's O[s, m]
    answers: Mapping[str, np.ndarray]      # act -> (S_i, M)
    silence: str | None


def build(name: str, tables: Sequence[FeatureTables], allowed: Callable[[dict[str, str]], bool],
          step_ns: int, answer_ns: int, act_of: Mapping[str, str], act_skills: tuple[ActSource, ...]) -> JointHmm:
    """A :class:`JointHmm` of ``tables`` (the first is the feature the others are given) over the
    combinations ``allowed`` admits; :class:`HmmError` where the tables cannot be combined."""
    tabs = list(tables)
    cats = tuple(t.categories for t in tabs)
    feats = tuple(t.feature for t in tabs)
    combos = [c for c in itertools.product(*(range(len(c)) for c in cats))
              if allowed({f: cats[i][k] for i, (f, k) in enumerate(zip(feats, c))})]
    if not combos:
        raise HmmError(f"{name} HMM: the scenario's coverage allows no combination of {list(feats)}")
    states = np.array(combos, dtype=np.intp)
    index = {c: j for j, c in enumerate(combos)}
    acts = list(tabs[0].acts)
    for t in tabs[1:]:
        acts += [a for a in t.acts if a not in acts]
    n = len(combos)
    T = np.zeros((len(acts), n, n))
    for ui, u in enumerate(acts):
        own = [t.acts.index(u) if u in t.acts else 0 for t in tabs]
        first = tabs[0].T[own[0]]
        for j, c in enumerate(combos):
            for c1 in range(len(cats[0])):
                p1 = first[c[0], c1]
                if p1 == 0.0:
                    continue
                rest = [k for k in combos if k[0] == c1]
                w = np.array([np.prod([_given(t, cats[0][c1])[own[i + 1], c[i + 1], k[i + 1]]
                                       for i, t in enumerate(tabs[1:])]) for k in rest])
                if w.sum() <= 0.0:
                    if len(rest) != 1:
                        names = [f"{feats[i]}={cats[i][x]}" for i, x in enumerate(c)]
                        raise HmmError(f"{name} HMM: after robot act '{u}', from ({', '.join(names)}) to "
                                       f"{feats[0]}={cats[0][c1]}, the tables give no allowed next combination "
                                       f"(allowed: {len(rest)})")
                    w = np.ones(1)
                for k, wk in zip(rest, w / w.sum()):
                    T[ui, j, index[k]] += p1 * wk
    sums = T.sum(axis=2)
    if np.abs(sums - 1.0).max() > 1e-6:
        ui, j = map(int, np.unravel_index(int(np.argmax(np.abs(sums - 1.0))), sums.shape))
        raise HmmError(f"{name} HMM: the first feature's table leaves joint state {combos[j]} under act "
                       f"'{acts[ui]}' for combinations the coverage excludes (row sums to {sums[ui, j]:.6g})")
    channels = {}
    for i, t in enumerate(tabs):
        O = t.O[states[:, i]].T            # (M, n)
        answers = {acts.index(u): A[states[:, i]].T for u, A in t.answers.items() if u in acts}
        channels[t.stream] = Channel(t.stream, t.source, t.feature, t.labels,
                                     {m: k for k, m in enumerate(t.labels)}, _frozen(O),
                                     {k: _frozen(v) for k, v in answers.items()},
                                     t.labels.index(t.silence) if t.silence in t.labels else None)
    f0 = np.ones(n)
    for i, t in enumerate(tabs):
        f0 = f0 * t.initial[states[:, i]]
    if not f0.sum() > 0:
        raise HmmError(f"{name} HMM: the initial distributions allow no joint state")
    return JointHmm(name, feats, cats, _frozen(states), tuple(acts), _frozen(T), channels,
                    _frozen(f0 / f0.sum()), step_ns, answer_ns,
                    {a: acts.index(u) for a, u in act_of.items() if u in acts}, tuple(act_skills))


def _given(t: FeatureTables, category: str) -> np.ndarray:
    return t.T_given.get(category, t.T)


def _frozen(a: np.ndarray) -> np.ndarray:
    a = np.ascontiguousarray(a)
    a.setflags(write=False)
    return a
