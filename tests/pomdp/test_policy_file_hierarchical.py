"""Hierarchical policies on disk: exact round trips through real files, and errors by message."""

from __future__ import annotations

import json

import numpy as np
import pytest

from layers.pomdp import hpomdp, policy_file
from layers.pomdp.hierarchy import Task, build
from layers.pomdp.policy_file import PolicyFileError
from tests.pomdp.test_hierarchy import two_level
from tests.pomdp.test_mdp import random_model


def solved(m=None):
    m = m or random_model(2, 4, 4, 2, 0.9)
    h = build([Task("root", ("g", m.actions[3])), Task("g", ("h", m.actions[2])), Task("h", m.actions[:2])], m.actions)
    return m, hpomdp.solve(m, h, hpomdp.Settings(solver="qmdp"))


def test_round_trip_is_exact_and_load_any_knows_it(tmp_path):
    m, p = solved()
    path = tmp_path / "h.npz"
    policy_file.save_hierarchical(p, path, model=m)
    assert policy_file.is_hierarchical(path)
    back = policy_file.load_any(path, model=m)
    assert isinstance(back, hpomdp.HierarchicalPolicy) and back.root == "root"
    for task, lp in p.local.items():
        np.testing.assert_array_equal(back.local[task].policy.vectors, lp.policy.vectors)
        np.testing.assert_array_equal(back.local[task].policy.actions, lp.policy.actions)
        assert back.local[task].children == lp.children
    B = np.random.default_rng(0).dirichlet(np.ones(4), 100)
    np.testing.assert_array_equal(back.act(B), p.act(B))
    assert [back.decide(b) for b in B[:10]] == [p.decide(b) for b in B[:10]]
    assert back.meta["subtasks"][0]["task"] == "h"
    flat = tmp_path / "flat.npz"
    policy_file.save(p.local["h"].policy, flat)
    assert not policy_file.is_hierarchical(flat) and not isinstance(policy_file.load_any(flat), hpomdp.HierarchicalPolicy)


def rewrite(path, **changes):
    """Rewrite the meta of a saved hierarchical policy."""
    arrays = dict(np.load(path, allow_pickle=False))
    header = json.loads(str(arrays["meta"]))
    for k, v in changes.items():
        if callable(v):
            v(header)
        else:
            header[k] = v
    arrays["meta"] = np.array(json.dumps(header))
    with open(path, "wb") as f:
        np.savez(f, **arrays)


def test_errors_name_the_file_and_the_place(tmp_path):
    m, p = solved()
    path = tmp_path / "h.npz"
    policy_file.save_hierarchical(p, path, model=m)
    with pytest.raises(PolicyFileError, match=r"h.npz: vectors: vectors have 4 entries, model 'two' has 2 states"):
        policy_file.load_hierarchical(path, model=two_level())
    rewrite(path, tasks=lambda h: h["tasks"][1]["children"].__setitem__(0, "hh"))
    with pytest.raises(PolicyFileError, match=r"h.npz: meta.tasks\[1\].children\[0\]: 'hh' is neither a task of the file"):
        policy_file.load_hierarchical(path)
    policy_file.save_hierarchical(p, path, model=m)
    rewrite(path, root="nowhere")
    with pytest.raises(PolicyFileError, match=r"meta.root: 'nowhere' is not one of the file's tasks"):
        policy_file.load_any(path)
    policy_file.save_hierarchical(p, path, model=m)
    arrays = dict(np.load(path, allow_pickle=False))
    del arrays["actions_1"]
    with open(path, "wb") as f:
        np.savez(f, **arrays)
    with pytest.raises(PolicyFileError, match=r"arrays: missing actions_1"):
        policy_file.load_hierarchical(path)
    with pytest.raises(PolicyFileError, match=r"meta.format: 'layers-alpha-policy', expected 'layers-hierarchical-policy'"):
        flat = tmp_path / "flat.npz"
        policy_file.save(p.local["h"].policy, flat)
        policy_file.load_hierarchical(flat)
