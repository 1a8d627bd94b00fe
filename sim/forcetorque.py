"""Force-torque at the wrist from the held mass, plus sensor noise.

A mass ``m`` whose centre of mass sits at ``r`` (sensor frame) pulls with ``F_w = (0, 0, -m g)``
in the world frame; the sensor, rotated by ``R`` (sensor -> world), reads::

    F = R^T F_w + n_F,   tau = r x (R^T F_w) + n_tau,   n ~ N(0, sigma^2)

The hand's own weight is taken as compensated (tared), as on a real wrist sensor.
"""

from __future__ import annotations

import numpy as np

GRAVITY = 9.81


def wrench(mass_kg: float, com_m: np.ndarray, R_sensor_to_world: np.ndarray, rng: np.random.Generator,
           sigma_force_n: float = 0.15, sigma_torque_nm: float = 0.01) -> np.ndarray:
    """``(Fx, Fy, Fz, Tx, Ty, Tz)`` in the sensor frame, newtons and newton-metres."""
    R = np.asarray(R_sensor_to_world, dtype=float).reshape(3, 3)
    f = R[2] * (-mass_kg * GRAVITY)           # R^T (0, 0, -m g): the third row of R, scaled
    r = np.asarray(com_m, dtype=float)
    tau = (r[1] * f[2] - r[2] * f[1], r[2] * f[0] - r[0] * f[2], r[0] * f[1] - r[1] * f[0])
    out = np.array((f[0], f[1], f[2], *tau))
    noise = rng.standard_normal(6)            # the draws of rng.normal(0, sigmas), a third of its cost
    noise[:3] *= sigma_force_n
    noise[3:] *= sigma_torque_nm
    return out + noise


def held_mass(w: np.ndarray, R_sensor_to_world: np.ndarray) -> float:
    """The mass that explains the force part of ``w``: ``-(R F)_z / g``."""
    R = np.asarray(R_sensor_to_world, dtype=float).reshape(3, 3)
    return float(-(R @ np.asarray(w, dtype=float)[:3])[2] / GRAVITY)
