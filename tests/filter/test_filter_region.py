"""Region occupation (seed 001, eqs. 3-4): exact rectangle probabilities and their limits."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import integrate
from scipy.special import ndtr
from scipy.stats import multivariate_normal

from layers.filter.hmm import ImpossibleMeasurement
from layers.filter.region import (
    CovarianceError,
    OutsideRegions,
    RegionError,
    RegionMap,
    bvn_cdf,
    cell_probabilities,
    occupancy,
)

# three cells of two categories, and one unbounded cell
CELLS = {"table": [(0.0, 1.0, 0.0, 1.0), (1.0, 2.5, -0.5, 1.0)], "bar": [(-1.0, 0.0, 0.5, 2.0)]}

GAUSSIANS = [  # mean (x, y), covariance (2x2): uncorrelated, correlated both ways, near-singular
    ((0.5, 0.5), [[0.04, 0.0], [0.0, 0.09]]),
    ((1.0, 0.2), [[0.3, 0.12], [0.12, 0.2]]),
    ((-0.2, 0.9), [[0.5, -0.35], [-0.35, 0.4]]),
    ((1.4, 0.0), [[0.2, 0.19], [0.19, 0.2]]),      # rho = 0.95: the high-correlation branch
    ((0.3, 1.1), [[0.1, -0.097], [-0.097, 0.1]]),  # rho = -0.97
    ((0.0, 0.5), [[0.25, 0.0749], [0.0749, 0.25]]),  # rho ~ 0.3: branch boundary
]


def _dblquad(cell, mean, cov) -> float:
    (x1, x2, y1, y2), (mx, my) = cell, mean
    cov = np.asarray(cov)
    inv = np.linalg.inv(cov)
    norm = 1.0 / (2.0 * math.pi * math.sqrt(np.linalg.det(cov)))

    def pdf(y: float, x: float) -> float:
        dx, dy = x - mx, y - my
        return norm * math.exp(-0.5 * (inv[0, 0] * dx * dx + 2 * inv[0, 1] * dx * dy + inv[1, 1] * dy * dy))

    value, _ = integrate.dblquad(pdf, x1, x2, y1, y2, epsabs=1e-13, epsrel=1e-12)
    return value


@pytest.mark.parametrize("mean,cov", GAUSSIANS)
def test_rectangles_match_numerical_integration(mean, cov):
    m = RegionMap.from_regions(CELLS)
    got = cell_probabilities(m, np.array(mean), np.array(cov))
    expected = [_dblquad(c, mean, cov) for c in m.cells]
    np.testing.assert_allclose(got, expected, rtol=0, atol=1e-9)


@pytest.mark.parametrize("mean,cov", GAUSSIANS)
def test_rectangles_match_scipy_genz(mean, cov):
    m = RegionMap.from_regions(CELLS)
    mvn = multivariate_normal(mean, cov)
    expected = [mvn.cdf([c[1], c[3]], lower_limit=[c[0], c[2]]) for c in m.cells]
    np.testing.assert_allclose(cell_probabilities(m, np.array(mean), np.array(cov)), expected, atol=1e-7)


def _reference_bvn(h: float, k: float, r: float) -> float:
    """Φ2 by adaptive quadrature of Plackett's ∂Φ2/∂ρ = φ2 from the nearer end ρ = ±1."""
    def phi2(t: float) -> float:
        s2 = 1.0 - t * t
        return math.exp(-(h * h - 2 * t * h * k + k * k) / (2 * s2)) / (2 * math.pi * math.sqrt(s2))
    if r >= 0:
        return float(ndtr(min(h, k))) - integrate.quad(phi2, r, 1.0, epsabs=1e-15, limit=200)[0]
    return max(0.0, float(ndtr(h) + ndtr(k)) - 1.0) + integrate.quad(phi2, -1.0, r, epsabs=1e-15, limit=200)[0]


BRANCH_EDGES = [-0.9999, -0.95, -0.925, -0.9, -0.6, -0.1, 0.0, 0.29, 0.3, 0.74, 0.75, 0.924, 0.925, 0.99, 1 - 1e-9]


@pytest.mark.parametrize("r", BRANCH_EDGES)
def test_bivariate_cdf_on_every_branch(r):
    rng = np.random.default_rng(7)
    h = rng.uniform(-5, 5, 12)
    k = rng.uniform(-5, 5, 12)
    k[:3] = h[:3] + rng.normal(0, 0.01, 3)  # near the diagonal, where |rho| -> 1 is hardest
    got = bvn_cdf(h, k, r)
    np.testing.assert_allclose(got, [_reference_bvn(a, b, r) for a, b in zip(h, k)], rtol=0, atol=1e-10)


def test_bivariate_cdf_limits():
    h = np.array([-np.inf, 0.3, np.inf, 1.0, 50.0])
    k = np.array([0.5, np.inf, np.inf, -np.inf, -50.0])
    for r in (0.0, 0.5, -0.95, 0.99):
        np.testing.assert_allclose(bvn_cdf(h, k, r), [0.0, ndtr(0.3), 1.0, 0.0, 0.0], atol=1e-15)
    # independence, and the closed form Φ2(0, 0; ρ) = 1/4 + asin(ρ)/(2π)
    np.testing.assert_allclose(bvn_cdf(np.array([0.7]), np.array([-0.2]), 0.0), ndtr(0.7) * ndtr(-0.2))
    for r in (-0.99, -0.5, 0.2, 0.93, 0.999999):
        np.testing.assert_allclose(bvn_cdf(np.zeros(1), np.zeros(1), r), 0.25 + math.asin(r) / (2 * math.pi),
                                   rtol=0, atol=1e-14)


def _grid(x0: float, x1: float, y0: float, y1: float, n: int, cats: int) -> RegionMap:
    xs, ys = np.linspace(x0, x1, n + 1), np.linspace(y0, y1, n + 1)
    cells = [(xs[i], xs[i + 1], ys[j], ys[j + 1]) for i in range(n) for j in range(n)]
    of = np.arange(len(cells)) % cats
    return cells, of


@pytest.mark.parametrize("mean,cov", GAUSSIANS)
def test_partition_of_a_large_box_sums_to_one(mean, cov):
    cells, of = _grid(-10, 10, -10, 10, 5, 3)
    m = RegionMap(np.array(cells), of, ("a", "b", "c"), elsewhere=True)
    p = occupancy(m, np.array(mean), np.array(cov))
    assert p[-1] < 1e-15 and p.min() >= 0.0
    assert abs(p[:-1].sum() - 1.0) < 1e-12


def test_elsewhere_is_the_mass_of_the_complement():
    mean, cov = np.array([0.8, 0.4, 1.0]), np.array([[0.3, 0.1, 0.05], [0.1, 0.2, 0.0], [0.05, 0.0, 0.3]])
    m = RegionMap.from_regions(CELLS)
    p = occupancy(m, mean, cov)
    assert m.names == ("table", "bar", "elsewhere") and p.shape == (3,)
    # the complement of the three cells, tiled by unbounded cells
    inf = np.inf
    complement = RegionMap.from_regions({"rest": [
        (-inf, -1.0, -inf, inf), (2.5, inf, -inf, inf), (-1.0, 2.5, 2.0, inf), (-1.0, 2.5, -inf, -0.5),
        (-1.0, 0.0, -0.5, 0.5), (0.0, 1.0, 1.0, 2.0), (0.0, 1.0, -0.5, 0.0), (1.0, 2.5, 1.0, 2.0)]},
        elsewhere=True)
    q = occupancy(complement, mean, cov)
    # the complement's inside is the map's elsewhere, and the other way round
    np.testing.assert_allclose(q, [p[2], p[0] + p[1]], rtol=0, atol=1e-13)
    np.testing.assert_allclose(p.sum(), 1.0, atol=1e-15)


def test_renormalised_map_and_nothing_inside():
    m = RegionMap.from_regions(CELLS, elsewhere=False)
    mean, cov = np.array([0.5, 0.5]), np.diag([0.5, 0.5])
    with_elsewhere = occupancy(RegionMap.from_regions(CELLS), mean, cov)
    np.testing.assert_allclose(occupancy(m, mean, cov), with_elsewhere[:2] / with_elsewhere[:2].sum())
    with pytest.raises(OutsideRegions, match=r"position mass lies inside the region cells .* no 'elsewhere'"):
        occupancy(m, np.array([40.0, 40.0]), np.diag([0.01, 0.01]))
    assert issubclass(OutsideRegions, ImpossibleMeasurement)


def test_zero_variance_in_one_axis_is_the_limit_of_a_tiny_one():
    m = RegionMap.from_regions(CELLS)
    mean = np.array([0.4, 0.7])
    exact = cell_probabilities(m, mean, np.array([[0.0, 0.0], [0.0, 0.3]]))
    near = cell_probabilities(m, mean, np.array([[1e-14, 0.0], [0.0, 0.3]]))
    np.testing.assert_allclose(exact, near, atol=1e-9)
    # x = 0.4 lies in cell 0 only: its probability is the 1-D normal mass of y in [0, 1]
    sy = math.sqrt(0.3)
    np.testing.assert_allclose(exact, [ndtr(0.3 / sy) - ndtr(-0.7 / sy), 0.0, 0.0], atol=1e-15)
    flipped = cell_probabilities(m, mean[::-1].copy(), np.array([[0.3, 0.0], [0.0, 0.0]]))
    assert np.isfinite(flipped).all()


def test_point_mass_and_the_edge_convention():
    m = RegionMap.from_regions(CELLS)
    zero = np.zeros((3, 3))
    np.testing.assert_array_equal(occupancy(m, np.array([0.5, 0.5, 0.0]), zero), [1.0, 0.0, 0.0])
    np.testing.assert_array_equal(occupancy(m, np.array([9.0, 9.0, 0.0]), zero), [0.0, 0.0, 1.0])
    # on the edge x = 0 between 'table' cell 0 and 'bar': half each (the limit of a shrinking Gaussian)
    np.testing.assert_array_equal(occupancy(m, np.array([0.0, 0.75, 0.0]), zero), [0.5, 0.5, 0.0])
    near = occupancy(m, np.array([0.0, 0.75]), np.diag([1e-16, 1e-16]))
    np.testing.assert_allclose(near, [0.5, 0.5, 0.0], atol=1e-12)
    # on the corner (1, 1) of two 'table' cells, outside elsewhere: a quarter per quadrant
    np.testing.assert_array_equal(occupancy(m, np.array([1.0, 1.0, 0.0]), zero), [0.5, 0.0, 0.5])


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_perfect_correlation_is_a_line(sign):
    m = RegionMap.from_regions(CELLS)
    mean = np.array([0.6, 0.5])
    cov = np.array([[0.2, sign * 0.1], [sign * 0.1, 0.05]])  # sx = 2 sy, |rho| = 1
    exact = cell_probabilities(m, mean, cov)
    near = cell_probabilities(m, mean, cov * [[1.0, 1 - 1e-13], [1 - 1e-13, 1.0]])
    np.testing.assert_allclose(exact, near, atol=2e-6)
    # by hand, cell 0 = [0, 1] x [0, 1]: x = 0.6 + sx z in [0, 1] and y = 0.5 ± sy z in [0, 1]
    sx, sy = math.sqrt(0.2), math.sqrt(0.05)
    zx = np.array([-0.6, 0.4]) / sx
    zy = np.array([-0.5, 0.5]) / sy
    lo, hi = max(zx[0], zy[0]), min(zx[1], zy[1])  # zy is symmetric, so the sign does not matter here
    np.testing.assert_allclose(exact[0], ndtr(hi) - ndtr(lo), atol=1e-15)
    assert abs(occupancy(m, mean, cov).sum() - 1.0) < 1e-15


def test_map_validation_messages():
    with pytest.raises(RegionError, match=r"cells 0 \('a'\) and 1 \('b'\) overlap on x \[0.5, 1\], y \[0, 1\]"):
        RegionMap.from_regions({"a": [(0, 1, 0, 1)], "b": [(0.5, 2, 0, 1)]})
    with pytest.raises(RegionError, match=r"cell 1 of 'a' is \[1.0, 1.0, 0.0, 1.0\], expected xmin < xmax"):
        RegionMap.from_regions({"a": [(2, 3, 0, 1), (1, 1, 0, 1)]})
    with pytest.raises(RegionError, match=r"category 'b' has no cell"):
        RegionMap.from_regions({"a": [(0, 1, 0, 1)], "b": []})
    with pytest.raises(RegionError, match=r"'elsewhere' is reserved"):
        RegionMap.from_regions({"elsewhere": [(0, 1, 0, 1)]})
    with pytest.raises(RegionError, match=r"category index 3, expected 0..0"):
        RegionMap(np.array([[0.0, 1, 0, 1]]), np.array([3]), ("a",))
    with pytest.raises(RegionError, match=r"shape \(1, 3\), expected \(K, 4\)"):
        RegionMap(np.array([[0.0, 1, 0]]), np.array([0]), ("a",))
    RegionMap.from_regions({"a": [(0, 1, 0, 1)], "b": [(1, 2, 0, 1)]})  # a shared edge is fine


def test_gaussian_validation_messages():
    m = RegionMap.from_regions(CELLS)
    with pytest.raises(CovarianceError, match=r"expected \(3,\) and \(3, 3\)"):
        occupancy(m, np.zeros(3), np.eye(2))
    with pytest.raises(CovarianceError, match=r"variances \(-0.1, 1\) must not be negative"):
        occupancy(m, np.zeros(2), np.diag([-0.1, 1.0]))
    with pytest.raises(CovarianceError, match=r"not positive semi-definite"):
        occupancy(m, np.zeros(2), np.array([[1.0, 2.0], [2.0, 1.0]]))
    with pytest.raises(CovarianceError, match=r"not symmetric"):
        occupancy(m, np.zeros(2), np.array([[1.0, 0.5], [0.2, 1.0]]))
    with pytest.raises(CovarianceError, match=r"not finite"):
        occupancy(m, np.array([np.nan, 0.0]), np.eye(2))


@settings(max_examples=150, deadline=None)
@given(
    mx=st.floats(-5, 5), my=st.floats(-5, 5),
    sx=st.one_of(st.just(0.0), st.floats(1e-6, 5)), sy=st.one_of(st.just(0.0), st.floats(1e-6, 5)),
    rho=st.one_of(st.sampled_from([-1.0, 1.0, 0.0]), st.floats(-1, 1)),
    elsewhere=st.booleans(),
)
def test_occupancy_is_always_a_distribution(mx, my, sx, sy, rho, elsewhere):
    m = RegionMap.from_regions({"a": [(-3, 0, -3, 3), (0, 3, 1, 3)], "b": [(0, 3, -3, 1)]}, elsewhere=elsewhere)
    cov = np.array([[sx * sx, rho * sx * sy], [rho * sx * sy, sy * sy]])
    try:
        p = occupancy(m, np.array([mx, my]), cov)
    except OutsideRegions:
        assert not elsewhere
        return
    assert p.shape == (len(m.names),) and np.isfinite(p).all() and (p >= 0).all()
    assert abs(p.sum() - 1.0) < 1e-12


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_correlation_tending_to_one_converges_to_the_line(sign):
    # the line passes exactly through the corner (1, 1) shared by three cells: the hardest case
    m = RegionMap.from_regions({"a": [(0, 1, 0, 1), (1, 2.5, -0.5, 1)], "b": [(-1, 0, 0.5, 2)],
                                "c": [(1, 2.5, 1, 2)]})
    mean = np.array([1.0, 1.0])
    line = np.array([[0.2, sign * 0.1], [sign * 0.1, 0.05]])
    exact = cell_probabilities(m, mean, line)
    if sign > 0:  # x = 1 + sx z, y = 1 + sy z: z in [-1/sx, 0] for cell 0, [0, 1.5/sx] for 'c'
        sx = math.sqrt(0.2)
        np.testing.assert_allclose(exact, [0.5 - ndtr(-1 / sx), 0, 0, ndtr(1.5 / sx) - 0.5], atol=1e-15)
    for eps in (1e-4, 1e-8, 1e-12):
        a = math.sqrt(2 * eps)  # sqrt(1 - rho^2) for rho = 1 - eps
        gap = np.abs(cell_probabilities(m, mean, line * [[1, 1 - eps], [1 - eps, 1]]) - exact).max()
        assert 0.05 * a < gap < a  # the exact rate O(sqrt(1 - rho^2)), neither faster nor slower
