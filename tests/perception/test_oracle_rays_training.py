"""The oracle-rays task: the segmenter fine-tuned on the soft Oracle's rays, weighted, beside its CE."""

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from racing.cli import app
from racing.configuration import ConfigError
from racing.perception.common.dataset import PerceptionData
from racing.perception.common.training import RayWeighting
from racing.perception.oracle.scores import one_hot
from racing.perception.oracle.soft import soft_rays
from racing.perception.segmentation.model import SegNet, SegNetConfig
from racing.perception.segmentation.train import (OracleRayLoss, OracleRayTargets, SegmenterTrainConfig,
                                                  _SegmenterEpochs)
from racing.sim.sensors import UNIFORM_RAY_ANGLES_DEG
from racing.sim.world import Surface

from tests.perception.test_soft_oracle import CAMERA, road_mask

ANGLES = UNIFORM_RAY_ANGLES_DEG
TINY = SegNetConfig(encoder_channels=(4, 8), bottleneck_channels=8)


def tiny_segnet() -> SegNet:
    torch.manual_seed(0)
    return SegNet(TINY)


def road_data(n: int = 4) -> PerceptionData:
    """``n`` frames of a straight 6 m road (random pixels: only the masks and rays matter here),
    its true rays the hard cast of the true mask, gradients on the forward ray alone."""
    mask = np.repeat(road_mask(CAMERA, 3.0), n, 0)
    rng = np.random.default_rng(0)
    caster = OracleRayLoss(ANGLES, 200.0).caster
    cast = caster.cast(one_hot(mask)[:, Surface.ROAD])
    sonar = np.clip(np.where(cast.clear, 200.0, cast.range_m) / 200.0, 0, 1).astype(np.float32)
    grad = np.zeros((n, 2, len(ANGLES)), np.float32)
    grad[:, 0, ANGLES.index(0.0)] = 1.0
    f32 = lambda *shape: np.zeros(shape, np.float32)  # noqa: E731
    return PerceptionData("train", rng.integers(0, 256, (n, 3, 64, 64), dtype=np.uint8), mask.astype(np.uint8), sonar,
                          f32(n, 2), f32(n, 4), f32(n, 2), f32(n, 2), grad, np.zeros(n, np.int32),
                          np.array(["straight"] * n), tuple(ANGLES))


def test_the_ray_loss_reaches_the_segmenter_weights_through_the_measured_rays_only():
    data = road_data()
    oracle = OracleRayLoss(ANGLES, 200.0)
    targets = oracle.targets(data)
    assert targets.elsewhere[:, ~oracle.caster.in_view].all() and not targets.elsewhere.all()
    model = tiny_segnet()
    rows = np.arange(len(data))
    rays = oracle.rays(model(torch.from_numpy(data.frames)).logits, targets, rows)
    # the rays not measured read their true values: no error, and no gradient from them
    np.testing.assert_array_equal(rays.detach().numpy()[targets.elsewhere], targets.target[targets.elsewhere])
    rays[torch.from_numpy(targets.elsewhere)].sum().backward()
    assert all(p.grad is None or not p.grad.any() for p in model.parameters())
    model.zero_grad()
    rays = oracle.rays(model(torch.from_numpy(data.frames)).logits, targets, rows)
    ((rays - torch.from_numpy(targets.target)) ** 2).mean().backward()
    without = [name for name, p in model.named_parameters() if p.grad is None or not p.grad.any()]
    assert not without


def test_the_true_map_meets_its_targets_and_the_weighting_scales_the_ray_loss_as_its_weights():
    data = road_data()
    oracle = OracleRayLoss(ANGLES, 200.0)
    targets = oracle.targets(data)
    measured = ~targets.elsewhere
    # the targets are the soft rays of the true mask, the rays out of view the true sonar
    forward = ANGLES.index(0.0)
    assert measured[:, forward].all()
    np.testing.assert_array_equal(targets.target[:, 0], data.sonar[:, 0])
    np.testing.assert_array_equal(targets.target, soft_rays(one_hot(data.segmentation), oracle.caster, oracle.config,
                                                            torch.from_numpy(data.sonar), targets.elsewhere).numpy())
    # so a segmenter sure of the true mask is on its targets
    truth_logits = 20.0 * (one_hot(data.segmentation) - 0.5)
    rays = oracle.rays(truth_logits, targets, np.arange(len(data))).numpy()
    assert np.abs(rays - targets.target).max() * 200.0 < 0.01

    # targets the segmenter's own rays but for the forward one: the gradient weighting (all the
    # agent's steering sensitivity on that ray) multiplies its loss by that ray's weight
    config = SegmenterTrainConfig(task="oracle-rays", mirror=False, model=TINY)
    with torch.no_grad():
        own = oracle.rays(tiny_segnet().eval()(torch.from_numpy(data.frames)).logits, targets, np.arange(len(data)))
    shifted = OracleRayTargets(own.numpy().copy(), targets.elsewhere)
    shifted.target[:, forward] -= 0.1

    def ray_loss(weighting: str) -> float:
        weights = RayWeighting(weighting, tuple(ANGLES), float(np.abs(data.action_grad[:, 0]).mean()), 0.1, None)
        task = _SegmenterEpochs(tiny_segnet().eval(), data, data, weights, config, Path("unused"), {}, oracle)
        task.train_targets = shifted
        task.use_ground(None)
        with torch.no_grad():
            total = float(task.batch_loss(np.arange(len(data)), np.random.default_rng(0)))
            logits = task.model(torch.from_numpy(data.frames)).logits
            return total - float(task.loss.pixels(logits, torch.from_numpy(data.segmentation)))

    uniform, heuristic, gradient = ray_loss("uniform"), ray_loss("heuristic"), ray_loss("gradient")
    assert uniform == pytest.approx(config.ray_weight * 0.1 ** 2 / len(ANGLES), rel=1e-3)
    # ḡ = 1/19, so the forward ray weighs (1 + 0.1/19) / (1.1/19) and the others 0.1/1.1
    assert gradient / uniform == pytest.approx((1 + 0.1 / 19) / (1.1 / 19), rel=1e-3)
    assert heuristic / uniform == pytest.approx(1 / np.mean(1 + 3 * (np.asarray(ANGLES) / 90) ** 2), rel=1e-3)


def test_the_oracle_rays_task_refuses_mirroring_naming_the_key(tmp_path):
    with pytest.raises(ConfigError, match="mirror: must be false for the oracle-rays task"):
        SegmenterTrainConfig(task="oracle-rays")
    SegmenterTrainConfig(task="oracle-rays", mirror=False)
    recipe = tmp_path / "recipe.toml"
    recipe.write_text('[segnet]\ntask = "oracle-rays"\nweighting = "gradient"\n')
    run = CliRunner().invoke(app, ["train-perception", "--config", str(recipe), "--data", str(tmp_path / "none"),
                                   "--out", str(tmp_path / "out")])
    assert run.exit_code == 2, run.output
    assert "segnet.mirror: must be false for the oracle-rays task" in run.output and "Traceback" not in run.output
    recipe.write_text('[segnet]\ntask = "oracle-rays"\nmirror = false\nweighting = "steer"\n')
    run = CliRunner().invoke(app, ["train-perception", "--config", str(recipe), "--data", str(tmp_path / "none"),
                                   "--out", str(tmp_path / "out")])
    assert run.exit_code == 2 and "segnet.weighting: must be one of uniform, heuristic, gradient" in run.output


def test_the_true_masks_targets_take_open_rays_from_elsewhere():
    data = road_data(2)
    data = replace(data, segmentation=np.full_like(data.segmentation, Surface.ROAD))  # road everywhere: all open/clear
    oracle = OracleRayLoss(ANGLES, 200.0)
    targets = oracle.targets(data)
    cast = oracle.caster.cast(one_hot(data.segmentation)[:, Surface.ROAD])
    np.testing.assert_array_equal(targets.elsewhere, cast.open | ~oracle.caster.in_view)
    np.testing.assert_allclose(targets.target[cast.clear] * 200.0, 200.0, atol=1.0)  # the full range, to a metre
