import numpy as np

from sim.forcetorque import GRAVITY, held_mass, wrench


def test_wrench_of_held_mass_hand_computed():
    rng = np.random.default_rng(0)
    # sensor pointing down (rotated pi about x): world -z is sensor +z
    R = np.diag([1.0, -1.0, -1.0])
    w = wrench(0.3, np.array([0.0, 0.0, 0.1]), R, rng, 0.0, 0.0)
    assert np.allclose(w, [0, 0, 0.3 * GRAVITY, 0, 0, 0])
    w = wrench(0.3, np.array([0.05, 0.0, 0.1]), np.eye(3), rng, 0.0, 0.0)
    assert np.allclose(w[:3], [0, 0, -0.3 * GRAVITY])
    assert np.allclose(w[3:], [0, 0.05 * 0.3 * GRAVITY, 0])     # r x F = (0.05,0,0.1) x (0,0,-mg)


def test_noise_averages_out_to_the_mass():
    rng = np.random.default_rng(1)
    ms = [held_mass(wrench(0.25, np.zeros(3), np.eye(3), rng), np.eye(3)) for _ in range(400)]
    assert abs(np.mean(ms) - 0.25) < 0.005
    assert 0.005 < np.std(ms) < 0.03
