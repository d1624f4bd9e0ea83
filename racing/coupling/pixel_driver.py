"""Pixel drivers: a sonar agent fed rays perceived from the camera.

Two perception paths give the rays. A ray CNN (SonarNet) regresses them from the frames
(:class:`PixelDriver`, through :class:`PerceivedSonar`); a segmenter (SegNet) segments the frames
and the Oracle measures the rays on its drivability map
(:class:`~racing.coupling.oracle_driver.OracleDriver`). :func:`load_pixel_driver` picks the path
from the checkpoint. The shipped pixel pipeline is the shipped sonar agent fine-tuned on the
Oracle's rays (``racing train-agent --sonar-source oracle``), driving on the Oracle's rays from the shipped
CE segmenter: chosen on the `val` circuits, where it laps 9 of 9, the shipped agent on the same
rays 8 and the ray CNNs' pipeline 1 (``models/pixel-pipeline``).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from racing.agents.policy import SonarAgent
from racing.coupling.oracle_driver import OracleDriver
from racing.perception.oracle.rays import OracleConfig
from racing.perception.common.checkpoint import PerceptionCheckpointError, load_perception, read_perception_metadata
from racing.perception.common.encoder import fused_for_inference
from racing.perception.sonarnet.model import SonarNet
from racing.perception.segmentation.model import is_segmenter
from racing.perception.sonarnet.wrapper import PerceivedSonar
from racing.shipped import PIXEL_PIPELINE_AGENT, RAY_CNN_AGENT
from racing.sim.sensors import ray_angles

class PixelDriver:
    """Drives from the camera: frames → SonarNet → rays (+ measured speed) → the sonar agent."""

    observation = "both"

    def __init__(self, agent: SonarAgent, model: SonarNet) -> None:
        if model.config.n_rays != agent.num_rays:
            raise PerceptionCheckpointError(f"the CNN predicts {model.config.n_rays} rays; the agent reads "
                                            f"{agent.num_rays}")
        self.agent = agent
        self.model = model
        self.env_config = agent.env_config

    @classmethod
    def load(cls, agent_path: str | Path, perception_path: str | Path) -> "PixelDriver":
        model, metadata = load_perception(perception_path)
        agent = SonarAgent.load(agent_path)
        angles = metadata.get("ray_angles_deg")
        env_angles = [float(a) for a in ray_angles(agent.env_config.ray_angles)]
        if angles is not None and (len(angles) != len(env_angles) or not np.allclose(angles, env_angles)):
            raise PerceptionCheckpointError(f"{perception_path}: trained for ray angles {angles}; the agent "
                                            f"{agent_path} reads {list(env_angles)}")
        return cls(agent, fused_for_inference(model))

    def wrap_env(self, env):
        return PerceivedSonar(env, self.model)

    def reset(self) -> None:
        self.agent.reset()

    def act(self, observation: np.ndarray, info: dict) -> np.ndarray:
        return self.agent.act(observation, info)


def load_pixel_driver(agent_path: str | Path | None, perception_path: str | Path, ray_cast: str | None = None):
    """The pixel driver of a perception checkpoint: a segmenter drives through the Oracle (its
    in-view rays by ``ray_cast``, hard by default), a ray CNN through its predicted rays.
    ``agent_path=None``: the pixel pipeline's agent on a segmenter's rays, the agent the ray
    CNNs were trained for on a CNN's."""
    if is_segmenter(read_perception_metadata(perception_path)):
        config = OracleConfig() if ray_cast is None else OracleConfig(ray_cast=ray_cast)
        return OracleDriver.load(agent_path or PIXEL_PIPELINE_AGENT, perception_path, config)
    if ray_cast is not None:
        raise PerceptionCheckpointError(f"--ray-cast: {perception_path} is a ray CNN, which regresses its rays; "
                                        "the Oracle's cast is for segmenters")
    return PixelDriver.load(agent_path or RAY_CNN_AGENT, perception_path)
