"""The segmenter's side of coupled training: Eq. 2 through the soft Oracle, plus cross-entropy on the true masks."""

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from racing.configuration import ConfigError
from racing.perception.segmentation.learner import SegmenterLearner, SegmenterUpdateConfig
from racing.perception.segmentation.model import SegNet, SegNetConfig
from racing.sim.sensors import UNIFORM_RAY_ANGLES_DEG, CameraConfig
from racing.sim.world import Surface

CAMERA = CameraConfig()


def learner(**config) -> SegmenterLearner:
    torch.manual_seed(0)
    model = SegNet(SegNetConfig(encoder_channels=(4, 8), bottleneck_channels=8))
    return SegmenterLearner(model, CAMERA, UNIFORM_RAY_ANGLES_DEG, 200.0, SegmenterUpdateConfig(**config))


def batch(n: int = 3):
    rng = np.random.default_rng(0)
    frames = rng.integers(0, 256, (n, 3, 64, 64), dtype=np.uint8)
    masks = np.full((n, 64, 64), Surface.GRASS, np.uint8)
    masks[:, 30:, 20:44] = Surface.ROAD
    elsewhere = np.full((n, 19), 0.4, np.float32)
    grad = torch.from_numpy(rng.normal(size=(n, 19)).astype(np.float32))
    return frames, masks, torch.from_numpy(elsewhere), grad


@pytest.mark.parametrize("weight", [0.0, 3.0])
def test_the_update_applies_the_handed_off_gradient_and_the_weighted_cross_entropy(weight):
    frames, masks, elsewhere, grad = batch()
    side = learner(learning_rate=0.0, max_grad_norm=1e30, supervised_weight=weight)
    sent = side.predict_for_update(frames, elsewhere)
    assert not sent.requires_grad
    torch.testing.assert_close(sent, side.predict(frames, elsewhere))
    stats = side.update(grad, masks)
    applied = [p.grad.clone() for p in side.model.parameters()]

    out = side.oracle(torch.from_numpy(frames), elsewhere)
    cross_entropy = F.cross_entropy(out.logits, torch.from_numpy(masks).long())
    expected = torch.autograd.grad((grad * out.rays).sum() + weight * cross_entropy, list(side.model.parameters()))
    for a, b in zip(applied, expected):
        torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-7)
    assert stats["cross_entropy"] == pytest.approx(float(cross_entropy.detach()), rel=1e-5)
    assert any(float(g.abs().sum()) > 0 for g in applied)


def test_the_supervised_term_alone_learns_the_masks():
    frames, masks, elsewhere, grad = batch()
    side = learner(learning_rate=1e-2)
    before = [p.detach().clone() for p in side.model.parameters()]
    losses = []
    for _ in range(10):
        side.predict_for_update(frames, elsewhere)
        losses.append(side.update(torch.zeros_like(grad), masks)["cross_entropy"])
    assert losses[-1] < 0.8 * losses[0], losses
    assert any(not torch.equal(a, b) for a, b in zip(before, side.model.parameters()))


def test_the_update_refuses_what_it_cannot_use():
    frames, masks, elsewhere, grad = batch(2)
    side = learner()
    with pytest.raises(ValueError, match="needs a predict_for_update"):
        side.update(grad)
    side.predict_for_update(frames, elsewhere)
    with pytest.raises(ValueError, match="needs the true masks"):
        side.update(grad)
    side.predict_for_update(frames, elsewhere)
    with pytest.raises(ValueError, match=r"gradient of shape \(2, 18\)"):
        side.update(grad[:, :18], masks)
    side.predict_for_update(frames, elsewhere)
    with pytest.raises(ValueError, match=r"true masks of shape \(2, 32, 32\)"):
        side.update(grad, masks[:, :32, :32])


def test_its_config_is_checked_where_it_is_defined():
    with pytest.raises(ConfigError, match="^supervised_weight: must be at least 0"):
        SegmenterUpdateConfig(supervised_weight=-1.0)
    with pytest.raises(ConfigError, match="^max_grad_norm"):
        SegmenterUpdateConfig(max_grad_norm=0.0)
    with pytest.raises(ConfigError, match="^learning_rate: must be a finite number"):
        SegmenterUpdateConfig(learning_rate=float("nan"))
