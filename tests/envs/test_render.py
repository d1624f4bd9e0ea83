"""Rendering the chase view must not change what a driver senses: a video would show another drive."""

import numpy as np
import pytest
import torch

from racing.agents.policy import SonarAgent
from racing.coupling.pixel_driver import PixelDriver
from racing.evaluation.rollout import EpisodeCap, make_eval_env
from racing.shipped import RAY_CNN_AGENT, SONAR_AGENT, ray_cnn


@pytest.fixture
def one_torch_thread():
    """As evaluate's workers run: on a shared machine two threads per CNN call run many times slower."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def _drive(driver, render_mode: str | None, steps: int) -> list[dict]:
    """What the driver sensed and where the car was, each step of the evaluation env on Spa."""
    env = make_eval_env(driver, "spa", EpisodeCap(), render_mode=render_mode)
    record = []
    try:
        driver.reset()
        observation, info = env.reset(seed=4471)
        for _ in range(steps):
            observation, _, terminated, truncated, info = env.step(driver.act(observation, info))
            if render_mode is not None:
                assert env.render().shape == (320, 480, 3)  # between two camera frames, as a video does
            s = env.unwrapped.car.state
            step = {"observation": observation, "pose": np.array([s.x, s.y, s.yaw, s.vx, s.vy])}
            for key in ("frames", "segmentation", "true_sonar"):  # the camera and the true rays, where there are
                if key in info:
                    step[key] = np.array(info[key])
            record.append(step)
            assert not (terminated or truncated)
    finally:
        env.close()
    return record


@pytest.mark.slow
@pytest.mark.parametrize("make_driver, steps", [
    (lambda: PixelDriver.load(RAY_CNN_AGENT, ray_cnn()), 40),
    (lambda: SonarAgent.load(SONAR_AGENT), 40),
], ids=["pixels", "sonar"])
def test_rendering_every_step_changes_nothing_the_driver_senses(make_driver, steps, one_torch_thread):
    driver = make_driver()
    plain = _drive(driver, None, steps)
    rendered = _drive(driver, "rgb_array", steps)
    assert plain[-1]["pose"][3] > 5.0  # the car is under way, not parked at the start
    if driver.observation == "both":
        assert {"frames", "segmentation", "true_sonar"} <= set(plain[0])
    for k, (a, b) in enumerate(zip(plain, rendered)):
        assert a.keys() == b.keys()
        for key in a:
            np.testing.assert_array_equal(a[key], b[key], err_msg=f"step {k + 1}: {key}")
