"""Policies: anything that maps beliefs to actions; alpha-vector policies in particular."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from layers.pomdp.model import ModelError


class Policy(Protocol):
    """Maps a batch of beliefs (N, S) to one action index per belief (N,)."""

    def act(self, B: np.ndarray) -> np.ndarray: ...


@dataclass(frozen=True, eq=False)
class AlphaPolicy:
    """A piecewise-linear value function V(b) = max_k alpha_k · b, with one action per vector.

    ``vectors`` is (K, S); ``actions[k]`` is the action index whose value vector[k] is.
    ``meta`` carries what produced it (solver, model name, bounds), saved with the policy.
    """

    vectors: np.ndarray
    actions: np.ndarray
    meta: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        V = np.atleast_2d(np.asarray(self.vectors, dtype=float))
        A = np.asarray(self.actions, dtype=np.int64).ravel()
        if V.ndim != 2 or V.shape[0] == 0:
            raise ModelError(f"policy: vectors must be a non-empty (K, S) array, got shape {V.shape}")
        if A.shape != (V.shape[0],):
            raise ModelError(f"policy: {V.shape[0]} vectors but {A.size} actions; expected one action per vector")
        if not np.all(np.isfinite(V)):
            raise ModelError("policy: vectors contain a value that is not finite")
        if np.any(A < 0):
            raise ModelError(f"policy: action index {int(A.min())} is negative")
        object.__setattr__(self, "vectors", V)
        object.__setattr__(self, "actions", A)

    @property
    def n_states(self) -> int:
        return self.vectors.shape[1]

    def __len__(self) -> int:
        return self.vectors.shape[0]

    def check(self, n_states: int, n_actions: int) -> None:
        """Raise unless this policy fits a model of these sizes."""
        if self.n_states != n_states:
            raise ModelError(f"policy: vectors have {self.n_states} entries, the model has {n_states} states")
        if self.actions.max() >= n_actions:
            raise ModelError(f"policy: action index {int(self.actions.max())}, the model has {n_actions} actions")

    def values(self, B: np.ndarray) -> np.ndarray:
        """V(b) for one belief (S,) -> scalar array, or a batch (N, S) -> (N,)."""
        return (np.asarray(B) @ self.vectors.T).max(axis=-1)

    def value(self, b: np.ndarray) -> float:
        return float(self.values(np.asarray(b, dtype=float)))

    def best(self, B: np.ndarray) -> np.ndarray:
        """Index of the maximising vector for each belief."""
        return np.argmax(np.asarray(B) @ self.vectors.T, axis=-1)

    def act(self, B: np.ndarray) -> np.ndarray:
        return self.actions[self.best(B)]

    def action(self, b: np.ndarray) -> int:
        return int(self.act(np.asarray(b, dtype=float)))
