"""racing: a TORCS-style modular driving pipeline on a pybullet track simulator."""

from gymnasium.envs.registration import register

__version__ = "0.1.0"

MAX_EPISODE_STEPS = 6000
"""Registered step limit of ``racing/Track-v0``: 5 simulated minutes at the default 20 Hz."""

register(
    id="racing/Track-v0",
    entry_point="racing.envs.track_env:TrackEnv",
    max_episode_steps=MAX_EPISODE_STEPS,
)
