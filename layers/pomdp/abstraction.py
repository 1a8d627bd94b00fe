"""Exact state and observation abstraction of a POMDP (seed 000, section 3.5, made automatic).

Within a subtask only a few actions are available, and many states (and observations) cannot
be told apart by them: the robot's location does not matter to a dialogue subtask. This module
finds the coarsest such merging that changes no value, by model minimisation (stochastic
bisimulation, Givan, Dean and Greig 2003) extended to observations. Indexing follows
:mod:`layers.pomdp.model`: ``T[a, s, s']``, ``Z[a, s', o]``, ``R[a, s]``.

Observations. o and o' are merged when, for every action a, the likelihood vectors
Z[a, ·, o] and Z[a, ·, o'] over all states are proportional (equal once each is divided by its
sum; two zero vectors are equal). Then the posterior after o equals the posterior after o', so
nothing is lost by observing only their class Ō: the reduced model has Z[a, s', Ō] = Σ_{o∈Ō} Z[a, s', o].

States. A partition into blocks is a bisimulation when, for every action a, all states s of a
block have the same R[a, s], the same Z[a, s, Ō] for every class Ō, and the same probability
T[a, s, C] = Σ_{s'∈C} T[a, s, s'] of moving into each block C. The coarsest one is found by
partition refinement: start from blocks of equal (R, Z) signatures, split every block by the
signature (block, T[·, s, C] for all blocks C), repeat until no block splits.

Exactness. On such a model V*(b) depends on b only through its block masses β(B) = Σ_{s∈B} b(s):
by induction on value iteration, R_a · b = R̄_a · β, P(Ō | b, a) depends on β alone, and by the
proportionality above the block masses of every posterior τ(b, a, o) depend on β alone. So a
policy (alpha vectors ᾱ over blocks) of the reduced model lifts to alpha vectors α(s) = ᾱ(B(s))
of the original with α · b = ᾱ · β for every b: the same actions and values everywhere.

Numbers are compared after rounding to ``DECIMALS`` decimal places, so states whose numbers
differ by less than 1e-10 count as equal (merging them changes values by at most that much,
times 1/(1 − γ)); numbers that differ more are never merged.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from layers.pomdp.model import Pomdp, dense_stack

DECIMALS = 10


@dataclass(frozen=True, eq=False)
class Abstraction:
    """A model reduced by :func:`minimise`: the reduced model, each original state's block and
    each original observation's class (indices into the reduced model's states and observations)."""

    model: Pomdp
    blocks: np.ndarray
    classes: np.ndarray

    @property
    def sizes(self) -> dict[str, int]:
        """States and observations before and after."""
        return {"states": int(self.blocks.size), "observations": int(self.classes.size),
                "reduced_states": self.model.n_states, "reduced_observations": self.model.n_observations}

    def reduce(self, B: np.ndarray) -> np.ndarray:
        """Block masses β(B) = Σ_{s∈B} b(s) of beliefs (S,) or (N, S)."""
        member = np.zeros((self.blocks.size, self.model.n_states))
        member[np.arange(self.blocks.size), self.blocks] = 1.0
        return np.asarray(B, dtype=float) @ member

    def lift(self, vectors: np.ndarray) -> np.ndarray:
        """Alpha vectors over blocks (K, S̄) as vectors over the original states (K, S): α(s) = ᾱ(B(s))."""
        return np.asarray(vectors)[:, self.blocks]


def _groups(rows: np.ndarray) -> np.ndarray:
    """Group index of each row (N, ...) of equal rounded rows, numbered by first appearance."""
    flat = np.round(rows.reshape(rows.shape[0], -1), DECIMALS) + 0.0  # + 0.0 turns -0.0 into 0.0
    _, first, inverse = np.unique(flat, axis=0, return_index=True, return_inverse=True)
    rank = np.empty(first.size, dtype=np.int64)
    rank[np.argsort(first)] = np.arange(first.size)
    return rank[inverse.ravel()]


def merge_columns(X: np.ndarray, index: np.ndarray, n: int) -> np.ndarray:
    """Columns of a stack X (A, S, J) summed by group: Y[a, s, k] = Σ_{j: index[j] = k} X[a, s, j]."""
    Y = np.zeros(X.shape[:2] + (n,))
    # numpy's stubs type ufunc.at's indices as integer arrays only; a tuple with slices is valid numpy
    np.add.at(Y, (slice(None), slice(None), index), X)  # type: ignore[arg-type]
    return Y


def observation_classes(Z: np.ndarray) -> np.ndarray:
    """Class of each observation: equal when Z[a, ·, o] are proportional for every action a."""
    A, S, O = Z.shape
    cols = np.transpose(Z, (2, 0, 1))  # (O, A, S)
    sums = cols.sum(axis=2, keepdims=True)
    normal = np.divide(cols, sums, out=np.zeros_like(cols), where=sums > 0)
    return _groups(np.concatenate([normal, (sums > 0).astype(float)], axis=2))


def coarsest_bisimulation(T: np.ndarray, Z: np.ndarray, R: np.ndarray) -> np.ndarray:
    """Block of each state in the coarsest partition satisfying the conditions of the module doc
    (Z here is already over observation classes)."""
    S = R.shape[1]
    blocks = _groups(np.concatenate([R.T, np.transpose(Z, (1, 0, 2)).reshape(S, -1)], axis=1))
    while True:
        n = int(blocks.max()) + 1
        into = merge_columns(T, blocks, n)  # into[a, s, C] = T[a, s, C]
        refined = _groups(np.concatenate([blocks[:, None].astype(float),
                                          np.transpose(into, (1, 0, 2)).reshape(S, -1)], axis=1))
        if int(refined.max()) + 1 == n:
            return blocks
        blocks = refined


def _joined(names: tuple[str, ...], index: np.ndarray) -> tuple[str, ...]:
    return tuple("|".join(names[i] for i in np.flatnonzero(index == k)) for k in range(int(index.max()) + 1))


def minimise(m: Pomdp) -> Abstraction:
    """The coarsest exact state and observation abstraction of ``m`` (module doc).

    The reduced model names each block by its states joined with ``|`` (and each observation
    class by its observations); it is dense, with b̄_0 = β(b_0).
    """
    T, Z, R = dense_stack(m, "T"), dense_stack(m, "Z"), m.R
    classes = observation_classes(Z)
    nC = int(classes.max()) + 1
    Zc = merge_columns(Z, classes, nC)
    blocks = coarsest_bisimulation(T, Zc, R)
    nB = int(blocks.max()) + 1
    rep = np.array([int(np.flatnonzero(blocks == k)[0]) for k in range(nB)])
    Tb = merge_columns(T, blocks, nB)
    initial = np.zeros(nB)
    np.add.at(initial, blocks, m.initial)
    reduced = Pomdp(
        states=_joined(m.states, blocks), actions=m.actions, observations=_joined(m.observations, classes),
        T=Tb[:, rep, :], Z=Zc[:, rep, :], R=R[:, rep], discount=m.discount, initial=initial,
        name=m.name,
    )
    return Abstraction(reduced, blocks, classes)
