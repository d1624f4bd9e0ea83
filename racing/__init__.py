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


def make_env(**kwargs):
    """``gymnasium.make("racing/Track-v0", **kwargs)``, importable by name.

    Pass ``functools.partial(racing.make_env, track=...)`` to ``SubprocVecEnv`` with the spawn
    start method: the child process then imports ``racing``, which registers the id.
    """
    import gymnasium

    return gymnasium.make("racing/Track-v0", **kwargs)
