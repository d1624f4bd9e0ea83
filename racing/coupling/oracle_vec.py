"""The Oracle's sonar for a vector of envs: one segmenter call a step over every env's frames.

:class:`~racing.coupling.oracle_driver.OracleSonar` segments each env's frame on its own, so a
process stepping several envs calls the segmenter once per env. :class:`OracleSonarVecEnv` is
the same sensor as a ``VecEnvWrapper``: after the envs step it stacks their frames (and, where
an episode just ended, its last frame) into one batch for the drivability graph, then measures
each env's rays on its map with that env's own Oracle state (its ground memory). The rays are
those of ``OracleSonar`` on the same envs, up to the graph's float rounding over a batch
(``tests/coupling/test_oracle_vec.py`` holds the two together). Rewards, dones and infos pass
through unchanged: the learner is scored on the true state.
"""

from __future__ import annotations

import numpy as np
from gymnasium import spaces
from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper

from racing.perception.oracle.rays import OracleConfig, OracleRays
from racing.perception.oracle.runtime import with_drivability
from racing.perception.segmentation.model import load_segmenter
from racing.perception.segmentation.runtime import GraphRuntime, segnet_graph


class OracleSonarVecEnv(VecEnvWrapper):
    """Observations: each env's sonar vector with its rays measured by the Oracle on the map of
    ``drivability`` (frames (N, n_frames, H, W) uint8 → maps (N, H, W), as for ``OracleSonar``).

    ``venv``'s envs are ``racing/Track-v0`` with ``observation="both"`` and their camera frames
    stacked (:class:`~racing.envs.wrappers.FrameStack`), all with one env config. Each env's
    memory grid is carried by its own speeds (the sonar vector's) and yaw rate
    (``info["yaw_rate_rps"]``), as ``OracleSonar`` carries it; an episode's terminal observation
    (``info["terminal_observation"]``) is measured before that env's Oracle is reset.
    """

    def __init__(self, venv: VecEnv, drivability, config: OracleConfig = OracleConfig()) -> None:
        space = venv.observation_space
        if not (isinstance(space, spaces.Dict) and {"sonar", "camera"} <= set(space.spaces)):
            raise ValueError("OracleSonarVecEnv needs envs with observation='both'")
        env_configs, angles = venv.get_attr("config"), venv.get_attr("ray_angles_deg")
        if any(c != env_configs[0] for c in env_configs) or any(list(a) != list(angles[0]) for a in angles):
            raise ValueError("OracleSonarVecEnv needs envs of one env config")
        c = env_configs[0]
        super().__init__(venv, observation_space=space["sonar"])
        self.drivability = drivability
        self.oracles = [OracleRays(c.camera, angles[0], c.max_range_m, config) for _ in range(venv.num_envs)]
        self.n_rays = len(angles[0])
        self.speed_scale = c.speed_scale_mps
        self.dt_s = 1.0 / c.control_hz

    def _measured(self, env: int, sonar: np.ndarray, frames: np.ndarray, score_map: np.ndarray,
                  yaw_rate_rps: float) -> np.ndarray:
        """Env ``env``'s sonar vector with its rays measured on ``score_map`` (H, W)."""
        sonar = sonar.copy()
        vx, vy = (float(v) * self.speed_scale for v in sonar[self.n_rays:self.n_rays + 2])
        sonar[:self.n_rays] = self.oracles[env].rays(score_map[None], (vx, vy, yaw_rate_rps), self.dt_s, frames)
        return sonar

    def reset(self) -> np.ndarray:
        observations = self.venv.reset()
        maps = self.drivability(observations["camera"])
        for oracle in self.oracles:
            oracle.reset()
        return np.stack([self._measured(i, observations["sonar"][i], observations["camera"][i], maps[i],
                                        info["yaw_rate_rps"]) for i, info in enumerate(self.venv.reset_infos)])

    def step_wait(self):
        observations, rewards, dones, infos = self.venv.step_wait()
        ended = np.flatnonzero(dones)
        terminal = [infos[i]["terminal_observation"] for i in ended]
        frames = observations["camera"]
        if len(ended):
            frames = np.concatenate([frames, np.stack([t["camera"] for t in terminal])])
        maps = self.drivability(frames)
        n = self.num_envs
        for k, (i, last) in enumerate(zip(ended, terminal)):  # an episode's end, then the next one's start
            infos[i]["terminal_observation"] = self._measured(i, last["sonar"], last["camera"], maps[n + k],
                                                              infos[i]["yaw_rate_rps"])
            self.oracles[i].reset()
        reset_infos = self.venv.reset_infos
        sonar = np.stack([self._measured(i, observations["sonar"][i], observations["camera"][i], maps[i],
                                         (reset_infos[i] if dones[i] else infos[i])["yaw_rate_rps"])
                          for i in range(n)])
        return sonar, rewards, dones, infos


def segmenter_drivability(segmenter_path, config: OracleConfig = OracleConfig()) -> GraphRuntime:
    """The fast path from frames to drivability maps: a segmenter checkpoint's graph with the
    Oracle's reduce and smoothing, on one core (as ``--driver pixels`` drives)."""
    return GraphRuntime(with_drivability(segnet_graph(load_segmenter(segmenter_path)[0]), config))


def oracle_sonar_group(segmenter_path, venv: VecEnv, config: OracleConfig = OracleConfig()) -> OracleSonarVecEnv:
    """``venv`` sensing the Oracle's rays on the segmenter's maps; ``partial(oracle_sonar_group, path)``
    is a picklable group wrapper (:class:`~racing.envs.vector.GroupedVecEnv`'s ``wrap_group``):
    each process loads its own segmenter."""
    return OracleSonarVecEnv(venv, segmenter_drivability(segmenter_path, config), config)
