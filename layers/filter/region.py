"""Region occupation: the probability that the robot stands in each location category.

Seed 001, section IV.B.1. The self-localisation delivers a trivariate Gaussian over
``(x, y, yaw)``; the orientation is neglected, so the filter keeps the bivariate marginal
``N(mu_pos, Sigma_pos)`` (the first two entries of the mean and the top-left 2x2 block of the
covariance) and integrates it over every rectangle cell ``r_i`` of every category ``c_j``:

    p(r_i) = ∫_{x1}^{x2} ∫_{y1}^{y2} N(x, y; mu_pos, Sigma_pos) dx dy          (eq. 3)
    p(c_j) = Σ_{r_i ∈ c_j} p(r_i)                                            (eq. 4)

Each rectangle probability is an inclusion-exclusion of four values of the bivariate
standard normal CDF ``Φ2(h, k; ρ)``, evaluated here for all corners at once with the
Gauss-Legendre method of Drezner & Wesolowsky as refined by Genz (2004), see :func:`bvn_cdf`.

Degenerate Gaussians (a zero variance, or ``|ρ| = 1``) are given the value of their limit:

- ``|ρ| = 1`` with both variances positive: the mass lies on a line; the probability of a
  cell is the 1-D normal measure of the segment of that line inside the cell (exact);
- one variance zero: the mass lies on an axis-parallel line; the other coordinate is an
  exact 1-D normal, the degenerate one an indicator;
- both zero: a point mass, an indicator.

Boundary convention: an indicator uses the half-maximum Heaviside step ``H(0) = 1/2``, the
limit of ``Φ(z / σ)`` as ``σ → 0``. Mass exactly on an edge shared by two cells is therefore
split equally between them (and a point on a corner gives 1/4 to each of the four cells,
the limit for independent coordinates), so the cells of a partition still sum to one.
Cells may be unbounded (``±inf`` limits). Cells must not overlap (a shared edge is fine):
overlapping cells would count the same mass twice and the result would not be a distribution.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from typing import Mapping, Sequence

import numpy as np
from scipy.special import log_ndtr, ndtr

from layers.filter.hmm import ImpossibleMeasurement

log = logging.getLogger(__name__)

ELSEWHERE = "elsewhere"
#: below this total mass inside the cells, renormalising (``elsewhere=False``) is refused
MIN_INSIDE = 1e-9
#: relative tolerance on the Cauchy-Schwarz bound cov_xy^2 <= var_x var_y and on symmetry
PSD_TOLERANCE = 1e-9
#: standardised limits beyond this are the same as infinite (Φ(-40) underflows to 0)
_CLIP = 40.0
_TWO_PI = 2.0 * math.pi
_SQRT_TWO_PI = math.sqrt(_TWO_PI)
_GAUSS_LEGENDRE = {n: np.polynomial.legendre.leggauss(n) for n in (6, 12, 20)}
# corners of a cell (xmin, xmax, ymin, ymax) as columns of the (K, 4) cell array and the sign
# of each corner in P(rect) = F(x2, y2) - F(x1, y2) - F(x2, y1) + F(x1, y1)
_CORNER_X = np.array([1, 0, 1, 0])
_CORNER_Y = np.array([3, 3, 2, 2])
_CORNER_SIGN = np.array([1.0, -1.0, -1.0, 1.0])


class RegionError(ValueError):
    """A region map is malformed; the message names the cell and the category."""


class CovarianceError(ValueError):
    """A localisation Gaussian is malformed (shape, NaN, negative variance, not PSD)."""


class OutsideRegions(ImpossibleMeasurement):
    """The robot is outside every cell and the map has no ``elsewhere`` category."""

    def __init__(self, inside: float) -> None:
        super().__init__(
            "location",
            f"only {inside:.3g} of the position mass lies inside the region cells "
            f"(less than {MIN_INSIDE:g}) and the map has no '{ELSEWHERE}' category to hold the rest",
        )
        self.inside = inside


# --------------------------------------------------------------------------- bivariate normal


def bvn_cdf(h: np.ndarray, k: np.ndarray, rho: float) -> np.ndarray:
    """Φ2(h, k; ρ) = P(X ≤ h, Y ≤ k) for standard normals with correlation ``|ρ| < 1``.

    Plackett's identity ``∂Φ2/∂ρ = φ2`` gives, with ``t = sin θ``,

        Φ2(h, k; ρ) = Φ(h) Φ(k) + 1/(2π) ∫_0^{asin ρ} exp(-(h² - 2hk sin θ + k²) / (2 cos² θ)) dθ,

    integrated by Gauss-Legendre with 6, 12 or 20 points for ``|ρ|`` below 0.3, 0.75, 0.925
    (Drezner & Wesolowsky 1990; Genz 2004). For ``|ρ| ≥ 0.925`` the integrand peaks near
    ``ρ = ±1``; :func:`_bvn_high` integrates from ``ρ`` to 1 instead. ``h`` and ``k`` are arrays
    of the same shape (``±inf`` allowed); ``ρ`` is one number for all of them.
    """
    h = np.maximum(np.minimum(np.asarray(h, dtype=float), _CLIP), -_CLIP)
    k = np.maximum(np.minimum(np.asarray(k, dtype=float), _CLIP), -_CLIP)
    return np.minimum(np.maximum(_bvn(h, k, float(rho)), 0.0), 1.0)


def _bvn(h: np.ndarray, k: np.ndarray, rho: float) -> np.ndarray:
    """:func:`bvn_cdf` on limits already clipped to ±40, unclipped output (±1e-16)."""
    if abs(rho) >= 0.925:
        return _bvn_high(h, k, rho)
    n = 6 if abs(rho) < 0.3 else 12 if abs(rho) < 0.75 else 20
    x, w = _GAUSS_LEGENDRE[n]
    half = 0.5 * math.asin(rho)
    sin_t = np.sin(half * (1.0 + x))
    inv_cos2 = 1.0 / (1.0 - sin_t * sin_t)
    hk = (h * k)[..., None]
    hs = (0.5 * (h * h + k * k))[..., None]
    return ndtr(h) * ndtr(k) + np.exp(hk * (sin_t * inv_cos2) - hs * inv_cos2) @ (w * (half / _TWO_PI))


def _bvn_high(h: np.ndarray, k: np.ndarray, rho: float) -> np.ndarray:
    """Φ2 for ``0.925 ≤ |ρ| < 1`` (h, k already clipped).

    For ``ρ > 0``, ``Φ2(h, k; ρ) = Φ(min(h, k)) - ∫_ρ^1 φ2(h, k; t) dt``. Substituting
    ``x = √(1 - t²)`` (so ``t = √(1 - x²)``, ``a = √(1 - ρ²)``) gives

        ∫_ρ^1 φ2 dt = e^{-hk/2}/(2π) ∫_0^a e^{-(h-k)²/(2x²)} g(x) dx,
        g(x) = exp(-hk (1 - t) / (2 (1 + t))) / t = 1 + c x² + c d x⁴ + O(x⁶),

    with ``c = (4 - hk)/8`` and ``d = (12 - hk)/16``. The three leading terms are integrated
    in closed form (``J_n = ∫_0^a x^n e^{-b²/(2x²)} dx`` with ``J_0 = a e_a - b √(2π) Φ(-b/a)``,
    ``J_n = (a^{n+1} e_a - b² J_{n-2}) / (n + 1)``, ``e_a = e^{-b²/(2a²)}``, ``b = |h - k|``) and
    the smooth remainder by 20-point Gauss-Legendre. ``ρ < 0`` reduces to ``ρ > 0`` by
    ``Φ2(h, k; ρ) = Φ(h) - Φ2(h, -k; -ρ)``. All exponentials are combined before they are
    taken, so that nothing overflows for limits up to ±40.
    """
    if rho < 0.0:
        return ndtr(h) - _bvn_high(h, -k, -rho)
    a2 = (1.0 - rho) * (1.0 + rho)
    a = math.sqrt(a2)
    hk = h * k
    b2 = (h - k) ** 2
    b = np.sqrt(b2)
    c = (4.0 - hk) * 0.125
    cd = c * (12.0 - hk) * 0.0625
    # every J_n is carried scaled by e^{-hk/2}, combined inside the exponentials:
    # e^{-hk/2} alone overflows for hk < -1420, the products never do (-hk <= b²/4)
    e_a = np.exp(-0.5 * hk - b2 / (2.0 * a2))
    tail = b * np.exp(log_ndtr(-b / a) - 0.5 * hk) * _SQRT_TWO_PI
    j0 = a * e_a - tail
    j2 = (a**3 * e_a - b2 * j0) / 3.0
    j4 = (a**5 * e_a - b2 * j2) / 5.0
    closed = j0 + c * j2 + cd * j4
    # remainder ∫ e^{-hk/2} e^{-b²/(2x²)} (g - 1 - c x² - c d x⁴) dx; quadrature is linear, so
    # the g part and the polynomial part are summed separately
    x, w = _GAUSS_LEGENDRE[20]
    xs = 0.5 * a * (1.0 + x)
    u = xs * xs
    t = np.sqrt(1.0 - u)
    wa = 0.5 * a * w
    q = b2[..., None] * (-0.5 / u)
    hk_ = hk[..., None]
    full = np.exp(q - hk_ * (1.0 / (1.0 + t))) @ (wa / t)  # e^{-hk/2} g = e^{-hk/(1+t)}/t
    scaled = np.exp(q - 0.5 * hk_)
    wu = wa * u
    remainder = full - (scaled @ wa + c * (scaled @ wu) + cd * (scaled @ (wu * u)))
    return ndtr(np.minimum(h, k)) - (closed + remainder) / _TWO_PI


# --------------------------------------------------------------------------- region map


@dataclass(frozen=True, eq=False)
class RegionMap:
    """Rectangle cells grouped into location categories (eq. 4), validated once.

    ``cells[i] = (xmin, xmax, ymin, ymax)`` in metres, ``min < max`` (``±inf`` allowed);
    ``category_of_cell[i]`` indexes ``categories``. With ``elsewhere=True`` the output has one
    more entry, :data:`ELSEWHERE`, holding the mass outside every cell; otherwise the output
    is renormalised over the categories (and :class:`OutsideRegions` is raised when less than
    :data:`MIN_INSIDE` of the mass is inside).
    """

    cells: np.ndarray
    category_of_cell: np.ndarray
    categories: tuple[str, ...]
    elsewhere: bool = True
    _corner_x: np.ndarray = field(init=False, repr=False)
    _corner_y: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        cats = tuple(str(c) for c in self.categories)
        if not cats:
            raise RegionError("regions: at least one category is needed")
        for i, c in enumerate(cats):
            if c in cats[:i]:
                raise RegionError(f"regions: category '{c}' appears twice")
        if self.elsewhere and ELSEWHERE in cats:
            raise RegionError(f"regions: '{ELSEWHERE}' is reserved for the mass outside every cell")
        cells = np.array(self.cells, dtype=float)
        if cells.ndim != 2 or cells.shape[1] != 4 or cells.shape[0] == 0:
            raise RegionError(f"regions: cells have shape {cells.shape}, expected (K, 4) with K >= 1 "
                              "rows of xmin, xmax, ymin, ymax")
        of = np.array(self.category_of_cell)
        if of.shape != (cells.shape[0],) or not np.issubdtype(of.dtype, np.integer):
            raise RegionError(f"regions: category_of_cell has shape {of.shape} and dtype {of.dtype}, "
                              f"expected ({cells.shape[0]},) integers")
        for i, (row, c) in enumerate(zip(cells, of)):
            if not 0 <= c < len(cats):
                raise RegionError(f"regions: cell {i} has category index {c}, expected 0..{len(cats) - 1}")
            if np.isnan(row).any() or not (row[0] < row[1] and row[2] < row[3]):
                raise RegionError(f"regions: cell {i} of '{cats[c]}' is {row.tolist()}, "
                                  "expected xmin < xmax and ymin < ymax")
        empty = [c for j, c in enumerate(cats) if not (of == j).any()]
        if empty:
            raise RegionError(f"regions: category '{empty[0]}' has no cell")
        _refuse_overlaps(cells, of, cats)
        cells.setflags(write=False)
        of = of.astype(np.intp)
        of.setflags(write=False)
        object.__setattr__(self, "cells", cells)
        object.__setattr__(self, "category_of_cell", of)
        object.__setattr__(self, "categories", cats)
        # the 4 corners of every cell, flattened cell by cell in _CORNER_SIGN order
        object.__setattr__(self, "_corner_x", np.ascontiguousarray(cells[:, _CORNER_X].ravel()))
        object.__setattr__(self, "_corner_y", np.ascontiguousarray(cells[:, _CORNER_Y].ravel()))

    @classmethod
    def from_regions(cls, regions: Mapping[str, Sequence[Sequence[float]]], elsewhere: bool = True) -> RegionMap:
        """Build from ``{category: [(xmin, xmax, ymin, ymax), ...]}`` in mapping order."""
        cats = tuple(regions)
        cells = [cell for c in cats for cell in regions[c]]
        of = [j for j, c in enumerate(cats) for _ in regions[c]]
        return cls(np.array(cells, dtype=float).reshape(-1, 4), np.array(of, dtype=np.intp), cats, elsewhere)

    @property
    def names(self) -> tuple[str, ...]:
        """The output categories: ``categories``, then :data:`ELSEWHERE` if the map has it."""
        return self.categories + ((ELSEWHERE,) if self.elsewhere else ())


def _refuse_overlaps(cells: np.ndarray, of: np.ndarray, cats: tuple[str, ...]) -> None:
    lo_x = np.maximum(cells[:, None, 0], cells[None, :, 0])
    hi_x = np.minimum(cells[:, None, 1], cells[None, :, 1])
    lo_y = np.maximum(cells[:, None, 2], cells[None, :, 2])
    hi_y = np.minimum(cells[:, None, 3], cells[None, :, 3])
    overlap = np.triu((lo_x < hi_x) & (lo_y < hi_y), k=1)
    if overlap.any():
        i, j = (int(v) for v in np.argwhere(overlap)[0])
        raise RegionError(
            f"regions: cells {i} ('{cats[of[i]]}') and {j} ('{cats[of[j]]}') overlap on "
            f"x [{lo_x[i, j]:g}, {hi_x[i, j]:g}], y [{lo_y[i, j]:g}, {hi_y[i, j]:g}]; "
            "cells must not overlap (a shared edge is fine)")


# --------------------------------------------------------------------------- occupancy


def marginal_xy(mean: np.ndarray, cov: np.ndarray) -> tuple[float, float, float, float, float]:
    """``(mx, my, var_x, var_y, cov_xy)`` of a (x, y[, yaw]) Gaussian, checked."""
    mean = np.asarray(mean, dtype=float)
    cov = np.asarray(cov, dtype=float)
    if mean.shape not in ((2,), (3,)) or cov.shape != (mean.shape[0],) * 2:
        raise CovarianceError(f"localisation: mean shape {mean.shape} and covariance shape {cov.shape}, "
                              "expected (3,) and (3, 3) (x, y, yaw) or (2,) and (2, 2)")
    mx, my = float(mean[0]), float(mean[1])
    vx, vy, cxy, cyx = float(cov[0, 0]), float(cov[1, 1]), float(cov[0, 1]), float(cov[1, 0])
    if not all(map(math.isfinite, (mx, my, vx, vy, cxy, cyx))):
        raise CovarianceError("localisation: mean or covariance (x, y block) is not finite")
    if vx < 0.0 or vy < 0.0:
        raise CovarianceError(f"localisation: variances ({vx:g}, {vy:g}) must not be negative")
    scale = max(vx, vy, abs(cxy), 1e-300)
    if abs(cxy - cyx) > PSD_TOLERANCE * scale:
        raise CovarianceError(f"localisation: covariance is not symmetric (xy {cxy:g}, yx {cyx:g})")
    if cxy * cxy > vx * vy * (1.0 + PSD_TOLERANCE) + (PSD_TOLERANCE * scale) ** 2:
        raise CovarianceError(f"localisation: covariance is not positive semi-definite "
                              f"(cov_xy² = {cxy * cxy:g} > var_x var_y = {vx * vy:g})")
    return mx, my, vx, vy, 0.5 * (cxy + cyx)


def cell_probabilities(m: RegionMap, mean: np.ndarray, cov: np.ndarray) -> np.ndarray:
    """Eq. 3 for every cell: ``(K,)`` probabilities (not summed per category)."""
    mx, my, vx, vy, cxy = marginal_xy(mean, cov)
    cells = m.cells
    sx, sy = math.sqrt(vx), math.sqrt(vy)
    if sx == 0.0 or sy == 0.0:
        return _axis_factor(cells[:, 0:2], mx, sx) * _axis_factor(cells[:, 2:4], my, sy)
    scale = sx * sy
    rho = min(1.0, max(-1.0, cxy / scale)) if scale > 0.0 else 0.0  # both ~1e-160: a point, rho moot
    if abs(rho) == 1.0:
        # the mass lies on x = mx + sx z, y = my + rho sy z with z ~ N(0, 1)
        zx = (cells[:, 0:2] - mx) / sx
        zy = (cells[:, 2:4] - my) / sy
        zy = zy if rho > 0.0 else -zy[:, ::-1]
        lo = np.maximum(zx[:, 0], zy[:, 0])
        hi = np.minimum(zx[:, 1], zy[:, 1])
        return np.where(hi > lo, ndtr(hi) - ndtr(lo), 0.0)
    h = np.maximum(np.minimum((m._corner_x - mx) / sx, _CLIP), -_CLIP)
    k = np.maximum(np.minimum((m._corner_y - my) / sy, _CLIP), -_CLIP)
    return np.maximum(_bvn(h, k, rho).reshape(-1, 4) @ _CORNER_SIGN, 0.0)


def _axis_factor(limits: np.ndarray, mu: float, sigma: float) -> np.ndarray:
    """P(lo < v < hi) per row of ``limits`` for v ~ N(mu, sigma²), a step when sigma = 0."""
    if sigma == 0.0:
        step = np.heaviside(limits - mu, 0.5)
        return step[:, 1] - step[:, 0]
    cdf = ndtr((limits - mu) / sigma)
    return cdf[:, 1] - cdf[:, 0]


def occupancy(m: RegionMap, mean: np.ndarray, cov: np.ndarray) -> np.ndarray:
    """Eqs. 3-4: ``p(c_j)`` for each of ``m.names`` from the robot's Gaussian.

    ``mean`` is ``(x, y, yaw)`` or ``(x, y)``; ``cov`` the matching 3x3 or 2x2 covariance, of
    which only the (x, y) block is used.
    """
    p = np.bincount(m.category_of_cell, weights=cell_probabilities(m, mean, cov),
                    minlength=len(m.categories))
    inside = float(p.sum())
    if m.elsewhere:
        if inside > 1.0:  # rounding of a partition of the plane
            return p / inside
        return np.append(p, 1.0 - inside)
    if not inside >= MIN_INSIDE:
        raise OutsideRegions(inside)
    return p / inside
