"""The category space: every combination of one category per feature (an *atom*).

A state is a box (a product of one category set per feature), so the states partition the
space they cover when every covered atom lies in exactly one box. The covered space is the
whole product minus the boxes in ``[coverage] exclude`` (combinations the scenario declares
impossible or irrelevant, such as "nobody there but someone pointing").
"""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np

from layers.kb.errors import KbError
from layers.kb.scenario import Feature, State


def box_masks(features: Sequence[Feature], box: Sequence[Sequence[str]]) -> list[np.ndarray]:
    """One boolean mask per feature over its categories."""
    return [np.isin(np.array(f.categories), list(cats)) for f, cats in zip(features, box)]


def atom_text(features: Sequence[Feature], atom: Sequence[int]) -> str:
    return ", ".join(f"{f.name}={f.categories[i]}" for f, i in zip(features, atom))


def excluded_grid(features: Sequence[Feature], excluded: Sequence[Sequence[Sequence[str]]]) -> np.ndarray:
    """Boolean array over the product space (one axis per feature): True where excluded."""
    grid = np.zeros([len(f.categories) for f in features], dtype=bool)
    for box in excluded:
        grid[np.ix_(*box_masks(features, box))] = True
    return grid


def check_partition(
    features: Sequence[Feature], states: Sequence[State], excluded: Sequence[Sequence[Sequence[str]]], path: Path
) -> None:
    """States are disjoint, avoid the excluded combinations and cover every other one."""
    out = excluded_grid(features, excluded)
    owner = np.full(out.shape, -1, dtype=int)
    for k, s in enumerate(states):
        idx = np.ix_(*box_masks(features, s.categories))
        if np.any(out[idx]):
            atom = np.argwhere(out[idx] & True)[0]
            atom = [np.flatnonzero(m)[i] for m, i in zip(box_masks(features, s.categories), atom)]
            raise KbError(path, ("states", s.name),
                          f"covers {atom_text(features, atom)}, which [coverage] excludes")
        taken = owner[idx]
        if np.any(taken >= 0):
            local = np.argwhere(taken >= 0)[0]
            other = states[taken[tuple(local)]].name
            atom = [np.flatnonzero(m)[i] for m, i in zip(box_masks(features, s.categories), local)]
            raise KbError(path, ("states", s.name),
                          f"overlaps state '{other}' at {atom_text(features, atom)}; states must partition the space")
        owner[idx] = k
    holes = np.argwhere((owner < 0) & ~out)
    if holes.size:
        raise KbError(path, ("states",),
                      f"no state covers {atom_text(features, holes[0])} "
                      f"({len(holes)} combination{'s' if len(holes) > 1 else ''} uncovered); "
                      "add a state or exclude them in [coverage]")
