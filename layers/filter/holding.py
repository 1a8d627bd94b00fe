"""Holding: is the cup in the gripper? A two-category Bayes filter.

Categories ``(held, empty)`` (names configurable). The distribution ``f = (f_held, f_empty)``
moves with three kinds of input:

- time (:func:`predict`, once per filter tick): the cup may slip,
  ``T = [[1 - slip, slip], [pickup, 1 - pickup]]`` (row: from, column: to). ``pickup`` is a
  small floor, so that evidence can always move the filter;
- the force-torque wrench (:func:`update_wrench`): the gravity load ``L = -f_z - tare`` in
  newtons, for a wrench in a gravity-aligned wrist frame with ``z`` up, tare-compensated so
  that an empty gripper reads ``L ≈ 0``. ``L ~ N(m g, σ²)`` when held, ``N(0, σ²)`` when empty;
- a skill outcome (:func:`update_skill`): a grasp attempt first makes an empty gripper
  hold the cup with prior probability ``attempt_success`` (a place attempt releases a held
  cup likewise), then the reported outcome is evidence with
  ``P(report 'succeeded' | the attempt's goal holds) = reliability`` and ``1 - reliability``
  otherwise.

Likelihoods are combined in logs and normalised with the maximum subtracted, so a measurement
far from both hypotheses still gives a distribution (never NaN, never all zero).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np

from layers.filter.hmm import ImpossibleMeasurement

log = logging.getLogger(__name__)

ATTEMPTS = ("grasp", "place")
"""The two kinds of attempt whose outcome is evidence: a grasp aims at held, a place at empty.
Which of a scenario's programs attempt which, the kb says (``[holding]`` ``grasp``, ``place``)."""


class HoldingError(ValueError):
    """A holding model or input is malformed; the message names the field."""


@dataclass(frozen=True)
class HoldingModel:
    """Parameters of the holding filter (SI units), validated once."""

    cup_mass_kg: float  # the mass of what is held: the scenario's (kb [holding]), no default
    force_sigma_n: float = 0.5
    tare_n: float = 0.0
    gravity_mps2: float = 9.81
    slip: float = 1e-3
    pickup: float = 1e-4
    attempt_success: float = 0.5
    reliability: float = 0.9
    categories: tuple[str, str] = ("held", "empty")

    def __post_init__(self) -> None:
        for name in ("cup_mass_kg", "force_sigma_n", "gravity_mps2"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0.0):
                raise HoldingError(f"holding: {name} = {v}, expected a finite number > 0")
        if not math.isfinite(self.tare_n):
            raise HoldingError(f"holding: tare_n = {self.tare_n}, expected a finite number")
        for name in ("slip", "pickup", "attempt_success"):
            v = getattr(self, name)
            if not 0.0 <= v <= 1.0:
                raise HoldingError(f"holding: {name} = {v}, expected a probability in [0, 1]")
        if not 0.5 < self.reliability <= 1.0:
            raise HoldingError(f"holding: reliability = {self.reliability}, expected (0.5, 1] "
                               "(a report no better than chance is no evidence)")
        if len(self.categories) != 2 or self.categories[0] == self.categories[1]:
            raise HoldingError(f"holding: categories {self.categories}, expected two distinct names")

    @property
    def T(self) -> np.ndarray:
        """Per-tick transition ``T[s, s']`` over ``(held, empty)``."""
        return np.array([[1.0 - self.slip, self.slip], [self.pickup, 1.0 - self.pickup]])

    @property
    def initial(self) -> np.ndarray:
        """The gripper starts empty (up to the pickup floor)."""
        return np.array([self.pickup, 1.0 - self.pickup])


def _posterior(f: np.ndarray, log_likelihood: tuple[float, float]) -> np.ndarray:
    """Bayes' rule on two categories in logs (``log 0 = -inf`` is allowed, NaN never)."""
    lp = [math.log(p) + ll if p > 0.0 else -math.inf for p, ll in zip((float(f[0]), float(f[1])), log_likelihood)]
    top = max(lp)
    if not top > -math.inf:  # every category has zero prior or zero likelihood
        raise ImpossibleMeasurement("holding", "the measurement has likelihood 0 for every category "
                                    "the distribution allows")
    held, empty = math.exp(lp[0] - top), math.exp(lp[1] - top)
    total = held + empty
    return np.array([held / total, empty / total])


def predict(m: HoldingModel, f: np.ndarray) -> np.ndarray:
    """One tick: ``f'(s') = Σ_s T[s, s'] f(s)``."""
    held = float(f[0])
    to_empty = held * m.slip
    to_held = (1.0 - held) * m.pickup
    held = held - to_empty + to_held
    return np.array([held, 1.0 - held])


def load_n(m: HoldingModel, wrench: np.ndarray) -> float:
    """The gravity load ``-f_z - tare`` of a wrench ``(fx, fy, fz[, tx, ty, tz])``, checked."""
    w = np.asarray(wrench, dtype=float)
    if w.shape not in ((3,), (6,)) or not np.isfinite(w).all():
        raise HoldingError(f"holding: wrench has shape {w.shape} (or is not finite), expected "
                           "6 finite numbers fx, fy, fz, tx, ty, tz")
    return -float(w[2]) - m.tare_n


def update_wrench(m: HoldingModel, f: np.ndarray, wrench: np.ndarray) -> np.ndarray:
    """Bayes' rule with the Gaussian load likelihoods (held: mean m g; empty: mean 0)."""
    load = load_n(m, wrench)
    weight = m.cup_mass_kg * m.gravity_mps2
    inv = 0.5 / (m.force_sigma_n * m.force_sigma_n)
    return _posterior(f, (-(load - weight) ** 2 * inv, -load * load * inv))


def update_skill(m: HoldingModel, f: np.ndarray, skill: str, succeeded: bool) -> np.ndarray:
    """A grasp or place attempt and its reported outcome (see the module docstring)."""
    if skill not in ATTEMPTS:
        raise HoldingError(f"holding: skill '{skill}', expected one of {ATTEMPTS}")
    held = float(f[0])
    q = m.attempt_success
    if skill == "grasp":
        held = held + (1.0 - held) * q
        goal = 0  # the grasp's goal is 'held'
    else:
        held = held * (1.0 - q)
        goal = 1
    r = m.reliability
    agrees = (math.log(r), math.log(1.0 - r) if r < 1.0 else -math.inf)
    hit, miss = agrees if succeeded else agrees[::-1]
    return _posterior(np.array([held, 1.0 - held]), (hit, miss) if goal == 0 else (miss, hit))
