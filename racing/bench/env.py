"""``racing bench``: env steps per second and where the time goes, on one core."""

from __future__ import annotations

import datetime
import platform
import statistics
import time
from collections.abc import Callable
from dataclasses import dataclass

import gymnasium as gym

from racing.configuration import ConfigError
from racing.envs.scripted import centre_line_action
from racing.timing import Timed, pinned_to_one_core
from racing.tracks.catalog import resolve_source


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


MODES = ("sonar", "camera", "both")


def report_env(modes: list[str], track: str, steps: int, repeats: int, seed: int,
               log: Callable[[str], None] = print) -> list[BenchResult]:
    """``racing bench``: each observation mode's rate and per-step split, pinned to one core."""
    unknown = [m for m in modes if m not in MODES]
    if unknown:
        raise ConfigError("--modes", f"unknown mode {unknown[0]!r}; use {', '.join(MODES[:-1])} or {MODES[-1]}")
    resolve_source(track)
    results = []
    with pinned_to_one_core() as core:
        log(f"racing bench, {datetime.date.today()}, {platform.machine()}, python {platform.python_version()}, "
            f"pinned to core {core}")
        log(f"track {track}, {steps} steps x {repeats} runs per mode (median), centre-line driver, 600-step episodes")
        log(f"{'mode':<8} {'steps/s':>9} {'real-time':>10} {'resets':>7} | per step, us: "
            f"{'physics':>8} {'rays':>7} {'camera':>7} {'rest':>7}")
        for mode in modes:
            r = bench_mode(mode, track, steps, seed, repeats)
            b = {k: v * 1e6 for k, v in r.breakdown_s.items()}
            log(f"{r.mode:<8} {r.steps_per_s:>9.0f} {r.real_time_factor:>9.0f}x {r.resets:>7} |"
                f"               {b['physics']:>8.1f} {b['rays']:>7.1f} {b['camera']:>7.1f} {b['rest']:>7.1f}")
            results.append(r)
    return results
