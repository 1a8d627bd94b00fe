import numpy as np

from sim.ambient import Ambient, OrnsteinUhlenbeck


def test_ou_stationary_mean_and_spread_and_bounds():
    rng = np.random.default_rng(0)
    ou = OrnsteinUhlenbeck(mu=0.4, theta=0.5, sigma=0.1)
    x, xs = 0.9, []
    for _ in range(20000):
        x = ou.step(x, 0.5, rng)
        xs.append(x)
    xs = np.array(xs[200:])
    assert abs(xs.mean() - 0.4) < 0.02
    assert abs(xs.std() - 0.1 / np.sqrt(2 * 0.5)) < 0.02      # sigma / sqrt(2 theta)
    assert xs.min() >= 0 and xs.max() <= 1


def test_ambient_changes_slowly():
    rng = np.random.default_rng(1)
    a = Ambient()
    seq = []
    for _ in range(200):
        a.step(0.05, rng)
        seq.append(a.noise)
    assert np.abs(np.diff(seq)).max() < 0.1
