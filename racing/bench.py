"""``racing bench``: env steps per second and where the time goes, on one core; and the forward-pass
timer the CNN benches share (``bench_forward``)."""

from __future__ import annotations

import os
import resource
import statistics
import time
from collections.abc import Callable
from contextlib import contextmanager
from dataclasses import dataclass

import gymnasium as gym

from racing.envs.scripted import centre_line_action


@dataclass
class BenchResult:
    mode: str
    steps: int
    resets: int
    seconds: float
    steps_per_s: float
    real_time_factor: float
    breakdown_s: dict[str, float]


def _drive(env, steps: int, seed: int) -> int:
    obs, info = env.reset(seed=seed)
    resets = 1
    for _ in range(steps):
        obs, reward, terminated, truncated, info = env.step(centre_line_action(info))
        if terminated or truncated:
            obs, info = env.reset()
            resets += 1
    return resets


class Timed:
    """Wraps a bound method and adds its wall time to a counter."""

    def __init__(self, method, totals: dict, key: str) -> None:
        self.method, self.totals, self.key = method, totals, key

    def __call__(self, *args, **kwargs):
        start = time.perf_counter()
        try:
            return self.method(*args, **kwargs)
        finally:
            self.totals[self.key] += time.perf_counter() - start


def bench_mode(mode: str, track: str, steps: int, seed: int, repeats: int) -> BenchResult:
    """Median steps/s over ``repeats`` clean runs, then one instrumented run for the breakdown.

    Episodes end at 600 steps (truncation) so resets are part of the measurement.
    """
    env = gym.make("racing/Track-v0", track=track, observation=mode, max_episode_steps=600)
    _drive(env, 200, seed)  # warm up: world built, caches filled
    rates, resets = [], 0
    for k in range(repeats):
        start = time.perf_counter()
        resets = _drive(env, steps, seed + k)
        rates.append(steps / (time.perf_counter() - start))
    base = env.unwrapped
    totals = {"physics": 0.0, "rays": 0.0, "camera": 0.0}
    base.car.advance = Timed(base.car.advance, totals, "physics")
    base._sonar.read = Timed(base._sonar.read, totals, "rays")
    if base._camera is not None:
        base._camera.capture = Timed(base._camera.capture, totals, "camera")
    start = time.perf_counter()
    _drive(env, steps, seed)
    total = time.perf_counter() - start
    env.close()
    breakdown = {k: v / steps for k, v in totals.items()}
    breakdown["rest"] = total / steps - sum(breakdown.values())
    rate = statistics.median(rates)
    return BenchResult(mode, steps, resets, steps / rate, rate, rate / base.config.control_hz, breakdown)


@contextmanager
def pinned_to_one_core():
    """Run the block on one core (where the OS allows), then restore the affinity; yields the core."""
    if not hasattr(os, "sched_setaffinity"):
        yield None
        return
    before = os.sched_getaffinity(0)
    core = min(before)
    os.sched_setaffinity(0, {core})
    try:
        yield core
    finally:
        os.sched_setaffinity(0, before)


def peak_rss_mb() -> float:
    """The process's peak resident memory so far."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # Linux reports KiB


@dataclass(frozen=True)
class ForwardBench:
    batch: int
    ms_per_batch: float
    ms_per_frame: float
    peak_rss_mb: float  # the process's peak resident memory after this batch size ran


def bench_forward(forward: Callable, batch: int, repeats: int, seed: int = 0) -> ForwardBench:
    """Median time of ``repeats`` calls of ``forward`` on one batch of random 3×64×64 uint8 frame
    stacks, no gradients, after 10 to warm up the allocator and kernels."""
    import numpy as np
    import torch

    frames = torch.from_numpy(np.random.default_rng(seed).integers(0, 256, (batch, 3, 64, 64), dtype=np.uint8))
    times = []
    with torch.no_grad():
        for _ in range(10):
            forward(frames)
        for _ in range(repeats):
            start = time.perf_counter()
            forward(frames)
            times.append(time.perf_counter() - start)
    median = statistics.median(times)
    return ForwardBench(batch, median * 1e3, median * 1e3 / batch, peak_rss_mb())
