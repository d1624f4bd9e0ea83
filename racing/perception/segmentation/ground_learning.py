"""Step A of learning D (the paper's §3.2): an actor-critic driver on the segmenter's bottleneck.

The driver sees what the paper's does: the segmenter's latent map of the stacked camera frames
(SegNet's 128×4×4 bottleneck) and a measurement vector (the car's longitudinal and lateral
speed), each through its own small network (two 3×3 convolutions, 32 and 16 channels, then
fully connected; two FC layers of 64 for the measurements), joined and fed to shared FC
layers (256, 128) and the actor and critic branches (64, 16). It is stable-baselines3's A2C
(the synchronous advantage actor-critic) with the paper's settings: 20-step roll-outs,
learning rate 7e-4 falling linearly to 0, entropy coefficient 0.01.

The encoder and bottleneck are the segmenter's own modules, not copies, and learn with the
driver at ``trunk_lr_scale`` of its learning rate: that is how driving shapes the features
step B measures D on. Their batch norm stays in eval mode: statistics of 20 consecutive,
nearly identical frames would overwrite the segmenter's. The reward is the env's (metres of
progress, a penalty when the episode ends off the track), not the paper's CARLA reward;
episodes start anywhere on the lap at 5-20 m/s and end after 500 steps, as the paper's do.
"""

from __future__ import annotations

import time

import gymnasium as gym
import numpy as np
import torch
from gymnasium import spaces
from gymnasium.wrappers import TimeLimit
from stable_baselines3 import A2C
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from torch import nn

from racing.envs.starts import StartConfig
from racing.envs.track_env import TrackEnv, TrackEnvConfig
from racing.envs.wrappers import FrameStack
from racing.perception.segmentation.model import SegNet


class _Trunk(nn.Module):
    """The segmenter's encoder and bottleneck (shared modules) as one network."""

    def __init__(self, model: SegNet) -> None:
        super().__init__()
        self.model = [model]  # a list: not registered twice as a submodule
        self.encoder, self.bottleneck = model.encoder, model.bottleneck

    def forward(self, frames: torch.Tensor) -> torch.Tensor:
        return self.model[0].encode(frames)[0]


class BottleneckExtractor(BaseFeaturesExtractor):
    """(camera frames, measurements) → the segmenter's bottleneck → the driver's features."""

    def __init__(self, observation_space: spaces.Dict, model: SegNet) -> None:
        super().__init__(observation_space, features_dim=128)
        channels = model.config.encoder_channels[-1]
        side = model.config.image_px // 2 ** len(model.config.encoder_channels)
        self.trunk = _Trunk(model)
        self.latent = nn.Sequential(nn.Conv2d(channels, 32, 3, padding=1), nn.ReLU(),
                                    nn.Conv2d(32, 16, 3, padding=1), nn.ReLU(), nn.Flatten(),
                                    nn.Linear(16 * side * side, 256), nn.ReLU())
        n_measurements = observation_space["measurements"].shape[0]
        self.measurements = nn.Sequential(nn.Linear(n_measurements, 64), nn.ReLU(), nn.Linear(64, 64), nn.ReLU())
        self.joint = nn.Sequential(nn.Linear(256 + 64, 256), nn.ReLU(), nn.Linear(256, 128), nn.ReLU())

    def train(self, mode: bool = True):
        super().train(mode)
        self.trunk.eval()  # keep the segmenter's batch-norm statistics
        return self

    def forward(self, observations: dict) -> torch.Tensor:
        latent = self.latent(self.trunk(observations["camera"]))
        return self.joint(torch.cat([latent, self.measurements(observations["measurements"])], dim=1))


class _CameraAndSpeed(gym.ObservationWrapper):
    """``{"camera": stacked frames, "measurements": speeds}`` from an ``observation="both"`` env."""

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        sonar = env.observation_space["sonar"]
        self.n_rays = sonar.shape[0] - 2
        self.observation_space = spaces.Dict({
            "camera": env.observation_space["camera"],
            "measurements": spaces.Box(sonar.low[self.n_rays:], sonar.high[self.n_rays:], dtype=np.float32)})

    def observation(self, observation):
        return {"camera": observation["camera"], "measurements": observation["sonar"][self.n_rays:]}


class _Episodes(BaseCallback):
    """Distance driven (``info["distance_m"]``) of each finished episode."""

    def __init__(self) -> None:
        super().__init__()
        self.distances: list[float] = []

    def _on_step(self) -> bool:
        for done, info in zip(self.locals["dones"], self.locals["infos"]):
            if done:
                self.distances.append(float(info.get("distance_m", 0.0)))
        return True


class _ScaledA2C(A2C):
    """A2C whose optimiser groups keep their ``lr_scale`` under the learning-rate schedule."""

    def _update_learning_rate(self, optimizers) -> None:
        super()._update_learning_rate(optimizers)
        for optimiser in optimizers if isinstance(optimizers, list) else [optimizers]:
            for group in optimiser.param_groups:
                group["lr"] *= group.get("lr_scale", 1.0)


def make_env(config, seed: int) -> gym.Env:
    # anywhere on the lap and already rolling (5-20 m/s, what the turn ahead can hold): a driver of
    # a few thousand steps meets corners and learns steering before it learns to set off
    env_config = TrackEnvConfig(start=StartConfig(anywhere=True, speed_mps=5.0, speed_max_mps=20.0))
    env = TimeLimit(_CameraAndSpeed(FrameStack(TrackEnv(config.rl_track, observation="both", config=env_config), 3)),
                    config.rl_episode_steps)
    env.reset(seed=seed)
    return env


def train_actor_critic(model: SegNet, config, seed: int, threads: int = 1) -> dict:
    """Train a fresh A2C driver for ``config.rl_steps`` env steps on ``model``'s bottleneck,
    updating the shared trunk at ``config.trunk_lr_scale``; what it drove."""
    started = time.perf_counter()
    torch.set_num_threads(threads)
    env = make_env(config, seed)
    lr = config.rl_learning_rate
    before = {k: v.detach().clone() for k, v in model.state_dict().items()}
    agent = _ScaledA2C("MultiInputPolicy", env, n_steps=config.rl_n_steps, learning_rate=lambda progress: lr * progress,
                       ent_coef=config.rl_ent_coef, seed=seed, device="cpu", verbose=0,
                       policy_kwargs={"features_extractor_class": BottleneckExtractor,
                                      "features_extractor_kwargs": {"model": model},
                                      "net_arch": {"pi": [64, 16], "vf": [64, 16]}, "normalize_images": False})
    policy = agent.policy
    model.load_state_dict(before)  # the policy's orthogonal init also re-drew the shared trunk: undo that
    trunk = {id(p) for p in model.encoder.parameters()} | {id(p) for p in model.bottleneck.parameters()}
    for p in policy.parameters():
        if id(p) in trunk:
            p.requires_grad_(config.trunk_lr_scale > 0)
    groups = [{"params": [p for p in policy.parameters() if id(p) in trunk and p.requires_grad],
               "lr_scale": config.trunk_lr_scale},
              {"params": [p for p in policy.parameters() if id(p) not in trunk], "lr_scale": 1.0}]
    policy.optimizer = policy.optimizer_class([g for g in groups if g["params"]], lr=lr, **policy.optimizer_kwargs)
    episodes = _Episodes()
    agent.learn(total_timesteps=config.rl_steps, callback=episodes, progress_bar=False)
    for p in model.parameters():
        p.requires_grad_(True)
    env.close()
    change = sum(float((v.float() - before[k].float()).abs().sum()) for k, v in model.state_dict().items()
                 if v.is_floating_point())
    size = sum(float(v.float().abs().sum()) for v in before.values() if v.is_floating_point())
    distances = episodes.distances
    return {"steps": int(agent.num_timesteps), "episodes": len(distances),
            "mean_distance_m": float(np.mean(distances)) if distances else 0.0,
            "max_distance_m": float(np.max(distances)) if distances else 0.0,
            "trunk_relative_change": change / size if size else 0.0,
            "wall_time_s": round(time.perf_counter() - started, 1)}
