import numpy as np
import pytest
import torch

from racing.agents.policy import BRAKING_DEMAND_SCALE_MPS2, BrakingDemand, BrakingDemandSpec

SPEC = BrakingDemandSpec(angles_deg=(-90.0, -30.0, 0.0, 30.0, 90.0), max_range_m=200.0, speed_scale_mps=50.0)


def observation(rays_m, vx_mps, vy_mps):
    return torch.tensor([[*(np.asarray(rays_m) / 200.0), vx_mps / 50.0, vy_mps / 50.0]], dtype=torch.float32)


def test_braking_demand_is_the_deceleration_that_stops_the_car_before_each_wall():
    demand = BrakingDemand(SPEC)(observation([10.0, 40.0, 50.0, 40.0, 10.0], vx_mps=20.0, vy_mps=-2.0))[0]
    closing = np.array([2.0, 20.0 * np.cos(np.radians(30)) + 1.0, 20.0, 20.0 * np.cos(np.radians(30)) - 1.0, 0.0])
    distance = np.array([10.0, 40.0, 50.0, 40.0, 10.0])
    expected = np.tanh(closing ** 2 / (2 * distance) / BRAKING_DEMAND_SCALE_MPS2)
    np.testing.assert_allclose(demand.numpy(), expected, rtol=1e-5)
    assert demand[4] == 0.0  # moving away from the left wall: nothing to brake for


def test_braking_demand_grows_with_speed_and_nearness_and_mirrors_with_the_rays():
    module = BrakingDemand(SPEC)
    slow, fast = module(observation([60.0] * 5, 15.0, 0.0)), module(observation([60.0] * 5, 30.0, 0.0))
    near = module(observation([30.0] * 5, 15.0, 0.0))
    assert torch.all(fast[0, 1:4] > slow[0, 1:4]) and torch.all(near[0, 1:4] > slow[0, 1:4])
    assert torch.all(module(observation([0.0] * 5, 0.0, 0.0)) == 0.0)  # at rest, however near: no demand
    rays = [12.0, 33.0, 70.0, 150.0, 8.0]
    image = module(observation(rays[::-1], 25.0, 3.0))
    np.testing.assert_allclose(image.numpy()[0, ::-1], module(observation(rays, 25.0, -3.0)).numpy()[0], rtol=1e-6)


def test_braking_demand_stays_finite_and_differentiable_at_a_zero_reading():
    inputs = observation([0.0, 0.0, 0.0, 0.0, 0.0], 40.0, 0.0).requires_grad_(True)
    demand = BrakingDemand(SPEC)(inputs)
    demand.sum().backward()
    assert torch.all(torch.isfinite(demand)) and torch.all(torch.isfinite(inputs.grad))
    assert float(demand[0, 2]) == pytest.approx(1.0)  # flat out into a wall: the most there is
