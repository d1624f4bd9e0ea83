"""Roll-out distance: drive episodes with a :class:`Driver` and record how far each got.

Distance is the env's net progress along the centre line (``info["distance_m"]``), not the
odometer, so circling, reversing or cutting corners earns nothing. Every episode is capped by
:class:`EpisodeCap` (3 laps or 20 simulated minutes by default), so the maximum is bounded and
comparable across tracks. Each episode also records its lap times, the reference laps of its car
(:mod:`racing.evaluation.reference`) and, for ``EpisodeCap(drive_on=True)``, where a car that
leaves the road drives on, how often it did (seed 000's infraction metrics, after CARLA's).
"""

from __future__ import annotations

import math
import multiprocessing
import os
from dataclasses import dataclass, replace
from typing import Callable, Protocol, Sequence

import numpy as np
from gymnasium.wrappers import TimeLimit
from tqdm import tqdm

from racing.envs.track_env import TrackEnv, TrackEnvConfig
from racing.evaluation.reference import reference_lap


class Driver(Protocol):
    """Anything that drives: an agent on sonar, a CNN-fed agent, a scripted controller."""

    observation: str  # the env observation it needs: "sonar", "camera" or "both"
    env_config: TrackEnvConfig  # the env it expects (sensors, action, control rate)

    def wrap_env(self, env):
        """The env as this driver senses it: ``env`` itself, or wrapped (CNN-predicted rays)."""

    def reset(self) -> None:
        """Forget the last episode (frame history and the like)."""

    def act(self, observation, info: dict) -> np.ndarray:
        """The action for this step."""


OFF_TRACK_MERGE_S = 2.0
"""Off-track steps less than this far apart are one event (seed 000's timer): a car that touches
the grass three times along one kerb made one mistake."""


@dataclass(frozen=True)
class EpisodeCap:
    max_laps: int = 3
    max_sim_time_s: float = 1200.0
    drive_on: bool = False  # True: leaving the road does not end the episode; a barrier does


@dataclass(frozen=True)
class EpisodeResult:
    track: str
    split: str
    episode: int
    seed: int
    distance_m: float
    laps: int
    end: str  # off_track, crashed, stuck, backwards, lap_limit or time_limit
    sim_time_s: float
    steps: int
    lap_length_m: float
    steer_change: float  # mean absolute change of the (clipped) steering action from one step to the next, 0-2
    lap_times_s: tuple[float, ...]  # each completed lap's, the first from rest (to the step it completed on)
    reference_lap_s: float  # the car's centre-line reference: a flying lap
    reference_standing_lap_s: float  # and the first lap, from rest
    off_track_events: int  # footprint off the drivable surface, touches within OFF_TRACK_MERGE_S merged
    barrier_contacts: int  # 1 if the episode ended on a barrier

    @property
    def mean_speed_mps(self) -> float:
        return self.distance_m / self.sim_time_s if self.sim_time_s > 0 else 0.0

    @property
    def reference_times_s(self) -> tuple[float, ...]:
        """The reference for each completed lap: the first from rest, the rest flying."""
        return tuple(self.reference_standing_lap_s if k == 0 else self.reference_lap_s
                     for k in range(len(self.lap_times_s)))

    def drive_share(self, cap: EpisodeCap) -> float:
        """The share of the capped episode driven: 1 unless it ended early, then the larger of the
        shares of the lap cap and of the time cap it got through."""
        if self.end in ("lap_limit", "time_limit"):
            return 1.0
        return min(1.0, max(self.distance_m / (cap.max_laps * self.lap_length_m), self.sim_time_s / cap.max_sim_time_s,
                            0.0))


def make_eval_env(driver: Driver, track: str, cap: EpisodeCap, render_mode: str | None = None):
    """The env ``driver`` was trained in, from the start line and without sensor noise (its
    training-only fields reset), capped by ``cap``."""
    config = replace(driver.env_config.for_evaluation(cap.max_laps), off_track_terminates=not cap.drive_on)
    env = TrackEnv(track, observation=driver.observation, render_mode=render_mode, config=config)
    return TimeLimit(driver.wrap_env(env), max_episode_steps=int(round(cap.max_sim_time_s * config.control_hz)))


def run_episode(driver: Driver, env, episode: int, seed: int,
                on_step: Callable[[object, dict], None] | None = None) -> EpisodeResult:
    """Drive one episode from ``env.reset(seed=seed)`` until it terminates or is truncated.

    Besides the distance it measures how steadily the driver steers (``steer_change``): a policy
    that weaves changes its steering by far more per step than one that holds a line. A lap's
    time is taken at the step its count goes up (within one control step); an off-track event
    starts at an off-track step more than :data:`OFF_TRACK_MERGE_S` after the last one."""
    driver.reset()
    observation, info = env.reset(seed=seed)
    steps = 0
    steer_changes = 0.0
    last_steer = None
    lap_ends = [0.0]
    off_track_events = 0
    last_off_track_s = -math.inf
    while True:
        action = driver.act(observation, info)
        steer = float(np.clip(np.asarray(action, dtype=np.float64).reshape(-1)[0], -1.0, 1.0))
        if last_steer is not None:
            steer_changes += abs(steer - last_steer)
        last_steer = steer
        observation, _, terminated, truncated, info = env.step(action)
        steps += 1
        if info["laps"] >= len(lap_ends):
            lap_ends.append(info["sim_time_s"])
        if info["off_track"]:
            if info["sim_time_s"] - last_off_track_s > OFF_TRACK_MERGE_S:
                off_track_events += 1
            last_off_track_s = info["sim_time_s"]
        if on_step is not None:
            on_step(env, info)
        if terminated or truncated:
            break
    end = info["termination"] or info["truncation"] or "time_limit"
    loaded = env.unwrapped.track
    reference = reference_lap(loaded, env.unwrapped.config.car)
    return EpisodeResult(track=loaded.name, split=loaded.split, episode=episode, seed=seed,
                         distance_m=float(info["distance_m"]), laps=int(info["laps"]), end=end,
                         sim_time_s=float(info["sim_time_s"]), steps=steps, lap_length_m=float(loaded.length_m),
                         steer_change=steer_changes / max(steps - 1, 1),
                         lap_times_s=tuple(float(b - a) for a, b in zip(lap_ends, lap_ends[1:])),
                         reference_lap_s=reference.lap_s, reference_standing_lap_s=reference.standing_lap_s,
                         off_track_events=off_track_events, barrier_contacts=int(end == "crashed"))


def episode_seed(seed: int, episode: int) -> int:
    """Episode ``episode`` of every track starts from the same seed: tracks are comparable."""
    return seed + episode


class _Worker:
    """One process's driver and envs (one per track, reused across its episodes)."""

    def __init__(self, make_driver: Callable[[], Driver], cap: EpisodeCap) -> None:
        self.driver = make_driver()
        self.cap = cap
        self.envs: dict[str, object] = {}

    def __call__(self, task: tuple[str, int, int]) -> EpisodeResult:
        track, episode, seed = task
        if track not in self.envs:
            self.envs[track] = make_eval_env(self.driver, track, self.cap)
        return run_episode(self.driver, self.envs[track], episode, seed)

    def close(self) -> None:
        for env in self.envs.values():
            env.close()


_worker: _Worker | None = None


def _init_worker(make_driver, cap) -> None:
    global _worker
    import torch

    torch.set_num_threads(1)
    _worker = _Worker(make_driver, cap)


def _run_task(task):
    return _worker(task)


def evaluate(make_driver: Callable[[], Driver], tracks: Sequence[str], episodes: int, seed: int = 0,
             cap: EpisodeCap = EpisodeCap(), workers: int | None = None, progress: bool = True,
             ray: str | None = None) -> list[EpisodeResult]:
    """``episodes`` episodes on each of ``tracks``, in ``workers`` processes (the cores by default).

    ``make_driver`` builds the driver once per process; with several workers it must pickle
    (a module-level function or a ``functools.partial`` of one). Results come back in task order
    and do not depend on the number of workers. With ``ray`` (``auto`` or a cluster's address,
    :mod:`racing.distributed`) the workers are Ray actors, the cluster's CPUs by default.
    """
    tasks = [(track, k, episode_seed(seed, k)) for track in tracks for k in range(episodes)]
    if ray is not None:
        from racing.distributed import connect, on_actors

        connect(ray)  # before the bar: an address where nothing answers is one line
        found: list = [None] * len(tasks)
        with tqdm(total=len(tasks), desc="episodes", unit="ep", disable=not progress) as bar:
            for k, result in on_actors(ray, _Worker, (make_driver, cap), tasks, workers):
                found[k] = result
                bar.update()
        return found
    workers = min(workers or os.cpu_count() or 1, len(tasks))
    bar = tqdm(total=len(tasks), desc="episodes", unit="ep", disable=not progress)
    results: list[EpisodeResult] = []
    if workers <= 1:
        worker = _Worker(make_driver, cap)
        try:
            for task in tasks:
                results.append(worker(task))
                bar.update()
        finally:
            worker.close()
            bar.close()
        return results
    context = multiprocessing.get_context("spawn")
    with context.Pool(workers, initializer=_init_worker, initargs=(make_driver, cap)) as pool:
        for result in pool.imap(_run_task, tasks):
            results.append(result)
            bar.update()
    bar.close()
    return results


def trace_episode(driver: Driver, track: str, cap: EpisodeCap, seed: int = 0) -> tuple[EpisodeResult, np.ndarray]:
    """Episode 0 of ``seed`` on ``track`` and its trace: (steps, 2) net distance [m] and speed
    [m/s] after each step."""
    trace = []
    env = make_eval_env(driver, track, cap)
    try:
        result = run_episode(driver, env, 0, episode_seed(seed, 0),
                             on_step=lambda _, info: trace.append((info["distance_m"], info["speed_mps"])))
    finally:
        env.close()
    return result, np.array(trace, dtype=np.float64).reshape(-1, 2)
