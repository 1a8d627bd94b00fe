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

The filter runs once per simulated tick, so its 3x3 and 2x2 products are written out on Python
floats: numpy's per-call overhead on arrays this small was most of the filter's cost.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np

log = logging.getLogger(__name__)


def wrap(angle: np.ndarray | float) -> np.ndarray | float:
    """Angle in (-pi, pi]."""
    return np.pi - np.mod(np.pi - angle, 2 * np.pi)


def wrap_float(angle: float) -> float:
    """:func:`wrap` of one float, without numpy (the same value: ``%`` rounds like ``np.mod``)."""
    return math.pi - (math.pi - angle) % (2 * math.pi)


@dataclass(frozen=True)
class OdometryNoise:
    """Standard deviation of each odometry component: floor + k_trans |d| + k_rot |dyaw|."""

    k_trans: float = 0.05      # m per m driven (along and across track)
    k_rot_per_trans: float = 0.01  # m per rad turned
    k_yaw: float = 0.05        # rad per rad turned
    k_yaw_per_trans: float = 0.03  # rad per m driven
    floor: float = 1e-4

    def std(self, u: np.ndarray) -> np.ndarray:
        return np.array(self._std(float(u[0]), float(u[1]), float(u[2])))

    def _std(self, dx: float, dy: float, dyaw: float) -> tuple[float, float, float]:
        d = math.hypot(dx, dy)
        r = abs(dyaw)
        pos = self.floor + self.k_trans * d + self.k_rot_per_trans * r
        yaw = self.floor + self.k_yaw * r + self.k_yaw_per_trans * d
        return pos, pos, yaw

    def measure(self, u_true: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """A noisy odometry reading of the true increment ``u_true = (dx, dy, dyaw)`` (robot frame)."""
        u_true = np.asarray(u_true, dtype=float)
        # the draws of rng.normal(0, std): std * standard normal, component by component
        return u_true + np.array(self._std(*u_true.tolist())) * rng.standard_normal(3)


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
        yaw = float(pose[2])
        for i in np.flatnonzero(seen).tolist():
            n_range, n_bearing = rng.standard_normal(2).tolist()   # the draws of rng.normal(0, sigma)
            dx, dy = d[i].tolist()
            out.append((i, np.array([float(r[i]) + self.sigma_range_m * n_range,
                                     wrap_float(math.atan2(dy, dx) - yaw) + self.sigma_bearing_rad * n_bearing])))
        return out


def compose(pose: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Pose after moving by ``u`` (robot frame) from ``pose``."""
    x, y, yaw = (float(v) for v in pose)
    ux, uy, ut = (float(v) for v in u)
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([x + c * ux - s * uy, y + s * ux + c * uy, wrap_float(yaw + ut)])


def increment(before: np.ndarray, after: np.ndarray) -> np.ndarray:
    """The robot-frame increment ``u`` with ``compose(before, u) == after``."""
    x, y, yaw = (float(v) for v in before)
    c, s = math.cos(yaw), math.sin(yaw)
    dx, dy = float(after[0]) - x, float(after[1]) - y
    return np.array([c * dx + s * dy, -s * dx + c * dy, wrap_float(float(after[2]) - yaw)])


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
        """Propagate by the odometry reading ``u`` (robot frame): ``P' = F P F^T + G Q G^T``
        (``P`` symmetric: its upper triangle is read)."""
        ux, uy, ut = (float(v) for v in u)
        x, y, yaw = self.mean.tolist()
        c, s = math.cos(yaw), math.sin(yaw)
        # F = I + a e_x e_yaw^T + b e_y e_yaw^T: F P F^T adds a and b times the yaw row and column
        a, b = -s * ux - c * uy, c * ux - s * uy
        (p00, p01, p02), (_, p11, p12), (_, _, p22) = self.cov.tolist()
        q0, q1, q2 = (v * v for v in self.odometry._std(ux, uy, ut))
        n00 = p00 + 2 * a * p02 + a * a * p22 + c * c * q0 + s * s * q1
        n01 = p01 + a * p12 + b * p02 + a * b * p22 + c * s * (q0 - q1)
        n11 = p11 + 2 * b * p12 + b * b * p22 + s * s * q0 + c * c * q1
        n02, n12, n22 = p02 + a * p22, p12 + b * p22, p22 + q2
        self.mean = np.array([x + c * ux - s * uy, y + s * ux + c * uy, wrap_float(yaw + ut)])
        self.cov = np.array([[n00, n01, n02], [n01, n11, n12], [n02, n12, n22]])

    def correct(self, landmark: np.ndarray, z: np.ndarray) -> float:
        """Fuse one range-bearing reading of ``landmark``; return its squared Mahalanobis innovation."""
        x, y, yaw = self.mean.tolist()
        dx, dy = float(landmark[0]) - x, float(landmark[1]) - y
        q = dx * dx + dy * dy
        r = math.sqrt(q)
        if r < 1e-6:
            return 0.0
        P = self.cov.tolist()
        h, g = (-dx / r, -dy / r, 0.0), (dy / q, -dx / q, -1.0)          # the rows of H
        a = [P[i][0] * h[0] + P[i][1] * h[1] for i in range(3)]        # P H^T, by column
        b = [P[i][0] * g[0] + P[i][1] * g[1] - P[i][2] for i in range(3)]
        rr, rb = self.sensor.sigma_range_m ** 2, self.sensor.sigma_bearing_rad ** 2
        s00 = h[0] * a[0] + h[1] * a[1] + rr                             # S = H P H^T + R
        s01 = h[0] * b[0] + h[1] * b[1]
        s11 = g[0] * b[0] + g[1] * b[1] - b[2] + rb
        det = s00 * s11 - s01 * s01
        K = [((a[i] * s11 - b[i] * s01) / det, (b[i] * s00 - a[i] * s01) / det) for i in range(3)]
        nu0 = float(z[0]) - r
        nu1 = wrap_float(float(z[1]) - wrap_float(math.atan2(dy, dx) - yaw))
        self.mean = np.array([x + K[0][0] * nu0 + K[0][1] * nu1, y + K[1][0] * nu0 + K[1][1] * nu1,
                              wrap_float(yaw + K[2][0] * nu0 + K[2][1] * nu1)])
        # Joseph form: with A = I - K H, A P = P - K (H P) and A P A^T = A P - (A P H^T) K^T
        AP = [[P[i][j] - K[i][0] * a[j] - K[i][1] * b[j] for j in range(3)] for i in range(3)]
        m = [row[0] * h[0] + row[1] * h[1] for row in AP]
        n = [row[0] * g[0] + row[1] * g[1] - row[2] for row in AP]
        cov = [[AP[i][j] - m[i] * K[j][0] - n[i] * K[j][1] + rr * K[i][0] * K[j][0] + rb * K[i][1] * K[j][1]
                for j in range(3)] for i in range(3)]
        self.cov = _sym(np.array(cov))
        return (nu0 * (s11 * nu0 - s01 * nu1) + nu1 * (s00 * nu1 - s01 * nu0)) / det

    def correct_all(self, landmarks: np.ndarray, detections: list[tuple[int, np.ndarray]]) -> None:
        for i, z in detections:
            self.correct(landmarks[i], z)


def _sym(P: np.ndarray) -> np.ndarray:
    return 0.5 * (P + P.T)
