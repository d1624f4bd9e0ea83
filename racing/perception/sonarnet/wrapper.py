"""Plug and play: an env wrapper that hands a sonar driver the CNN's rays instead of the true ones."""

from __future__ import annotations

import gymnasium as gym
import torch
from gymnasium import spaces

from racing.envs.wrappers import FrameStack
from racing.perception.sonarnet.model import SonarNet


class PerceivedSonar(gym.Wrapper):
    """Observation: the sonar vector with its rays predicted from the last frames by ``model``.

    Wraps a ``racing/Track-v0`` env with ``observation="both"`` (its camera is frame-stacked
    here). The speeds (and pose, if present) stay the car's own measurements; only the rays,
    which a real car would need a range sensor for, come from pixels. ``info["true_sonar"]``
    keeps the true vector, ``info["frames"]`` the stacked frames the CNN saw.
    """

    def __init__(self, env: gym.Env, model: SonarNet) -> None:
        if not (isinstance(env.observation_space, spaces.Dict) and {"sonar", "camera"} <= set(env.observation_space.spaces)):
            raise ValueError("PerceivedSonar needs an env with observation='both'")
        n_frames = model.config.n_frames
        if env.observation_space["camera"].shape[0] != n_frames:
            env = FrameStack(env, n_frames)
        super().__init__(env)
        sonar = env.observation_space["sonar"]
        if sonar.shape[0] < model.config.n_rays:
            raise ValueError(f"the CNN predicts {model.config.n_rays} rays; the env's sonar has {sonar.shape[0]} values")
        self.model = model.eval()
        self.observation_space = sonar
        self.n_rays = model.config.n_rays

    def _perceive(self, observation: dict, info: dict):
        frames = observation["camera"]
        with torch.no_grad():
            rays = self.model(torch.from_numpy(frames[None]))[0].numpy()
        sonar = observation["sonar"].copy()
        sonar[:self.n_rays] = rays
        return sonar, {**info, "true_sonar": observation["sonar"], "frames": frames}

    def reset(self, **kwargs):
        return self._perceive(*self.env.reset(**kwargs))

    def step(self, action):
        observation, reward, terminated, truncated, info = self.env.step(action)
        sonar, info = self._perceive(observation, info)
        return sonar, reward, terminated, truncated, info

