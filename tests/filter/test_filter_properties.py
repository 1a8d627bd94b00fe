"""Any valid input sequence keeps every filter output and the fused belief a distribution."""

from __future__ import annotations

import itertools

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from layers.filter import holding
from layers.filter.fusion import Fusion, fuse
from layers.filter.hmm import Hmm, predict, update
from layers.filter.region import RegionMap, occupancy


def _is_distribution(p: np.ndarray) -> bool:
    return bool(np.isfinite(p).all() and (p >= 0).all() and abs(p.sum() - 1.0) < 1e-9)


def _stochastic(rng: np.random.Generator, shape: tuple[int, ...], axis: int, sparse: bool) -> np.ndarray:
    a = rng.random(shape)
    if sparse:  # some exact zeros, but never a whole row
        a = a * (rng.random(shape) > 0.4) + 1e-3 * (a == a.max(axis=axis, keepdims=True))
    return a / a.sum(axis=axis, keepdims=True)


def _partition_states(sizes: list[int], rng: np.random.Generator) -> tuple[np.ndarray, ...]:
    """States as products of groups of categories, covering the product space exactly once."""
    groups = []
    for n in sizes:
        cut = np.sort(rng.choice(np.arange(1, n), size=rng.integers(0, n), replace=False)) if n > 1 else []
        groups.append(np.split(np.arange(n), cut))
    combos = list(itertools.product(*groups))
    masks = []
    for i, n in enumerate(sizes):
        mask = np.zeros((len(combos), n), dtype=bool)
        for k, combo in enumerate(combos):
            mask[k, combo[i]] = True
        masks.append(mask)
    return tuple(masks)


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), steps=st.integers(1, 25), sparse=st.booleans())
def test_filters_and_fusion_stay_distributions(seed, steps, sparse):
    rng = np.random.default_rng(seed)
    S, U, M = int(rng.integers(1, 6)), int(rng.integers(1, 4)), int(rng.integers(1, 6))
    dialogue = Hmm("dialogue", tuple(f"s{i}" for i in range(S)), ("idle",) + tuple(f"u{i}" for i in range(U)),
                   tuple(f"m{i}" for i in range(M)), _stochastic(rng, (U + 1, S, S), 2, sparse),
                   # O strictly positive so that every measurement is possible
                   _stochastic(rng, (M, S), 0, False))
    regions = RegionMap.from_regions({"a": [(-2, 0, -2, 2)], "b": [(0, 2, -2, 0)], "c": [(0, 2, 0, 2)]})
    hold_model = holding.HoldingModel(0.3, slip=float(rng.uniform(0, 0.1)), pickup=float(rng.uniform(1e-6, 0.1)))
    sizes = [len(regions.names), S, 2]
    masks = _partition_states(sizes, rng)
    fu = Fusion(("location", "dialogue", "holding"), (regions.names, dialogue.states, hold_model.categories),
                tuple(f"k{i}" for i in range(len(masks[0]))), masks)
    f, h = dialogue.initial, hold_model.initial
    for _ in range(steps):
        u = int(rng.integers(0, U + 1))
        if rng.random() < 0.3:
            f = predict(dialogue, f, u)
        else:
            p_m = rng.dirichlet(np.full(M, 0.3))
            f = update(dialogue, f, u, p_m)
        h = holding.predict(hold_model, h)
        h = holding.update_wrench(hold_model, h, rng.normal(0, 20, 6))
        if rng.random() < 0.2:
            h = holding.update_skill(hold_model, h, str(rng.choice(holding.ATTEMPTS)), bool(rng.random() < 0.5))
        L = rng.normal(0, 1, (3, 3)) * rng.choice([0.0, 1e-3, 1.0], size=3)
        loc = occupancy(regions, rng.normal(0, 2, 3), L @ L.T)
        for p in (f, h, loc):
            assert _is_distribution(p)
        assert _is_distribution(fuse(fu, [loc, f, h]))
