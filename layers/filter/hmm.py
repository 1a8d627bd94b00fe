"""An HMM driven by the robot's own acts: the dialogue and human-activity filters.

Seed 001, section IV.B.2. ``S`` are abstract states (the human's intention, or the true
activity), ``U`` the robot's acts (its utterances, or its actions for the activity filter),
``M`` what the recogniser can perceive of the human (utterances including silence, or
perceived activities). The recogniser delivers a distribution ``P(m)`` over ``M``; the filter
forward-filters with

    f'(s') = α (Σ_m P(m) O(m, s')) (Σ_s T(s', u, s) f(s))                      (eq. 5)

Array layout (as in :class:`layers.pomdp.model.Pomdp`):

- ``T[u, s, s'] = T(s', u, s) = P(s' | s, u)``, each row ``T[u, s, :]`` sums to 1;
- ``O[m, s] = O(m, s) = P(m | s)``, each column ``O[:, s]`` sums to 1 over ``M``.

``U`` must contain an *idle* act (default name ``"idle"``): what the robot did when it said
nothing, filling the gaps of a dialogue that does not alternate (the node passes it for a
measurement with no robot act since the last one). The dialogue and the activity filters
are two instances of the one :class:`Hmm`.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from layers.suggest import suggest

log = logging.getLogger(__name__)

TOLERANCE = 1e-6


class HmmError(ValueError):
    """An HMM is malformed; the message names the filter, the array and the names."""


class ImpossibleMeasurement(ValueError):
    """A measurement has likelihood zero for every state; the filter cannot be updated.

    The filter's state is left as it was; the node counts the measurement as rejected.
    """

    def __init__(self, filter_name: str, detail: str) -> None:
        super().__init__(f"{filter_name}: {detail}; the measurement is rejected and the filter keeps its state")
        self.filter_name = filter_name


def _names(label: str, kind: str, names: Sequence[str]) -> tuple[str, ...]:
    names = tuple(str(n) for n in names)
    if not names:
        raise HmmError(f"{label}: at least one {kind} is needed")
    for i, n in enumerate(names):
        if n in names[:i]:
            raise HmmError(f"{label}: {kind} '{n}' appears twice")
    return names


def _check_stochastic(label: str, what: str, sums: np.ndarray, names: Sequence[str]) -> None:
    bad = np.flatnonzero(np.abs(sums - 1.0) > TOLERANCE)
    if bad.size:
        i = int(bad[0])
        raise HmmError(f"{label}: {what} '{names[i]}' sums to {sums[i]:.6g}, expected 1")


@dataclass(frozen=True, eq=False)
class Hmm:
    """One action-driven HMM (eq. 5), validated once. See the module docstring for indexing.

    ``name`` ("dialogue", "activity") labels errors; ``initial`` is ``f`` before any
    measurement (uniform if omitted).
    """

    name: str
    states: tuple[str, ...]
    robot_acts: tuple[str, ...]
    human_acts: tuple[str, ...]
    T: np.ndarray
    O: np.ndarray
    initial: np.ndarray | None = None
    idle: str = "idle"

    def __post_init__(self) -> None:
        label = f"{self.name} HMM"
        S = _names(label, "state", self.states)
        U = _names(label, "robot act", self.robot_acts)
        M = _names(label, "human act", self.human_acts)
        if self.idle not in U:
            raise HmmError(f"{label}: robot acts {list(U)} lack the idle act '{self.idle}'{suggest(self.idle, U)}")
        T = np.array(self.T, dtype=float)
        O = np.array(self.O, dtype=float)
        if T.shape != (len(U), len(S), len(S)):
            raise HmmError(f"{label}: T has shape {T.shape}, expected (U, S, S') = {(len(U), len(S), len(S))}")
        if O.shape != (len(M), len(S)):
            raise HmmError(f"{label}: O has shape {O.shape}, expected (M, S) = {(len(M), len(S))}")
        for arr, sym in ((T, "T"), (O, "O")):
            if not np.isfinite(arr).all() or (arr < 0.0).any():
                raise HmmError(f"{label}: {sym} has a negative or non-finite entry")
        for u, act in enumerate(U):
            _check_stochastic(label, f"T row for robot act '{act}', state", T[u].sum(axis=1), S)
        _check_stochastic(label, "O column (over human acts) for state", O.sum(axis=0), S)
        f0 = np.full(len(S), 1.0 / len(S)) if self.initial is None else np.array(self.initial, dtype=float)
        if f0.shape != (len(S),) or not np.isfinite(f0).all() or (f0 < 0.0).any() or abs(f0.sum() - 1.0) > TOLERANCE:
            raise HmmError(f"{label}: initial must be a distribution over the {len(S)} states")
        for arr in (T, O, f0):
            arr.setflags(write=False)
        for key, value in (("states", S), ("robot_acts", U), ("human_acts", M), ("T", T), ("O", O),
                           ("initial", f0 / f0.sum())):
            object.__setattr__(self, key, value)

    @property
    def idle_index(self) -> int:
        """Index of the idle act in ``robot_acts``."""
        return self.robot_acts.index(self.idle)

    def index(self, kind: str, name: str) -> int:
        """Index of ``name`` among ``states``, ``robot_acts`` or ``human_acts``, with a suggestion."""
        names: tuple[str, ...] = getattr(self, kind)
        try:
            return names.index(name)
        except ValueError:
            raise HmmError(f"{self.name} HMM: unknown {kind[:-1].replace('_', ' ')} '{name}'"
                           f"{suggest(name, names)}") from None


def _act(h: Hmm, u: int) -> np.ndarray:
    if not 0 <= u < len(h.robot_acts):
        raise HmmError(f"{h.name} HMM: robot act index {u}, expected 0..{len(h.robot_acts) - 1}")
    return h.T[u]


def predict(h: Hmm, f: np.ndarray, u: int) -> np.ndarray:
    """The prediction Σ_s T(s', u, s) f(s), without a measurement."""
    return np.asarray(f, dtype=float) @ _act(h, u)


def likelihood(h: Hmm, p_m: np.ndarray) -> np.ndarray:
    """Σ_m P(m) O(m, s') for every s', shape (S,)."""
    p_m = np.asarray(p_m, dtype=float)
    if p_m.shape != (len(h.human_acts),):
        raise HmmError(f"{h.name} HMM: measurement has shape {p_m.shape}, expected ({len(h.human_acts)},) "
                       "(one probability per human act)")
    return p_m @ h.O


def update(h: Hmm, f: np.ndarray, u: int, p_m: np.ndarray) -> np.ndarray:
    """Eq. 5: f'(s') = α (Σ_m P(m) O(m, s')) (Σ_s T(s', u, s) f(s)).

    Raises :class:`ImpossibleMeasurement` (and changes nothing) when the measurement has
    likelihood zero for every state reachable from ``f`` under ``u``.
    """
    unnormalised = likelihood(h, p_m) * predict(h, f, u)
    total = unnormalised.sum()
    if not total > 0.0:
        raise ImpossibleMeasurement(
            h.name, f"measurement has likelihood 0 for every state reachable after robot act '{h.robot_acts[u]}'")
    return unnormalised / total
