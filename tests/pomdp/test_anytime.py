"""The stopping rule every solver shares (Stop) and the clock that applies it (Anytime)."""

from __future__ import annotations

import numpy as np
import pytest

from tests.conftest import tiger_model
from layers.pomdp import bounds, exact, hsvi, hybrid, mdp, pbvi, perseus, sarsop
from layers.pomdp.anytime import BOUND_PRECISION, SEARCH_PRECISION, Anytime, Stop


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"precision": 0.0}, r"stop: precision 0.0, expected a finite number > 0 or None"),
        ({"precision": float("nan")}, r"stop: precision nan, expected a finite number > 0"),
        ({"precision": -1}, r"stop: precision -1, expected a finite number > 0"),
        ({"time_limit_s": -1.0}, r"stop: time_limit_s -1.0, expected a number >= 0 or None"),
        ({"time_limit_s": float("nan")}, r"stop: time_limit_s nan, expected a number >= 0 or None"),
        ({"max_iterations": 0}, r"stop: max_iterations 0, expected an integer >= 1 or None"),
        ({"max_iterations": 2.5}, r"stop: max_iterations 2.5, expected an integer >= 1 or None"),
        ({"max_iterations": True}, r"stop: max_iterations True, expected an integer >= 1 or None"),
    ],
)
def test_bad_stops_are_refused_when_made(kwargs, message):
    with pytest.raises(ValueError, match=message):
        Stop(**kwargs)


def test_the_fields_left_none_take_the_solvers_defaults():
    clock = Anytime("t", Stop(), precision=SEARCH_PRECISION, max_iterations=7)
    assert (clock.precision, clock.max_iterations) == (1e-3, 7)
    clock = Anytime("t", Stop(precision=0.5, max_iterations=2), precision=SEARCH_PRECISION, max_iterations=7)
    assert (clock.precision, clock.max_iterations) == (0.5, 2)
    assert not clock.done(1) and clock.spent(2) and clock.done(2)
    assert Anytime("t", Stop(), precision=BOUND_PRECISION).max_iterations is None
    assert not Anytime("t", Stop(), precision=1.0).done(10**9)  # neither a cap nor a time limit


def test_the_time_limit_and_the_part_of_a_solve():
    seen = []
    clock = Anytime("t", Stop(0.0, 0.25, 3, progress=lambda *a, **kw: seen.append((a[:2], kw))), precision=1.0)
    assert clock.expired() and clock.done(0) and clock.remaining() == 0.0
    assert clock.deadline() == clock.start
    part = clock.part()
    assert part == Stop(0.0, 0.25)  # the same precision, the time left, no cap and no progress
    clock.report(4, 0.5, vectors=3)
    assert seen == [((4, 0.5), {"vectors": 3})]
    unlimited = Anytime("t", Stop(), precision=1.0)
    assert not unlimited.expired() and unlimited.remaining() is None and unlimited.deadline() is None


def test_every_solver_defaults_to_its_own_precision():
    m, rng = tiger_model(), np.random.default_rng(0)
    for solve in (pbvi.solve, perseus.solve, hsvi.solve, sarsop.solve, hybrid.solve):
        assert solve(m, Stop(max_iterations=1), rng=rng).policy.meta["precision"] == SEARCH_PRECISION
    for bound in (mdp.qmdp, bounds.fast_informed_bound, bounds.blind_policy):
        assert bound(m).meta["precision"] == BOUND_PRECISION
    assert exact.solve(m, Stop(max_iterations=1)).policy.meta["precision"] == BOUND_PRECISION


def test_exact_honours_an_iteration_cap():
    s = exact.solve(tiger_model(), Stop(max_iterations=3))
    assert s.policy.meta["iterations"] == 3 and not s.policy.meta["converged"] and s.lower <= 19.3711 <= s.upper


# What each solver gave on tiger with seed 3 before the stopping keywords became a Stop (commit
# 1396b43, old keywords: max_iterations=..., the default precision): lower, upper, vectors.
BEFORE = [
    (pbvi, {}, 20, (-15.532837321511717, 87.17999540134413, 57)),
    (perseus, {}, 20, (12.22055902170487, 87.17999540134413, 73)),
    (hsvi, {"sweep_share": 0, "upper_share": 0}, 10, (5.386256764164706, 41.46416829598118, 59)),
    (sarsop, {"sweep_share": 0, "upper_share": 0}, 10, (5.386256764164706, 41.46416829598118, 59)),
    (hybrid, {}, 10, (19.371368372525453, 19.37234502244742, 993)),
]


@pytest.mark.parametrize(("module", "options", "cap", "want"), BEFORE, ids=lambda v: getattr(v, "__name__", None))
def test_a_stop_gives_the_policies_the_keywords_gave(module, options, cap, want):
    s = module.solve(tiger_model(), Stop(max_iterations=cap), rng=np.random.default_rng(3), **options)
    assert (s.lower, s.upper) == pytest.approx(want[:2], abs=1e-12) and len(s.policy) == want[2]
    again = module.solve(tiger_model(), Stop(precision=1e-3, max_iterations=cap), rng=np.random.default_rng(3), **options)
    np.testing.assert_array_equal(again.policy.vectors, s.policy.vectors)  # the default, said aloud


def test_the_bounds_stop_where_the_keywords_did():  # (exact: test_exact's tiger test)
    m = tiger_model()
    assert bounds.fast_informed_bound(m).meta["iterations"] == 374  # 1396b43, default precision 1e-6
    assert bounds.blind_policy(m).meta["iterations"] == 418
