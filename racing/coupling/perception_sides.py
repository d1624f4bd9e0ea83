"""The two perception sides coupled training can retrain beside the agent, behind one interface.

- :class:`RayCNNSide`: a SonarNet regresses the rays from the frames
  (:class:`~racing.perception.sonarnet.learner.PerceptionLearner`), supervised by the true rays.
- :class:`SegmenterSide`: a SegNet's map, through the soft Oracle
  (:class:`~racing.perception.segmentation.learner.SegmenterLearner`), supervised by the true
  masks. The rays the camera cannot measure (out of view, or open in the hard cast) come, as
  the shipped driver's do, from each env's bird's-eye memory of the hard Oracle
  (:class:`~racing.perception.oracle.rays.OracleRays`); they carry no gradient. The in-view
  rays the agent acts on in the rollout are the soft ones, so that the rays of a frame are the
  same in the rollout and in the update. They part from the hard rays the scoring driver reads
  only where the map is unsure of a pixel near the cut.

Per step a side gives the rays of some envs' frames and a record (arrays per env) that the
update of those frames needs again; it is told when an env's episode ends.
"""

from __future__ import annotations

import numpy as np
import torch

from racing.agents.policy import SonarAgent
from racing.coupling.oracle_driver import OracleDriver
from racing.coupling.pixel_driver import PixelDriver
from racing.perception.oracle.rays import OracleRays, score_maps
from racing.perception.oracle.soft import soft_rays
from racing.perception.segmentation.learner import SegmenterLearner
from racing.perception.sonarnet.learner import PerceptionLearner


class RayCNNSide:
    def __init__(self, learner: PerceptionLearner) -> None:
        self.learner = learner
        self.model = learner.model

    def rays(self, envs: list[int], frames: np.ndarray, sonar: np.ndarray, yaw_rates: np.ndarray
             ) -> tuple[torch.Tensor, dict[str, np.ndarray]]:
        return self.learner.predict(frames), {}

    def reset(self, env: int) -> None:
        pass

    def predict_for_update(self, frames: np.ndarray, record: dict[str, np.ndarray]) -> torch.Tensor:
        return self.learner.predict_for_update(frames)

    def update(self, rays_grad: torch.Tensor, sonar: np.ndarray, masks: np.ndarray) -> dict:
        """Eq. 2, and the L2 loss to the true rays (the simulator's, the first entries of ``sonar``)."""
        stats = self.learner.update(rays_grad, torch.as_tensor(sonar[:, :rays_grad.shape[1]], dtype=torch.float32))
        return {"cnn_grad_norm": stats["grad_norm"], "cnn_mse": stats["mse"]}

    def driver(self, agent: SonarAgent) -> PixelDriver:
        return PixelDriver(agent, self.model)


class SegmenterSide:
    """``env_config``: the rollout envs' (camera, ray angles, range, speed scale, control rate)."""

    def __init__(self, learner: SegmenterLearner, env_config, angles_deg, n_envs: int) -> None:
        self.learner = learner
        self.model = learner.model
        self.config = learner.config.oracle
        self.memories = [OracleRays(env_config.camera, angles_deg, env_config.max_range_m, self.config)
                         for _ in range(n_envs)]
        self.speed_scale = env_config.speed_scale_mps
        self.dt_s = 1.0 / env_config.control_hz

    def rays(self, envs: list[int], frames: np.ndarray, sonar: np.ndarray, yaw_rates: np.ndarray
             ) -> tuple[torch.Tensor, dict[str, np.ndarray]]:
        """Soft rays of ``frames`` (one per env in ``envs``), the others from each env's memory,
        which this step carries on and writes to."""
        n_rays = len(self.memories[0].angles_deg)
        with torch.no_grad():
            probabilities = torch.softmax(self.model(torch.from_numpy(np.ascontiguousarray(frames))).logits, 1)
            maps = score_maps(probabilities, self.config).numpy()
        remembered = np.zeros((len(envs), n_rays), np.float32)
        open_ = np.zeros((len(envs), n_rays), bool)
        for i, k in enumerate(envs):
            vx, vy = (float(v) * self.speed_scale for v in sonar[i, n_rays:n_rays + 2])
            memory = self.memories[k]
            remembered[i] = memory.rays(maps[i:i + 1], (vx, vy, float(yaw_rates[i])), self.dt_s)
            open_[i] = memory.caster.cast(maps[i:i + 1]).open[0]
        record = {"elsewhere_rays": remembered, "elsewhere": open_}
        with torch.no_grad():
            rays = soft_rays(probabilities, self.learner.oracle.caster, self.config, torch.from_numpy(remembered),
                             open_)
        return rays, record

    def reset(self, env: int) -> None:
        self.memories[env].reset()

    def predict_for_update(self, frames: np.ndarray, record: dict[str, np.ndarray]) -> torch.Tensor:
        return self.learner.predict_for_update(frames, torch.from_numpy(record["elsewhere_rays"]), record["elsewhere"])

    def update(self, rays_grad: torch.Tensor, sonar: np.ndarray, masks: np.ndarray) -> dict:
        """Eq. 2, and the cross-entropy to the true masks."""
        stats = self.learner.update(rays_grad, masks)
        return {"cnn_grad_norm": stats["grad_norm"], "cnn_cross_entropy": stats["cross_entropy"]}

    def driver(self, agent: SonarAgent) -> OracleDriver:
        """The shipped pipeline's driver on the current weights: the hard Oracle, as it drives."""
        return OracleDriver(agent, self.model, self.config)
