"""Train a sonar agent on the rays the Oracle measures, so it meets in training the sensor it drives on.

The shipped agent learned on exact rays. From pixels its forward rays come quantised by the
camera's rows (one row near the horizon spans tens of metres), and it steers at every jump
(``models/pixel-pipeline``). Here each training env renders its camera and the Oracle measures
the rays on the true segmentation's drivability map (``oracle-truth``: the shipped pixel
pipeline's Oracle settings, no segmenter), so the agent trains on that quantisation. Rewards,
terminations and the evaluation callback stay on the true state and the true sonar.
"""

from __future__ import annotations

from pathlib import Path

import racing
from racing.agents.config import AgentConfig
from racing.agents.train import TrainingResult, train_agent
from racing.coupling.oracle_driver import OracleSonar
from racing.perception.oracle.rays import OracleConfig


def oracle_train_env(tracks: list[str], config: AgentConfig, oracle: OracleConfig = OracleConfig()):
    """A training env whose sonar rays are measured by the Oracle on the true segmentation."""
    env = racing.make_env(track=tracks, observation="both", config=config.env, max_episode_steps=config.episode_steps)
    return OracleSonar(env, drivability=None, config=oracle)


def train_on_oracle_rays(config: AgentConfig, out_dir: str | Path, resume: str | Path | None = None,
                         progress: bool = True) -> TrainingResult:
    """:func:`~racing.agents.train.train_agent` with every training env sensing the Oracle's rays."""
    return train_agent(config, out_dir, resume, progress, make_env=oracle_train_env)
