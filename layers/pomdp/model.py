"""A finite POMDP, validated once when it is built.

Indexing follows the textbook (seed 000, section 2):

- ``T[a, s, s'] = P(s' | s, a)``
- ``Z[a, s', o] = P(o | s', a)``
- ``R[a, s]`` the expected immediate reward of doing ``a`` in ``s``

``T`` and ``Z`` are stored either dense (one 3-D ``ndarray``) or sparse (a tuple of one
``scipy.sparse.csr_array`` per action), so that models with ten thousand states fit in memory.
Code that must work on both takes a per-action matrix with :meth:`Pomdp.trans` and
:meth:`Pomdp.obs`; both kinds support ``@`` the same way.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Iterable, Sequence, TypeAlias

import numpy as np
import scipy.sparse as sp

from layers.errors import PartsError
from layers.suggest import suggest

TOLERANCE = 1e-6

# scipy has no type information here (pyproject), so the sparse half of each alias is Any
Matrix: TypeAlias = np.ndarray | sp.csr_array
Stack: TypeAlias = np.ndarray | tuple[sp.csr_array, ...]


class ModelError(ValueError):
    """A model is malformed; the message names the array, the index and the names."""


class ImpossibleObservation(PartsError):
    """An observation has probability zero under the current belief and action."""

    _parts = ("action", "observation")

    def __init__(self, action: str, observation: str) -> None:
        super().__init__(
            f"observation '{observation}' has probability 0 after action '{action}' "
            "from this belief; the belief cannot be updated"
        )
        self.action = action
        self.observation = observation


def _names(kind: str, names: Sequence[str]) -> tuple[str, ...]:
    names = tuple(str(n) for n in names)
    if not names:
        raise ModelError(f"{kind}: at least one is needed")
    seen: set[str] = set()
    for n in names:
        if n in seen:
            raise ModelError(f"{kind}: name '{n}' appears twice")
        seen.add(n)
    return names


def _check_stack(
    label: str, stack: Stack, shape: tuple[int, int, int], row_names: tuple[Sequence[str], Sequence[str]]
) -> Stack:
    """Check a stack of row-stochastic matrices; return it in canonical storage."""
    actions, rows = row_names
    if isinstance(stack, np.ndarray):
        stack = np.asarray(stack, dtype=float)
        if stack.shape != shape:
            raise ModelError(f"{label}: shape {stack.shape}, expected {shape}")
        mats: Iterable[Matrix] = stack
    else:
        stack = tuple(sp.csr_array(m, dtype=float) for m in stack)
        if len(stack) != shape[0]:
            raise ModelError(f"{label}: {len(stack)} matrices, expected one per action ({shape[0]})")
        for a, m in enumerate(stack):
            if m.shape != shape[1:]:
                raise ModelError(f"{label}[{actions[a]}]: shape {m.shape}, expected {shape[1:]}")
            m.sum_duplicates()
        mats = stack
    for a, m in enumerate(mats):
        values = m if isinstance(m, np.ndarray) else m.data
        if not np.all(np.isfinite(values)):
            raise ModelError(f"{label}[{actions[a]}]: contains a value that is not finite")
        if np.any(values < 0):
            if isinstance(m, np.ndarray):
                r, c = np.argwhere(m < 0)[0]
            else:
                coo = m.tocoo()
                k = int(np.argmax(coo.data < 0))
                r, c = coo.row[k], coo.col[k]
            raise ModelError(f"{label}[{actions[a]}, {rows[r]}, {c}]: negative probability {m[r, c]:g}")
        sums = np.asarray(m.sum(axis=1)).ravel()
        bad = np.flatnonzero(np.abs(sums - 1.0) > TOLERANCE)
        if bad.size:
            r = int(bad[0])
            raise ModelError(
                f"{label}: row for action '{actions[a]}', state '{rows[r]}' sums to {sums[r]:.9g}, expected 1"
                + (f" ({bad.size} rows of this action are wrong)" if bad.size > 1 else "")
            )
    return stack


@dataclass(frozen=True, eq=False)
class Pomdp:
    """A finite POMDP. T[a, s, s'] = P(s'|s,a); Z[a, s', o] = P(o|s',a); R[a, s]."""

    states: tuple[str, ...]
    actions: tuple[str, ...]
    observations: tuple[str, ...]
    T: Stack
    Z: Stack
    R: np.ndarray
    discount: float
    initial: np.ndarray
    name: str = field(default="model")

    def __post_init__(self) -> None:
        set_ = lambda k, v: object.__setattr__(self, k, v)  # noqa: E731 (frozen dataclass)
        set_("states", _names("states", self.states))
        set_("actions", _names("actions", self.actions))
        set_("observations", _names("observations", self.observations))
        nS, nA, nO = len(self.states), len(self.actions), len(self.observations)
        set_("T", _check_stack("T", self.T, (nA, nS, nS), (self.actions, self.states)))
        set_("Z", _check_stack("O", self.Z, (nA, nS, nO), (self.actions, self.states)))
        if isinstance(self.T, np.ndarray) != isinstance(self.Z, np.ndarray):
            raise ModelError("T and O must both be dense or both be sparse")
        R = np.asarray(self.R, dtype=float)
        if R.shape != (nA, nS):
            raise ModelError(f"R: shape {R.shape}, expected (actions, states) = {(nA, nS)}")
        if not np.all(np.isfinite(R)):
            a, s = np.argwhere(~np.isfinite(R))[0]
            raise ModelError(f"R[{self.actions[a]}, {self.states[s]}]: {R[a, s]} is not finite")
        set_("R", R)
        d = float(self.discount)
        if not (0.0 <= d <= 1.0) or not np.isfinite(d):
            raise ModelError(f"discount: {self.discount}, expected a number in [0, 1]")
        set_("discount", d)
        b0 = np.asarray(self.initial, dtype=float)
        if b0.shape != (nS,):
            raise ModelError(f"initial belief: shape {b0.shape}, expected ({nS},)")
        if not np.all(np.isfinite(b0)) or np.any(b0 < 0) or abs(b0.sum() - 1.0) > TOLERANCE:
            raise ModelError(f"initial belief: must be finite, non-negative and sum to 1 (sums to {b0.sum():.9g})")
        total = b0.sum()
        set_("initial", b0 if abs(total - 1.0) <= 1e-12 else b0 / total)

    # sizes -------------------------------------------------------------------------------
    @property
    def n_states(self) -> int:
        return len(self.states)

    @property
    def n_actions(self) -> int:
        return len(self.actions)

    @property
    def n_observations(self) -> int:
        return len(self.observations)

    @property
    def sparse(self) -> bool:
        return not isinstance(self.T, np.ndarray)

    # access that works dense and sparse ---------------------------------------------------
    def trans(self, a: int) -> Matrix:
        """T[a] as an (S, S') matrix, dense or sparse."""
        return self.T[a]

    def obs(self, a: int) -> Matrix:
        """Z[a] as an (S', O) matrix, dense or sparse."""
        return self.Z[a]

    def obs_dense(self, a: int) -> np.ndarray:
        """Z[a] as a dense (S', O) array (observation sets are small)."""
        z = self.Z[a]
        return z if isinstance(z, np.ndarray) else z.toarray()

    def nnz(self) -> dict[str, int]:
        """Non-zero entries per matrix."""
        count = lambda st: int(np.count_nonzero(st)) if isinstance(st, np.ndarray) else sum(m.nnz for m in st)  # noqa: E731
        return {"T": count(self.T), "O": count(self.Z), "R": int(np.count_nonzero(self.R))}

    # conversions --------------------------------------------------------------------------
    def to_sparse(self) -> Pomdp:
        if self.sparse:
            return self
        return self.replace(
            T=tuple(sp.csr_array(m) for m in self.T), Z=tuple(sp.csr_array(m) for m in self.Z)
        )

    def to_dense(self) -> Pomdp:
        if not self.sparse:
            return self
        return self.replace(
            T=np.stack([m.toarray() for m in self.T]), Z=np.stack([m.toarray() for m in self.Z])
        )

    def replace(self, **changes: object) -> Pomdp:
        """A copy with some fields changed, validated again as a new model."""
        # mypy cannot tie **changes to the fields without a second list of them; __post_init__ checks each
        return dataclasses.replace(self, **changes)  # type: ignore[arg-type]

    # names --------------------------------------------------------------------------------
    def index(self, kind: str, name: str) -> int:
        """Index of a state, action or observation by name, with a suggestion when unknown."""
        names = {"state": self.states, "action": self.actions, "observation": self.observations}[kind]
        try:
            return names.index(name)
        except ValueError:
            raise ModelError(f"unknown {kind} '{name}'{suggest(name, names)}") from None


def dense_stack(m: Pomdp, which: str) -> np.ndarray:
    """T or Z as one dense 3-D array (for small models and tests)."""
    st = m.T if which == "T" else m.Z
    return st if isinstance(st, np.ndarray) else np.stack([x.toarray() for x in st])


def fingerprint(m: Pomdp) -> str:
    """A SHA-256 of everything that defines the model (names, T, O, R, discount, initial belief).

    Dense and sparse storage of the same numbers give the same fingerprint, so a policy cached
    under it is found again whichever way the model was loaded.
    """
    import hashlib
    import json

    h = hashlib.sha256()
    h.update(json.dumps([m.states, m.actions, m.observations, m.discount]).encode())
    for stack in (m.T, m.Z):
        for a in range(m.n_actions):
            coo = sp.coo_array(stack[a])
            coo.sum_duplicates()  # canonical (row-major) order, explicit zeros dropped
            coo.eliminate_zeros()
            order = np.lexsort((coo.col, coo.row))
            for arr in (coo.row[order].astype(np.int64), coo.col[order].astype(np.int64), coo.data[order].astype(float)):
                h.update(np.ascontiguousarray(arr).tobytes())
    h.update(np.ascontiguousarray(m.R).tobytes())
    h.update(np.ascontiguousarray(m.initial).tobytes())
    return h.hexdigest()
