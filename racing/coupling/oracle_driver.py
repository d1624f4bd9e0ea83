"""The Oracle as a driver: frames → segmenter → drivability map → rays measured on it → the sonar agent.

With a segmenter it is the pixel driver ``pixels``: its rays come from a segmenter checkpoint's
class probabilities (:class:`~racing.perception.oracle.rays.OracleRays`). While driving, the
segmenter, the reduce and the smoothing run as one ONNX Runtime graph on one core
(:mod:`racing.perception.segmentation.runtime`, :mod:`racing.perception.oracle.runtime`), and
the rays are a table lookup on its map. ``oracle-truth`` is a diagnostic, not a
pixel driver: the same path fed the env's true segmentation (``info["segmentation"]``) as a
perfect segmenter's one-hot, the upper bound of what rays measured on a map can give.
"""

from __future__ import annotations

from pathlib import Path

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from racing.agents.policy import SonarAgent
from racing.envs.wrappers import FrameStack
from racing.perception.common.checkpoint import PerceptionCheckpointError, load_perception
from racing.perception.oracle.rays import OracleConfig, OracleRays, truth_maps
from racing.perception.oracle.runtime import with_drivability
from racing.perception.segmentation.runtime import GraphRuntime, segnet_graph
from racing.shipped import SEGMENTER

# oracle-truth's: the true one-hot has no noise for smoothing to remove, and smoothing would only
# pull the kerb (0.7) to grass edges inward, half a pixel at sigma 1
TRUTH_CONFIG = OracleConfig(smoothing_sigma_px=0.0)


class OracleSonar(gym.Wrapper):
    """Observation: the sonar vector with its rays measured on the Oracle's map.

    Wraps a ``racing/Track-v0`` env with ``observation="both"`` (frames stacked here for the
    segmenter). The speeds stay the car's own measurements, and the memory grid is carried by
    them and the yaw rate, read from the car as a gyro would (the one reading taken beyond the
    observation). ``drivability``: frames (N, 3, H, W) uint8 to drivability maps (N, H, W), the
    segmenter with the Oracle's reduce and smoothing as one graph (a :class:`GraphRuntime`);
    ``None`` reads the true segmentation instead of segmenting.
    ``info["true_sonar"]`` keeps the true vector, ``info["frames"]`` the stacked frames seen
    (as the ray CNN's wrapper does, so telemetry keeps a pixel driver's last frames).
    """

    def __init__(self, env: gym.Env, drivability, config: OracleConfig, head=None, n_frames: int = 3) -> None:
        if not (isinstance(env.observation_space, spaces.Dict) and {"sonar", "camera"} <= set(env.observation_space.spaces)):
            raise ValueError("OracleSonar needs an env with observation='both'")
        if env.observation_space["camera"].shape[0] != n_frames:
            env = FrameStack(env, n_frames)
        super().__init__(env)
        base = env.unwrapped
        c = base.config
        self.drivability = drivability
        self.config = config
        self.oracle = OracleRays(c.camera, base.ray_angles_deg, c.max_range_m, config, head)
        self.n_rays = len(base.ray_angles_deg)
        self.speed_scale = c.speed_scale_mps
        self.dt_s = 1.0 / c.control_hz
        self.observation_space = env.observation_space["sonar"]

    def score_map(self, observation: dict, info: dict) -> np.ndarray:
        """This frame's drivability map (1, H, W)."""
        if self.drivability is None:
            return truth_maps(info["segmentation"][None], self.config).numpy()
        return self.drivability(observation["camera"][None])

    def _perceive(self, observation: dict, info: dict):
        sonar = observation["sonar"].copy()
        vx, vy = (float(v) * self.speed_scale for v in sonar[self.n_rays:self.n_rays + 2])
        motion = (vx, vy, float(self.env.unwrapped.car.state.r))
        score_map = self.score_map(observation, info)
        sonar[:self.n_rays] = self.oracle.rays(score_map, motion, self.dt_s, observation["camera"])
        return sonar, {**info, "true_sonar": observation["sonar"], "frames": observation["camera"],
                       "score_map": score_map[0]}

    def reset(self, **kwargs):
        self.oracle.reset()
        return self._perceive(*self.env.reset(**kwargs))

    def step(self, action):
        observation, reward, terminated, truncated, info = self.env.step(action)
        sonar, info = self._perceive(observation, info)
        return sonar, reward, terminated, truncated, info


class OracleDriver:
    """The sonar agent on the Oracle's rays; ``segmenter=None``: on the true segmentation's (oracle-truth)."""

    observation = "both"

    def __init__(self, agent: SonarAgent, segmenter=None, config: OracleConfig = OracleConfig(), head=None) -> None:
        self.agent = agent
        self.drivability = None if segmenter is None else GraphRuntime(with_drivability(segnet_graph(segmenter),
                                                                                        config))
        self.config = config
        self.head = head
        self.env_config = agent.env_config

    @classmethod
    def load(cls, agent_path: str | Path, segmenter_path: str | Path | None, config: OracleConfig | None = None,
             head_path: str | Path | None = None) -> "OracleDriver":
        """``segmenter_path=None``: the oracle-truth diagnostic (with :data:`TRUTH_CONFIG` unless
        ``config`` is given). ``head_path``: a SonarNet for ``out_of_view="head"``."""
        if config is None:
            config = TRUTH_CONFIG if segmenter_path is None else OracleConfig()
        from racing.perception.segmentation.model import load_segmenter

        if segmenter_path is not None and Path(segmenter_path) == SEGMENTER and not SEGMENTER.is_file():
            raise PerceptionCheckpointError(f"{SEGMENTER}: no segmenter has shipped yet; give one with "
                                            "--perception, or drive oracle-truth (the true segmentation, a diagnostic)")
        agent = SonarAgent.load(agent_path)
        segmenter = load_segmenter(segmenter_path)[0] if segmenter_path is not None else None
        head = None
        if config.out_of_view == "head":
            if head_path is None:
                raise PerceptionCheckpointError("out_of_view='head' needs a ray CNN checkpoint")
            head, _ = load_perception(head_path)
            if head.config.n_rays != agent.num_rays:
                raise PerceptionCheckpointError(f"{head_path}: predicts {head.config.n_rays} rays; the agent "
                                                f"reads {agent.num_rays}")
        return cls(agent, segmenter, config, head)

    def wrap_env(self, env):
        return OracleSonar(env, self.drivability, self.config, self.head)

    def reset(self) -> None:
        self.agent.reset()

    def act(self, observation: np.ndarray, info: dict) -> np.ndarray:
        return self.agent.act(observation, info)
