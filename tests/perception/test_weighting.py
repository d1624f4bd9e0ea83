import numpy as np
import pytest

from racing.perception.common.weighting import heuristic_weights, sample_weights
from racing.sim.sensors import ray_angles

ANGLES = ray_angles("uniform")


def test_heuristic_emphasises_the_sides():
    w = heuristic_weights(ANGLES)
    assert w.mean() == pytest.approx(1.0)
    np.testing.assert_allclose(w, w[::-1])
    assert w[0] == pytest.approx(4.0 * w[9])
    assert np.all(np.diff(w[:10]) < 0)


def test_gradient_weights_follow_the_steering_sensitivity():
    rng = np.random.default_rng(0)
    grad = rng.normal(size=(200, 2, 19)).astype(np.float32)
    grad[:, 0, 3] *= 10.0  # steering leans on ray 3
    w = sample_weights("gradient", ANGLES, grad)
    assert w.shape == (200, 19) and w.min() > 0.0
    assert w.mean() == pytest.approx(1.0, rel=1e-5)
    assert w[:, 3].mean() > 5 * w[:, 10].mean()
    # the accel gradient plays no part
    grad[:, 1] = 0.0
    np.testing.assert_allclose(sample_weights("gradient", ANGLES, grad), w)


def test_uniform_and_unknown():
    grad = np.zeros((4, 2, 19), dtype=np.float32)
    assert np.all(sample_weights("uniform", ANGLES, grad) == 1.0)
    with pytest.raises(ValueError, match="unknown weighting 'cubic'"):
        sample_weights("cubic", ANGLES, grad)
    with pytest.raises(ValueError, match="all zero"):
        sample_weights("gradient", ANGLES, grad)
