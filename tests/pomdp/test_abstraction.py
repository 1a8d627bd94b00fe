"""Exact state and observation abstraction (seed 000, 3.5): planted symmetries are found, and
values are unchanged to 1e-9 (brute-force expectimax, point-based backups)."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from layers.pomdp.abstraction import minimise
from layers.pomdp.backup import Dynamics, backup
from layers.pomdp.model import Pomdp
from tests.conftest import tiger_model
from tests.pomdp.test_exact import expectimax
from tests.pomdp.test_mdp import random_model


def planted(seed: int, nS: int, nA: int, nO: int) -> tuple[Pomdp, np.ndarray, np.ndarray]:
    """A random model whose states are copied 1-3 times and one observation split in two.

    Copy j of state s moves into copy k of s' with an arbitrary share of T[a, s, s'] (so only the
    sums over copies are the base model's), and observes like s; the split observation's two
    halves have likelihoods c·Z and (1 − c)·Z, proportional over the states. Returns the model,
    each state's base state and each observation's base observation.
    """
    base = random_model(seed, nS, nA, nO, 0.9)
    rng = np.random.default_rng(seed + 1)
    copies = rng.integers(1, 4, size=nS)
    of = np.repeat(np.arange(nS), copies)  # base state of each big state
    N = of.size
    T = np.zeros((nA, N, N))
    for a in range(nA):
        for i in range(N):
            for s2 in range(nS):
                share = rng.dirichlet(np.ones(copies[s2]))
                T[a, i, of == s2] = base.T[a, of[i], s2] * share
    split = int(rng.integers(nO))
    c = rng.uniform(0.2, 0.8, size=nA)
    Zb = base.Z[:, of, :]  # (A, N, O)
    Z = np.concatenate([Zb, Zb[:, :, [split]] * (1 - c)[:, None, None]], axis=2)
    Z[:, :, split] *= c[:, None]
    obs_of = np.append(np.arange(nO), split)
    b0 = rng.dirichlet(np.ones(N))
    m = Pomdp(tuple(f"s{i}" for i in range(N)), base.actions, tuple(f"o{k}" for k in range(nO + 1)),
              T, Z, base.R[:, of], 0.9, b0, name="planted")
    return m, of, obs_of


def test_tiger_has_nothing_to_merge_but_open_doors_observations():
    ab = minimise(tiger_model())
    assert ab.model.n_states == 2 and ab.model.n_observations == 2
    np.testing.assert_array_equal(ab.model.T, tiger_model().T)


def test_merged_names_and_sizes():
    m, of, obs_of = planted(3, 2, 2, 2)
    ab = minimise(m)
    assert ab.sizes["states"] == m.n_states and ab.sizes["reduced_states"] == ab.model.n_states <= 2
    assert ab.model.n_observations <= 2
    first = ab.model.states[ab.blocks[0]]
    assert first.split("|")[0] == "s0" and all(f"s{i}" in first for i in np.flatnonzero(of == of[0]))


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 10_000), nS=st.integers(1, 3), nA=st.integers(1, 3), nO=st.integers(1, 2))
def test_planted_symmetries_are_found_and_change_no_value(seed, nS, nA, nO):
    m, of, obs_of = planted(seed, nS, nA, nO)
    ab = minimise(m)
    red = ab.model
    # the planted copies share a block and the split observation's halves a class
    for s in range(nS):
        assert np.unique(ab.blocks[of == s]).size == 1
    for o in range(nO):
        assert np.unique(ab.classes[obs_of == o]).size == 1
    assert red.n_states <= nS and red.n_observations <= nO
    rng = np.random.default_rng(seed)
    B = rng.dirichlet(np.ones(m.n_states), 4)
    # the optimal 3-step value depends only on the block masses
    for b in B:
        assert abs(expectimax(m, b, 3) - expectimax(red, ab.reduce(b), 3)) <= 1e-9 * (1 + abs(expectimax(m, b, 3)))
    # one point-based backup of any lifted value function is the lifted backup of the reduced one
    G = rng.normal(size=(5, red.n_states)) * 10
    full = backup(Dynamics(m), B, ab.lift(G))
    small = backup(Dynamics(red), ab.reduce(B), G)
    np.testing.assert_allclose(full.values, small.values, atol=1e-9)
    np.testing.assert_allclose(full.vectors @ B.T, ab.lift(small.vectors) @ B.T, atol=1e-9)
    # the initial belief and the lifted vectors agree: alpha · b = ᾱ · β
    np.testing.assert_allclose(red.initial, ab.reduce(m.initial))
    np.testing.assert_allclose(ab.lift(G) @ B.T, G @ ab.reduce(B).T, atol=1e-12)


def test_states_that_differ_are_never_merged():
    m = random_model(7, 5, 3, 3, 0.9)
    ab = minimise(m)
    assert ab.model.n_states == 5
