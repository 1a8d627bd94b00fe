"""EKF self-localisation: hand-computed steps, PSD covariance, growth while driving, shrinkage at landmarks."""

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from sim.localization import Ekf, LandmarkSensor, OdometryNoise, compose, increment, wrap


def ekf(cov=0.0):
    return Ekf(np.zeros(3), np.eye(3) * cov, OdometryNoise(), LandmarkSensor())


def test_predict_straight_matches_hand_computation():
    e = ekf()
    e.predict(np.array([1.0, 0.0, 0.0]))
    # sigma = 1e-4 + 0.05 * 1 along x and y, 1e-4 + 0.03 * 1 in yaw
    assert np.allclose(e.mean, [1.0, 0.0, 0.0])
    sp, sy = 1e-4 + 0.05, 1e-4 + 0.03
    assert np.allclose(np.diag(e.cov), [sp ** 2, sp ** 2, sy ** 2])
    # a second metre: the yaw uncertainty now moves the position across the track (F[1, 2] = 1)
    e.predict(np.array([1.0, 0.0, 0.0]))
    assert np.isclose(e.cov[1, 1], 2 * sp ** 2 + sy ** 2)
    assert np.isclose(e.cov[1, 2], sy ** 2)


def test_compose_and_increment_are_inverse():
    a = np.array([1.0, 2.0, 2.5])
    b = np.array([-0.3, 4.0, -2.9])
    assert np.allclose(compose(a, increment(a, b)), b)
    assert np.isclose(wrap(3 * np.pi), np.pi)


def test_correction_at_landmark_shrinks_covariance_and_pulls_mean():
    e = ekf(0.09)
    e.mean = np.array([0.1, 0.0, 0.0])       # believed 10 cm east of the truth (0, 0, 0)
    lm = np.array([1.0, 0.0])
    before = e.cov.copy()
    e.correct(lm, np.array([1.0, 0.0]))      # true range 1 m, bearing 0
    assert np.linalg.det(e.cov) < np.linalg.det(before) / 10
    assert abs(e.mean[0]) < 0.01


def test_covariance_grows_while_driving_and_shrinks_near_landmarks():
    rng = np.random.default_rng(3)
    odo, sensor = OdometryNoise(), LandmarkSensor(radius_m=1.0, p_detect=1.0)
    landmarks = np.array([[5.0, 0.5]])
    truth = np.zeros(3)
    e = Ekf(truth.copy(), np.eye(3) * 1e-4, odo, sensor)
    trace = []
    for _ in range(100):                      # 0.05 m per tick towards the landmark
        u = np.array([0.05, 0.0, 0.0])
        truth = compose(truth, u)
        e.predict(odo.measure(u, rng))
        e.correct_all(landmarks, sensor.measure(truth, landmarks, rng))
        trace.append(np.trace(e.cov[:2, :2]))
    assert trace[60] > 5 * trace[0]           # grows on the way (no landmark within 1 m)
    assert (np.diff(trace[:70]) > 0).all()
    assert trace[99] < trace[75] / 5         # shrinks beside the landmark at x = 5
    assert np.hypot(*(e.mean[:2] - truth[:2])) < 0.1


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(st.floats(-0.2, 0.2), st.floats(-0.05, 0.05), st.floats(-0.5, 0.5)),
                min_size=1, max_size=30), st.integers(0, 2 ** 31))
def test_covariance_stays_symmetric_psd(steps, seed):
    rng = np.random.default_rng(seed)
    e = ekf(1e-3)
    lms = np.array([[0.5, 0.5], [-0.5, 1.0]])
    truth = np.zeros(3)
    for u in steps:
        truth = compose(truth, np.array(u))
        e.predict(e.odometry.measure(np.array(u), rng))
        e.correct_all(lms, e.sensor.measure(truth, lms, rng))
        assert np.allclose(e.cov, e.cov.T)
        assert np.linalg.eigvalsh(e.cov).min() > -1e-12


def test_bad_shapes_are_refused():
    with pytest.raises(ValueError, match=r"mean must have shape \(3,\) and cov \(3, 3\)"):
        Ekf(np.zeros(2), np.eye(3), OdometryNoise(), LandmarkSensor())
