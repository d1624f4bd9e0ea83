"""Record one episode as an MP4: the chase view with the sonar rays and the 64×64 camera inset."""

from __future__ import annotations

import os
import tempfile
from dataclasses import replace
from pathlib import Path

import cv2
from gymnasium.wrappers import TimeLimit

from racing.envs.track_env import TrackEnv
from racing.evaluation.rollout import Driver, EpisodeCap, EpisodeResult, run_episode


class _SonarView:
    """Passes the driver only the part of a ``both`` observation it asked for (a driver of
    ``both`` gets what its own :meth:`Driver.wrap_env` made of it)."""

    def __init__(self, driver: Driver) -> None:
        self.driver = driver

    def reset(self) -> None:
        self.driver.reset()

    def act(self, observation, info):
        part = observation if self.driver.observation == "both" else observation[self.driver.observation]
        return self.driver.act(part, info)


def record_video(driver: Driver, track: str, seed: int, path: str | Path, cap: EpisodeCap = EpisodeCap(),
                 max_seconds: float = 120.0) -> EpisodeResult:
    """Drive one episode (at most ``max_seconds`` simulated) and write it to ``path`` at the control rate."""
    config = replace(driver.env_config, max_laps=cap.max_laps, sensor_noise_std=0.0)
    limit_s = min(cap.max_sim_time_s, max_seconds)
    env = TimeLimit(driver.wrap_env(TrackEnv(track, observation="both", render_mode="rgb_array", config=config)),
                    max_episode_steps=int(round(limit_s * config.control_hz)))
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".mp4")
    os.close(fd)
    writer = None

    def write_frame(env, info) -> None:
        nonlocal writer
        frame = env.render()
        if writer is None:
            height, width = frame.shape[:2]
            writer = cv2.VideoWriter(tmp, cv2.VideoWriter_fourcc(*"mp4v"), config.control_hz, (width, height))
        writer.write(cv2.cvtColor(frame, cv2.COLOR_RGB2BGR))

    try:
        result = run_episode(_SonarView(driver), env, 0, seed, on_step=write_frame)
        writer.release()
        os.chmod(tmp, 0o644)  # mkstemp makes files private
        os.replace(tmp, path)
    finally:
        env.close()
        Path(tmp).unlink(missing_ok=True)
    return result
