"""The default solver (hybrid): true bounds against the exact solver, one run per seed, the lower
bound being the written policy's own value, and the schedule giving Perseus its earned share."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tests.conftest import tiger_model
from layers.pomdp import exact, hybrid, solvers
from layers.pomdp.anytime import Anytime, Stop
from tests.pomdp.test_mdp import random_model


@pytest.fixture(scope="module")
def tiger_exact():
    return exact.solve(tiger_model(), Stop(precision=1e-2))


def test_hybrid_is_the_registered_default():
    assert solvers.DEFAULT == "hybrid" and "hybrid" in solvers.SOLVERS


def test_bounds_bracket_the_exact_value_on_tiger(tiger_exact):
    s = hybrid.solve(tiger_model(), Stop(precision=1e-3), rng=np.random.default_rng(0))
    assert tiger_exact.upper - tiger_exact.lower < 1e-2
    assert s.lower <= tiger_exact.upper + 1e-9 and s.upper >= tiger_exact.lower - 1e-9
    assert s.upper - s.lower < 1e-3 and s.lower == s.policy.value(tiger_model().initial)
    written = solvers.solve(tiger_model(), "hybrid", solvers.Limits(Stop(precision=1e-3)))
    assert written.lower == written.policy.value(tiger_model().initial) <= tiger_exact.upper + 1e-9
    assert written.upper >= tiger_exact.lower - 1e-9 and len(written.policy) <= 10


@settings(max_examples=5, deadline=None)
@given(seed=st.integers(0, 10_000), stopped=st.integers(1, 6))
def test_bounds_bracket_the_exact_value_when_stopped_early(seed, stopped):
    # a few trials only (the bounds must hold at every moment, not only at convergence)
    m = random_model(seed, 3, 2, 2, 0.7)
    ex = exact.solve(m, Stop(5.0, 1e-3))  # its bounds hold when stopped, too
    s = hybrid.solve(m, Stop(precision=1e-4, max_iterations=stopped), rng=np.random.default_rng(seed))
    assert s.lower <= ex.upper + 1e-9
    assert s.upper >= ex.lower - 1e-9
    assert s.lower == pytest.approx(s.policy.value(m.initial), abs=0)


def test_one_seed_gives_one_run_and_the_work_is_shared():
    m = random_model(11, 4, 3, 3, 0.9)
    a = hybrid.solve(m, Stop(precision=1e-3, max_iterations=3), rng=np.random.default_rng(5))
    b = hybrid.solve(m, Stop(precision=1e-3, max_iterations=3), rng=np.random.default_rng(5))
    np.testing.assert_array_equal(a.policy.vectors, b.policy.vectors)
    np.testing.assert_array_equal(a.policy.actions, b.policy.actions)
    assert (a.lower, a.upper) == (b.lower, b.upper)
    assert a.policy.meta["solver"] == "hybrid"


def test_perseus_runs_where_its_batched_backups_are_cheap_and_observations_many(benchmarks):
    from layers.pomdp import cassandra

    def made(m):
        return hybrid.Hybrid(m, Anytime("t", Stop(), precision=1e-3), rng=np.random.default_rng(0))

    hallway = made(cassandra.read(benchmarks / "Hallway.pomdp"))  # 60 states, 21 observations
    assert hallway.share() == 0.75 and not hallway.perseus_done and len(hallway.B) > 100
    assert hallway.shares[0] == 0.1
    rock = made(cassandra.read(benchmarks / "RockSample_4_4.pomdp"))  # 2 observations: trials alone
    assert rock.share() == 0.0 and rock.perseus_done and rock.shares[0] == 0.4
    s = hybrid.solve(cassandra.read(benchmarks / "Hallway.pomdp"), Stop(max_iterations=3), rng=np.random.default_rng(0))
    assert s.policy.meta["stages"] >= 1 and 0.3 < s.policy.meta["perseus_share"] < 0.95
