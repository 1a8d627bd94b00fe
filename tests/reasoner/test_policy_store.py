"""The policy store: cache file names, fingerprint checks, and the order of the sources."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from tests.conftest import tiger_model

from layers.pomdp import policy_file, solvers
from layers.pomdp.model import fingerprint
from layers.reasoner import policy_store as ps


class CountingSolve:
    """solvers.solve, counted."""

    def __init__(self) -> None:
        self.calls: list[str] = []

    def __call__(self, model, solver, limits):
        self.calls.append(solver)
        return solvers.solve(model, solver, limits)


def test_cache_file_and_directory_names(tmp_path):
    fp = "0123456789abcdef" + "f" * 48
    assert ps.cache_path(tmp_path, fp, "sarsop") == tmp_path / "0123456789abcdef-sarsop.npz"
    assert ps.cache_dir("/x/y", env={ps.ENV: "/z"}) == Path("/x/y")
    assert ps.cache_dir(None, env={ps.ENV: "/z"}) == Path("/z")
    assert ps.cache_dir(None, env={}) == Path("~/.cache/layers/policies").expanduser()
    with pytest.raises(ValueError, match="solver name '../x' cannot name a cache file"):
        ps.cache_path(tmp_path, fp, "../x")


def test_default_solver_prefers_point_based_ones():
    assert ps.default_solver({"fib": 1, "qmdp": 1}) == "fib"
    assert ps.default_solver({"fib": 1, "pbvi": 1, "hsvi": 1}) == "hsvi"
    assert ps.default_solver({"sarsop": 1, "pbvi": 1}) == "sarsop"
    assert ps.default_solver() == solvers.DEFAULT == "hybrid"  # the one `layers solve MODEL` runs


def test_save_records_the_fingerprint_and_loads_back_exactly(tmp_path):
    m = tiger_model()
    p = solvers.solve(m, "qmdp", solvers.Limits()).policy
    path = ps.save(p, tmp_path / "sub" / "t.npz", m, "qmdp")
    back = ps.load_checked(path, m, fingerprint(m), require_fingerprint=True)
    assert back.meta["fingerprint"] == fingerprint(m) and back.meta["solver"] == "qmdp"
    np.testing.assert_array_equal(back.vectors, p.vectors)
    assert oct(os.stat(path).st_mode & 0o777) == "0o644"
    assert [f.name for f in path.parent.iterdir()] == ["t.npz"]  # no temporary file left


def test_a_policy_of_another_model_is_refused(tmp_path):
    m, other = tiger_model(0.95), tiger_model(0.9)  # the same names, another discount
    p = solvers.solve(other, "qmdp", solvers.Limits()).policy
    path = ps.save(p, tmp_path / "t.npz", other, "qmdp")
    with pytest.raises(ps.PolicyMismatch, match=r"t.npz: was solved for a model with fingerprint [0-9a-f]{16}\.\.\., "
                                                 r"not model 'tiger'"):
        ps.load_checked(path, m, fingerprint(m), require_fingerprint=False)
    plain = tmp_path / "plain.npz"
    policy_file.save(p, plain, model=other)  # as `layers solve --out` writes it: names, no fingerprint
    assert ps.load_checked(plain, m, fingerprint(m), require_fingerprint=False).n_states == 2
    with pytest.raises(ps.PolicyMismatch, match="plain.npz: records no model fingerprint"):
        ps.load_checked(plain, m, fingerprint(m), require_fingerprint=True)
    with pytest.raises(ps.PolicyMismatch, match="missing.npz: no such policy file"):
        ps.load_checked(tmp_path / "missing.npz", m, fingerprint(m), require_fingerprint=False)


def test_sources_in_order_solve_then_cache_then_the_given_file(tmp_path):
    m = tiger_model()
    solve = CountingSolve()
    first = ps.load_or_solve(m, solver="qmdp", time_limit_s=5, cache=tmp_path, solve=solve)
    assert first.source == "solved" and solve.calls == ["qmdp"]
    assert first.path == ps.cache_path(tmp_path, fingerprint(m), "qmdp") and first.path.is_file()
    again = ps.load_or_solve(m, solver="qmdp", time_limit_s=5, cache=tmp_path, solve=solve)
    assert again.source == "cache" and solve.calls == ["qmdp"]
    np.testing.assert_array_equal(again.policy.vectors, first.policy.vectors)
    given = ps.load_or_solve(m, solver="qmdp", time_limit_s=5, cache=tmp_path, policy_path=first.path, solve=solve)
    assert given.source == "file" and solve.calls == ["qmdp"]


def test_the_kb_policy_is_used_only_if_its_fingerprint_matches(tmp_path):
    m, other = tiger_model(), tiger_model(0.9)
    kb_ok = ps.save(solvers.solve(m, "qmdp", solvers.Limits()).policy, tmp_path / "ok.npz", m, "qmdp")
    kb_old = ps.save(solvers.solve(other, "qmdp", solvers.Limits()).policy, tmp_path / "old.npz", other, "qmdp")
    solve = CountingSolve()
    got = ps.load_or_solve(m, solver="fib", time_limit_s=5, cache=tmp_path / "c", kb_policy=kb_ok, solve=solve)
    assert got.source == "kb" and got.solver == "qmdp" and solve.calls == []
    got = ps.load_or_solve(m, solver="qmdp", time_limit_s=5, cache=tmp_path / "c", kb_policy=kb_old, solve=solve)
    assert got.source == "solved" and solve.calls == ["qmdp"]


def test_a_corrupt_cache_file_is_solved_again_and_replaced(tmp_path):
    m = tiger_model()
    path = ps.cache_path(tmp_path, fingerprint(m), "qmdp")
    path.write_bytes(b"PK\x03\x04 not really")
    solve = CountingSolve()
    got = ps.load_or_solve(m, solver="qmdp", time_limit_s=5, cache=tmp_path, solve=solve)
    assert got.source == "solved" and solve.calls == ["qmdp"]
    assert ps.load_or_solve(m, solver="qmdp", time_limit_s=5, cache=tmp_path, solve=solve).source == "cache"
