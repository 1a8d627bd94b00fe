"""Self-localisation: an extended Kalman filter over the pose (x, y, yaw) with a full 3x3 covariance.

The low-level module of seed 001, IV.A/IV.B.1 delivers "a trivariate Gaussian describing
position and uncertainty of the robot". Here it is built from two simulated sensors:

- **odometry**: the pose increment in the robot frame ``u = (dx, dy, dyaw)``, measured with zero-
  mean Gaussian noise whose standard deviation grows with the distance and rotation driven,
  ``sigma = floor + k_trans * |d| + k_rot * |dyaw|`` per component (:class:`OdometryNoise`);
- **landmarks**: range and bearing ``z = (r, phi)`` to reflectors at known map positions within a
  sensing radius, with Gaussian noise (:class:`LandmarkSensor`).

The filter's noise models are the generating ones, so the estimate is consistent.

Prediction, with ``c = cos(yaw)``, ``s = sin(yaw)``::

    x' = x + c dx - s dy,   y' = y + s dx + c dy,   yaw' = yaw + dyaw
    F = [[1, 0, -s dx - c dy], [0, 1, c dx - s dy], [0, 0, 1]],   G = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
    P' = F P F^T + G Q(u) G^T

Correction with ``h(x) = (|l - p|, atan2(l_y - y, l_x - x) - yaw)`` and Jacobian ``H``, in
Joseph form so that ``P`` stays symmetric positive semi-definite::

    K = P H^T (H P H^T + R)^-1,   x += K (z - h(x)),   P = (I - K H) P (I - K H)^T + K R K^T
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

log = logging.getLogger(__name__)


def wrap(angle: np.ndarray | float) -> np.ndarray | float:
    """Angle in (-pi, pi]."""
    return np.pi - np.mod(np.pi - angle, 2 * np.pi)


@dataclass(frozen=True)
class OdometryNoise:
    """Standard deviation of each odometry component: floor + k_trans |d| + k_rot |dyaw|."""

    k_trans: float = 0.05      # m per m driven (along and across track)
    k_rot_per_trans: float = 0.01  # m per rad turned
    k_yaw: float = 0.05        # rad per rad turned
    k_yaw_per_trans: float = 0.03  # rad per m driven
    floor: float = 1e-4

    def std(self, u: np.ndarray) -> np.ndarray:
        d = float(np.hypot(u[0], u[1]))
        r = abs(float(u[2]))
        pos = self.floor + self.k_trans * d + self.k_rot_per_trans * r
        yaw = self.floor + self.k_yaw * r + self.k_yaw_per_trans * d
        return np.array([pos, pos, yaw])

    def measure(self, u_true: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """A noisy odometry reading of the true increment ``u_true = (dx, dy, dyaw)`` (robot frame)."""
        u_true = np.asarray(u_true, dtype=float)
        return u_true + rng.normal(0.0, self.std(u_true))


@dataclass(frozen=True)
class LandmarkSensor:
    """Range-bearing detections of landmarks within ``radius_m``, each seen with ``p_detect``."""

    radius_m: float = 1.8
    sigma_range_m: float = 0.03
    sigma_bearing_rad: float = 0.02
    p_detect: float = 0.5

    @property
    def R(self) -> np.ndarray:
        return np.diag([self.sigma_range_m ** 2, self.sigma_bearing_rad ** 2])

    def measure(self, pose: np.ndarray, landmarks: np.ndarray,
                rng: np.random.Generator) -> list[tuple[int, np.ndarray]]:
        """``[(landmark index, (range, bearing))]`` seen from the true ``pose`` this tick."""
        if len(landmarks) == 0:
            return []
        d = landmarks - pose[:2]
        r = np.hypot(d[:, 0], d[:, 1])
        seen = (r <= self.radius_m) & (rng.random(len(landmarks)) < self.p_detect)
        out = []
        for i in np.flatnonzero(seen):
            z = np.array([r[i], wrap(np.arctan2(d[i, 1], d[i, 0]) - pose[2])])
            z = z + rng.normal(0.0, [self.sigma_range_m, self.sigma_bearing_rad])
            out.append((int(i), z))
        return out


def compose(pose: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Pose after moving by ``u`` (robot frame) from ``pose``."""
    c, s = np.cos(pose[2]), np.sin(pose[2])
    return np.array([pose[0] + c * u[0] - s * u[1], pose[1] + s * u[0] + c * u[1], wrap(pose[2] + u[2])])


def increment(before: np.ndarray, after: np.ndarray) -> np.ndarray:
    """The robot-frame increment ``u`` with ``compose(before, u) == after``."""
    c, s = np.cos(before[2]), np.sin(before[2])
    dx, dy = after[0] - before[0], after[1] - before[1]
    return np.array([c * dx + s * dy, -s * dx + c * dy, wrap(after[2] - before[2])])


class Ekf:
    """Pose estimate ``mean = (x, y, yaw)`` and covariance ``cov`` (3x3, symmetric PSD)."""

    def __init__(self, mean: np.ndarray, cov: np.ndarray, odometry: OdometryNoise,
                 sensor: LandmarkSensor) -> None:
        self.mean = np.array(mean, dtype=float)
        self.cov = np.array(cov, dtype=float)
        if self.mean.shape != (3,) or self.cov.shape != (3, 3):
            raise ValueError(f"ekf: mean must have shape (3,) and cov (3, 3), got {self.mean.shape} "
                             f"and {self.cov.shape}")
        self.odometry = odometry
        self.sensor = sensor

    def predict(self, u: np.ndarray) -> None:
        """Propagate by the odometry reading ``u`` (robot frame): ``P' = F P F^T + G Q G^T``."""
        u = np.asarray(u, dtype=float)
        c, s = np.cos(self.mean[2]), np.sin(self.mean[2])
        F = np.array([[1.0, 0.0, -s * u[0] - c * u[1]], [0.0, 1.0, c * u[0] - s * u[1]], [0.0, 0.0, 1.0]])
        G = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        Q = np.diag(self.odometry.std(u) ** 2)
        self.mean = compose(self.mean, u)
        self.cov = _sym(F @ self.cov @ F.T + G @ Q @ G.T)

    def correct(self, landmark: np.ndarray, z: np.ndarray) -> float:
        """Fuse one range-bearing reading of ``landmark``; return its squared Mahalanobis innovation."""
        d = np.asarray(landmark, dtype=float) - self.mean[:2]
        q = float(d @ d)
        r = np.sqrt(q)
        if r < 1e-6:
            return 0.0
        h = np.array([r, wrap(np.arctan2(d[1], d[0]) - self.mean[2])])
        H = np.array([[-d[0] / r, -d[1] / r, 0.0], [d[1] / q, -d[0] / q, -1.0]])
        S = H @ self.cov @ H.T + self.sensor.R
        K = self.cov @ H.T @ np.linalg.inv(S)
        nu = np.asarray(z, dtype=float) - h
        nu[1] = wrap(nu[1])
        self.mean = self.mean + K @ nu
        self.mean[2] = wrap(self.mean[2])
        A = np.eye(3) - K @ H
        self.cov = _sym(A @ self.cov @ A.T + K @ self.sensor.R @ K.T)
        return float(nu @ np.linalg.solve(S, nu))

    def correct_all(self, landmarks: np.ndarray, detections: list[tuple[int, np.ndarray]]) -> None:
        for i, z in detections:
            self.correct(landmarks[i], z)


def _sym(P: np.ndarray) -> np.ndarray:
    return 0.5 * (P + P.T)
