"""Wrappers for ``racing/Track-v0``."""

from __future__ import annotations

from collections import deque

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from racing.envs.track_env import sonar_mirror
from racing.sim.sensors import mirror_symmetric


class FrameStack(gym.ObservationWrapper):
    """Stack the last ``n_frames`` camera frames on the channel axis: (1, 64, 64) → (3, 64, 64).

    Works on the ``"camera"`` observation and on the ``"camera"`` key of ``"both"``. After a
    reset the first frame fills every slot.
    """

    def __init__(self, env: gym.Env, n_frames: int = 3) -> None:
        super().__init__(env)
        if n_frames < 1:
            raise ValueError(f"n_frames must be at least 1, not {n_frames}")
        self.n_frames = n_frames
        space = env.observation_space
        self._dict = isinstance(space, spaces.Dict)
        camera = space["camera"] if self._dict else space
        if not (isinstance(camera, spaces.Box) and len(camera.shape) == 3 and camera.shape[0] == 1):
            raise ValueError("FrameStack needs a camera observation of shape (1, H, W)")
        stacked = spaces.Box(0, 255, (n_frames, *camera.shape[1:]), dtype=camera.dtype)
        self.observation_space = spaces.Dict({**space.spaces, "camera": stacked}) if self._dict else stacked
        self._frames: deque[np.ndarray] = deque(maxlen=n_frames)

    def reset(self, *, seed=None, options=None):
        obs, info = self.env.reset(seed=seed, options=options)
        frame = obs["camera"] if self._dict else obs
        self._frames.clear()
        self._frames.extend([frame] * self.n_frames)
        return self._stacked(obs), info

    def observation(self, observation):
        self._frames.append(observation["camera"] if self._dict else observation)
        return self._stacked(observation)

    def _stacked(self, observation):
        stacked = np.concatenate(self._frames, axis=0)
        if self._dict:
            return {**observation, "camera": stacked}
        return stacked


class MirroredEpisodes(gym.Wrapper):
    """Show a share of episodes in their mirror image: the sonar rays reversed, the lateral speed
    (and with ``include_pose`` the angle and lateral position) negated, the steering negated.

    The car and the sensors are left-right symmetric, so a mirrored episode is the episode the
    mirror-image track would give: a policy trained on both sees each left turn also as a right
    turn. Needs the sonar observation with ray angles symmetric about the heading. Each reset
    draws from the env's ``np_random``; ``info["mirrored"]`` says which way an episode is shown.
    """

    def __init__(self, env: gym.Env, share: float) -> None:
        super().__init__(env)
        if not 0.0 <= share <= 1.0:
            raise ValueError(f"mirror share must be in [0, 1], not {share}")
        angles = env.unwrapped.ray_angles_deg
        if env.unwrapped.observation_mode != "sonar":
            raise ValueError("MirroredEpisodes needs the sonar observation")
        if not mirror_symmetric(angles):
            raise ValueError(f"MirroredEpisodes needs ray angles symmetric about 0°, not {list(angles)}")
        self.share = share
        order, sign = sonar_mirror(len(angles), env.unwrapped.config.include_pose)
        self._order = np.asarray(order)
        self._sign = np.asarray(sign, dtype=np.float32)
        self.mirrored = False

    def reset(self, *, seed=None, options=None):
        obs, info = self.env.reset(seed=seed, options=options)
        self.mirrored = bool(self.share > 0.0 and self.np_random.random() < self.share)
        return self._observe(obs), {**info, "mirrored": self.mirrored}

    def step(self, action):
        action = np.array(action, dtype=np.float32)
        if self.mirrored:
            action[0] = -action[0]  # steering is the first component of every action layout
        obs, reward, terminated, truncated, info = self.env.step(action)
        return self._observe(obs), reward, terminated, truncated, {**info, "mirrored": self.mirrored}

    def _observe(self, obs: np.ndarray) -> np.ndarray:
        return obs[self._order] * self._sign if self.mirrored else obs
