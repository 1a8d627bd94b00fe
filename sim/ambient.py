"""Slowly varying conditions: background noise (speech) and occlusion (activity) in [0, 1].

Each is an Ornstein-Uhlenbeck process sampled exactly at step ``dt``::

    x' = mu + (x - mu) e^(-theta dt) + sigma sqrt((1 - e^(-2 theta dt)) / (2 theta)) eps

clipped to [0, 1]; ``theta`` is the reversion rate (1/s), so the correlation time is 1/theta.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class OrnsteinUhlenbeck:
    mu: float = 0.3
    theta: float = 1.0 / 30.0
    sigma: float = 0.08

    def step(self, x: float, dt: float, rng: np.random.Generator) -> float:
        a = math.exp(-self.theta * dt)          # scalars: math, not numpy (this runs twice a tick)
        sd = self.sigma * math.sqrt((1.0 - a * a) / (2.0 * self.theta))
        return min(1.0, max(0.0, self.mu + (x - self.mu) * a + sd * float(rng.standard_normal())))


@dataclass
class Ambient:
    """Background noise and occlusion levels, stepped together."""

    noise: float = 0.3
    occlusion: float = 0.2
    noise_process: OrnsteinUhlenbeck = OrnsteinUhlenbeck(0.3, 1 / 30, 0.08)
    occlusion_process: OrnsteinUhlenbeck = OrnsteinUhlenbeck(0.2, 1 / 20, 0.06)

    def step(self, dt: float, rng: np.random.Generator) -> None:
        self.noise = self.noise_process.step(self.noise, dt, rng)
        self.occlusion = self.occlusion_process.step(self.occlusion, dt, rng)
