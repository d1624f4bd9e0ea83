"""``racing bench-pixels``: the CNN's inference time and memory, and the pixel pipeline's env steps/s."""

from __future__ import annotations

import resource
import statistics
import time
from dataclasses import dataclass

import numpy as np
import torch
from gymnasium.wrappers import TimeLimit

from racing.bench import Timed
from racing.coupling.pixel_driver import PixelDriver
from racing.envs.track_env import TrackEnv


@dataclass(frozen=True)
class InferenceResult:
    batch: int
    ms_per_batch: float
    ms_per_frame: float
    peak_rss_mb: float  # the process's peak resident memory after this batch size ran


def peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # Linux reports KiB


def bench_inference(driver: PixelDriver, batch: int, repeats: int, seed: int = 0) -> InferenceResult:
    """Median time of ``repeats`` forward passes of one batch of random frames, no gradients."""
    frames = torch.from_numpy(np.random.default_rng(seed).integers(0, 256, (batch, 3, 64, 64), dtype=np.uint8))
    model = driver.model.eval()
    times = []
    with torch.no_grad():
        for _ in range(10):  # warm up: allocator and kernels
            model(frames)
        for _ in range(repeats):
            start = time.perf_counter()
            model(frames)
            times.append(time.perf_counter() - start)
    median = statistics.median(times)
    return InferenceResult(batch, median * 1e3, median * 1e3 / batch, peak_rss_mb())


@dataclass(frozen=True)
class PipelineResult:
    steps: int
    resets: int
    steps_per_s: float
    real_time_factor: float
    per_step_ms: dict[str, float]  # camera, cnn, agent, rest


def bench_pipeline(driver: PixelDriver, track: str, steps: int, seed: int = 0) -> PipelineResult:
    """Drive ``steps`` env steps from pixels (600-step episodes), timing camera, CNN and agent."""
    env = TimeLimit(driver.wrap_env(TrackEnv(track, observation="both", config=driver.env_config)), 600)
    base = env.unwrapped
    totals = {"camera": 0.0, "cnn": 0.0, "agent": 0.0}
    observation, info = env.reset(seed=seed)
    base._camera.capture = Timed(base._camera.capture, totals, "camera")
    driver.model.forward = Timed(driver.model.forward, totals, "cnn")
    act = Timed(driver.act, totals, "agent")
    resets = 1
    start = time.perf_counter()
    for _ in range(steps):
        observation, _, terminated, truncated, info = env.step(act(observation, info))
        if terminated or truncated:
            observation, info = env.reset()
            resets += 1
    total = time.perf_counter() - start
    del driver.model.forward
    env.close()
    per_step = {k: v / steps * 1e3 for k, v in totals.items()}
    per_step["rest"] = total / steps * 1e3 - sum(per_step.values())
    rate = steps / total
    return PipelineResult(steps, resets, rate, rate / driver.env_config.control_hz, per_step)
