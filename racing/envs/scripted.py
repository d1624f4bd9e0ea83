"""A scripted driver that follows the centre line: a baseline and a known quantity for tests."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from racing.envs.track_env import TrackEnvConfig


def centre_line_action(info: dict, target_speed_mps: float = 18.0) -> np.ndarray:
    """Steer back to the centre line and hold ``target_speed_mps``, from an env's ``info``.

    Works with the default ``steer_accel`` action. Slow enough for every project track's turns.
    """
    steer = -1.6 * info["angle_rad"] - 0.6 * info["track_pos"]
    speed_error = target_speed_mps - info["vx_mps"]
    accel = max(-1.0, min(1.0, 0.3 * speed_error))
    return np.array([max(-1.0, min(1.0, steer)), accel], dtype=np.float32)


@dataclass
class CentreLineDriver:
    """:func:`centre_line_action` as a driver for :func:`racing.evaluation.rollout.evaluate`.

    It reads the pose from ``info`` rather than the observation: a privileged reference driver.
    """

    target_speed_mps: float = 18.0
    env_config: TrackEnvConfig = field(default_factory=TrackEnvConfig)
    observation: str = "sonar"

    def wrap_env(self, env):
        return env

    def reset(self) -> None:
        """Memoryless."""

    def act(self, observation, info: dict) -> np.ndarray:
        return centre_line_action(info, self.target_speed_mps)
