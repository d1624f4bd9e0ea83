"""Train a sonar agent on the rays the Oracle measures, so it meets in training the sensor it drives on.

The shipped agent learned on exact rays. From pixels its forward rays come quantised by the
camera's rows (one row near the horizon spans tens of metres), and it steers at every jump
(``models/pixel-pipeline``). Two ways to train on such rays; rewards, terminations and the
evaluation callback stay on the true state and the true sonar in both:

- :data:`ORACLE_TRAINING` (``--sonar-source oracle``): each env renders its camera and the
  Oracle measures the rays on the true segmentation's drivability map (the shipped pixel
  pipeline's Oracle settings, no segmenter): the quantisation without the segmenter's errors.
- :data:`PIXEL_TRAINING` (``--sonar-source pixels``): the rays of the shipped pixel pipeline
  itself, the Oracle on the shipped segmenter's map (as ``--driver pixels`` drives). Each
  process's envs are segmented in one batch a step
  (:class:`~racing.coupling.oracle_vec.OracleSonarVecEnv`), so with ``env_processes = 2`` the
  camera, the segmenter and the Oracle run on both cores.
"""

from __future__ import annotations

from functools import partial

import racing
from racing.agents.config import AgentConfig
from racing.agents.train import TrainingEnvs
from racing.coupling.oracle_driver import OracleSonar
from racing.coupling.oracle_vec import oracle_sonar_group
from racing.envs.wrappers import FrameStack
from racing.perception.oracle.rays import OracleConfig
from racing.shipped import SEGMENTER

N_FRAMES = 3  # the segmenter's stacked frames, as OracleSonar stacks them


def oracle_train_env(tracks: list[str], config: AgentConfig, oracle: OracleConfig = OracleConfig()):
    """A training env whose sonar rays are measured by the Oracle on the true segmentation."""
    env = racing.make_env(track=tracks, observation="both", config=config.env, max_episode_steps=config.episode_steps)
    return OracleSonar(env, drivability=None, config=oracle)


def camera_train_env(tracks: list[str], config: AgentConfig):
    """A training env that gives the sonar vector and its stacked camera frames, for a group
    wrapper to measure the rays on."""
    return FrameStack(racing.make_env(track=tracks, observation="both", config=config.env,
                                      max_episode_steps=config.episode_steps), N_FRAMES)


ORACLE_TRAINING = TrainingEnvs(oracle_train_env)
PIXEL_TRAINING = TrainingEnvs(camera_train_env, partial(oracle_sonar_group, SEGMENTER))
