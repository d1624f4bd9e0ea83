"""The soft Oracle: frames → segmenter → softmax → weighted reduce → soft cast, differentiable."""

import numpy as np
import pytest
import torch

from racing.perception.oracle.ipm import pixel_to_ground
from racing.perception.oracle.rays import OracleConfig
from racing.perception.oracle.scores import one_hot
from racing.perception.oracle.soft import SoftOracle, soft_caster, soft_rays
from racing.perception.segmentation.model import SegNet, SegNetConfig
from racing.sim.sensors import UNIFORM_RAY_ANGLES_DEG, CameraConfig
from racing.sim.world import Surface

CAMERA = CameraConfig()
SHARP = OracleConfig(smoothing_sigma_px=0.0)  # a sharp map stays sharp


def road_mask(camera: CameraConfig, half_width_m: float) -> np.ndarray:
    """(1, H, W) surface classes of a straight road: road where |left| < half width, else grass."""
    rows, cols = np.mgrid[0:camera.height_px, 0:camera.width_px]
    _, left, ground = pixel_to_ground(camera, rows, cols)
    return np.where(ground & (np.abs(left) < half_width_m), Surface.ROAD, Surface.GRASS)[None].astype(np.uint8)


def tiny_segnet() -> SegNet:
    torch.manual_seed(0)
    return SegNet(SegNetConfig(encoder_channels=(4, 8), bottleneck_channels=8)).eval()


@pytest.mark.parametrize("half_width_m", [3.0, 6.0])
def test_on_a_sharp_map_the_soft_rays_are_the_hard_rays_to_a_sample_step(half_width_m):
    caster = soft_caster(CAMERA, UNIFORM_RAY_ANGLES_DEG, 200.0, SHARP)
    mask = road_mask(CAMERA, half_width_m)
    elsewhere = torch.full((1, 19), 0.5)
    rays = soft_rays(one_hot(mask), caster, SHARP, elsewhere)[0].numpy() * caster.max_range_m
    hard = caster.cast(one_hot(mask)[:, Surface.ROAD])
    hard_m = np.where(hard.clear, caster.max_range_m, hard.range_m)[0]
    measured = caster.in_view & ~hard.open[0]
    assert measured.sum() >= 7
    for ray in np.flatnonzero(measured):
        d = np.append(caster.distance_m[ray][caster.known[ray]], caster.max_range_m)
        k = int(np.clip(np.searchsorted(d, hard_m[ray]), 1, len(d) - 1))
        step = max(d[k] - d[k - 1], d[min(k + 1, len(d) - 1)] - d[k])
        assert abs(rays[ray] - hard_m[ray]) <= step, ray
    np.testing.assert_array_equal(rays[~caster.in_view], 0.5 * caster.max_range_m)


def test_gradients_reach_the_segmenter_through_in_view_rays_only():
    oracle = SoftOracle(tiny_segnet(), CAMERA, UNIFORM_RAY_ANGLES_DEG)
    frames = torch.randint(0, 256, (2, 3, 64, 64), dtype=torch.uint8, generator=torch.Generator().manual_seed(1))
    elsewhere = torch.full((2, 19), 0.3, requires_grad=True)
    in_view = torch.from_numpy(oracle.caster.in_view)

    rays = oracle(frames, elsewhere).rays
    assert rays.shape == (2, 19) and bool(((rays >= 0) & (rays <= 1)).all())
    rays[:, ~in_view].sum().backward()
    assert elsewhere.grad is None  # the given rays are detached
    assert all(p.grad is None or not p.grad.any() for p in oracle.segmenter.parameters())

    oracle.zero_grad()
    oracle(frames, elsewhere).rays[:, in_view].sum().backward()
    grads = [p.grad for p in oracle.segmenter.parameters()]
    assert all(g is not None for g in grads) and sum(float(g.abs().sum()) for g in grads) > 0


def test_rays_marked_elsewhere_take_the_given_readings_without_gradient():
    oracle = SoftOracle(tiny_segnet(), CAMERA, UNIFORM_RAY_ANGLES_DEG)
    frames = torch.zeros((1, 3, 64, 64), dtype=torch.uint8)
    marked = np.zeros((1, 19), bool)
    marked[0, 9] = True  # straight ahead, in view
    rays = oracle(frames, torch.full((1, 19), 0.25), marked).rays
    assert float(rays[0, 9].detach()) == 0.25
    rays[0, 9].backward()
    assert all(p.grad is None or not p.grad.any() for p in oracle.segmenter.parameters())


def test_the_reduce_and_cast_gradient_matches_finite_differences():
    """float64 on a tiny 12×12 camera, smoothing folded in; fast mode checks the Jacobian along random
    directions in every logit at once."""
    camera = CameraConfig(width_px=12, height_px=12)
    config = OracleConfig(smoothing_sigma_px=0.7)
    caster = soft_caster(camera, UNIFORM_RAY_ANGLES_DEG, 200.0, config)
    assert caster.in_view.sum() >= 5
    logits = torch.randn((1, 6, 12, 12), dtype=torch.float64, generator=torch.Generator().manual_seed(0))
    logits[:, Surface.ROAD] += 2.0  # mostly drivable, so the rays reach past their first samples
    elsewhere = torch.full((1, 19), 0.5, dtype=torch.float64)

    def rays(logits):
        return soft_rays(torch.softmax(logits, 1), caster, config, elsewhere)

    assert torch.autograd.gradcheck(rays, (logits.requires_grad_(True),), eps=1e-6, atol=1e-6, rtol=1e-4,
                                    fast_mode=True)


def test_given_rays_of_the_wrong_shape_are_refused():
    caster = soft_caster(CAMERA, UNIFORM_RAY_ANGLES_DEG, 200.0, SHARP)
    with pytest.raises(ValueError, match="elsewhere_rays must be"):
        soft_rays(one_hot(road_mask(CAMERA, 3.0)), caster, SHARP, torch.zeros(1, 18))
