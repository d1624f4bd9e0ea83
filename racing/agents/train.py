"""Train a sonar agent with stable-baselines3: the loop is the library's, the bookkeeping is ours.

Envs step in this process (``DummyVecEnv``), or with ``env_processes`` in groups side by side
(:class:`~racing.envs.vector.GroupedVecEnv`, the same numbers bit for bit). Training logs
to TensorBoard and CSV under ``out_dir/logs``, drives the config's ``eval_tracks`` every
``eval_every_steps`` and keeps ``best.zip`` (highest mean distance there, ties to the faster), and
writes ``last.zip`` every ``checkpoint_every_steps`` and at the end (with ``keep_eval_checkpoints``,
also every evaluated policy as ``evaluated/step-N.zip``).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3 import A2C, PPO
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.logger import CSVOutputFormat, Logger, TensorBoardOutputFormat
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.utils import LinearSchedule
from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize
from tqdm import tqdm

import racing
from racing.agents.checkpoint import (CheckpointError, describe, parameters_finite, read_checkpoint,
                                      read_metadata, restore_weights, save_checkpoint)
from racing.agents.config import AgentConfig, ConfigError
from racing.agents.policy import SonarAgent, policy_class, policy_kwargs
from racing.envs.vector import GroupedVecEnv, GroupWrapper
from racing.errors import TrainingDiverged
from racing.evaluation.rollout import EpisodeCap, evaluate
from racing.tracks.catalog import resolve_source

ALGORITHM_CLASSES = {"ppo": PPO, "a2c": A2C}
TrainEnvFactory = Callable[[list[str], AgentConfig], gym.Env]
POLICY_FIELDS = ("algorithm", "hidden_sizes", "use_sde", "ray_features", "mirror_symmetric")
"""What a resumed run must share with its checkpoint besides the env's driving fields: the policy's layout."""


EVAL_KEY = "eval"
"""The ``racing.json`` entry of a checkpoint's result on the eval tracks."""


@dataclass
class TrainingResult:
    last_path: Path
    best_path: Path | None
    best_eval_mean_m: float | None  # the best mean distance on the config's eval_tracks
    num_timesteps: int
    wall_time_s: float


def check_train_tracks(config: AgentConfig) -> None:
    """Only train-split tracks may be trained on: the dev and test tracks stay unseen."""
    for source in config.train_tracks:
        split = resolve_source(source).split
        if split != "train":
            raise ConfigError("train_tracks", f"{source!r} is a {split} track; train only on train tracks")


def track_sources_per_env(config: AgentConfig) -> list[list[str]]:
    """Each env's tracks: ``procedural_share`` of the envs draw procedural tracks, the rest the train tracks."""
    n_procedural = round(config.n_envs * config.procedural_share) if config.procedural else 0
    if config.train_tracks:
        n_procedural = min(n_procedural, config.n_envs - 1)
    else:
        n_procedural = config.n_envs
    return [config.procedural_pool()] * n_procedural + [list(config.train_tracks)] * (config.n_envs - n_procedural)


def sonar_train_env(tracks: list[str], config: AgentConfig):
    """A training env that senses the true sonar: the default of :func:`train_agent`'s ``make_env``."""
    return racing.make_env(track=tracks, observation="sonar", config=config.env, max_episode_steps=config.episode_steps)


@dataclass(frozen=True)
class TrainingEnvs:
    """What the training envs sense. ``make_env(tracks, config)`` builds each env; ``wrap_group``,
    if given, wraps each process's ``DummyVecEnv`` of them where it steps (a picklable
    :data:`~racing.envs.vector.GroupWrapper`), so that perception over every env's frame runs as
    one batch a step per process. The learner sees the sonar vector either way."""

    make_env: TrainEnvFactory = sonar_train_env
    wrap_group: GroupWrapper | None = None


def make_train_vec_env(config: AgentConfig, envs: TrainingEnvs = TrainingEnvs()):
    """The training envs, stepped in ``env_processes`` processes; with ``normalize_reward`` the
    rewards (never the observations) are scaled."""
    env_fns = [lambda tracks=tracks: Monitor(envs.make_env(tracks, config)) for tracks in track_sources_per_env(config)]
    if config.env_processes > 1:
        vec_env = GroupedVecEnv(env_fns, config.env_processes, wrap_group=envs.wrap_group)
    else:
        vec_env = DummyVecEnv(env_fns)
        vec_env = vec_env if envs.wrap_group is None else envs.wrap_group(vec_env)
    vec_env.seed(config.seed)
    if config.normalize_reward:
        vec_env = VecNormalize(vec_env, norm_obs=False, norm_reward=True, gamma=config.gamma)
    return vec_env


def hyperparameters(config: AgentConfig) -> dict:
    """The algorithm's settings from ``config``: a resumed run (a fine-tune) takes them from its
    config, not from the checkpoint."""
    learning_rate = (config.learning_rate if config.learning_rate_final is None
                     else LinearSchedule(config.learning_rate, config.learning_rate_final, end_fraction=1.0))
    common = dict(learning_rate=learning_rate, n_steps=config.n_steps, gamma=config.gamma,
                  gae_lambda=config.gae_lambda, ent_coef=config.ent_coef, vf_coef=config.vf_coef,
                  max_grad_norm=config.max_grad_norm,
                  sde_sample_freq=config.sde_sample_freq if config.use_sde else -1)
    if config.algorithm == "ppo":
        common.update(batch_size=config.batch_size, n_epochs=config.n_epochs, clip_range=config.clip_range)
    return common


def build_model(config: AgentConfig, vec_env):
    algorithm = ALGORITHM_CLASSES[config.algorithm]
    return algorithm(policy=policy_class(config), env=vec_env, policy_kwargs=policy_kwargs(config), use_sde=config.use_sde,
                     seed=config.seed, device="cpu", verbose=0, **hyperparameters(config))


class CheckpointEvalCallback(BaseCallback):
    """NaN guard, periodic checkpoints, and evaluation on the eval tracks keeping the best checkpoint."""

    def __init__(self, config: AgentConfig, out_dir: Path, best_eval_mean_m: float | None, best_eval_time_s: float | None, started: float) -> None:
        super().__init__()
        self.config = config
        self.out_dir = out_dir
        self.best = (best_eval_mean_m, -(best_eval_time_s or 0.0)) if best_eval_mean_m is not None else None
        self.started = started
        self.next_eval = None
        self.next_checkpoint = None

    def _on_training_start(self) -> None:
        c = self.config
        self.next_eval = (self.num_timesteps // c.eval_every_steps + 1) * c.eval_every_steps
        self.next_checkpoint = (self.num_timesteps // c.checkpoint_every_steps + 1) * c.checkpoint_every_steps

    def _on_rollout_start(self) -> None:
        if not parameters_finite(self.model):
            raise TrainingDiverged(f"the policy's parameters became NaN or infinite after {self.num_timesteps} "
                                   f"steps; the last good checkpoint in {self.out_dir} is untouched")

    def _on_step(self) -> bool:
        observations, rewards = self.locals["new_obs"], self.locals["rewards"]
        if not (np.all(np.isfinite(observations)) and np.all(np.isfinite(rewards))):
            raise TrainingDiverged(f"an observation or reward became NaN or infinite at step {self.num_timesteps}; "
                                   f"the last good checkpoint in {self.out_dir} is untouched")
        if self.num_timesteps >= self.next_checkpoint:
            self.save("last.zip")
            self.next_checkpoint += self.config.checkpoint_every_steps
        if self.num_timesteps >= self.next_eval:
            self.evaluate_on_eval_tracks()
            self.next_eval += self.config.eval_every_steps
        return True

    def metadata(self, eval_result: dict | None = None) -> dict:
        extra = {"wall_time_s": round(time.perf_counter() - self.started, 1)}
        if isinstance(self.training_env, VecNormalize):
            rms = self.training_env.ret_rms
            extra["reward_normalization"] = {"mean": float(rms.mean), "var": float(rms.var), "count": float(rms.count)}
        if eval_result is not None:
            extra[EVAL_KEY] = eval_result
        return describe(self.model, self.config, extra)

    def save(self, name: str, eval_result: dict | None = None) -> Path:
        return save_checkpoint(self.model, self.out_dir / name, self.metadata(eval_result))

    def evaluate_on_eval_tracks(self) -> None:
        c = self.config
        agent = SonarAgent(self.model.policy, c.env)
        self.model.policy.set_training_mode(False)
        results = evaluate(lambda: agent, list(c.eval_tracks), c.eval_episodes, seed=10_000,
                           cap=EpisodeCap(max_laps=c.eval_max_laps), workers=1, progress=False)
        distances = [r.distance_m for r in results]
        mean_m, sim_time_s = float(np.mean(distances)), float(np.mean([r.sim_time_s for r in results]))
        self.logger.record("eval/mean_distance_m", mean_m)
        self.logger.record("eval/min_distance_m", float(np.min(distances)))
        self.logger.record("eval/mean_speed_mps", float(np.mean([r.mean_speed_mps for r in results])))
        score = (mean_m, -sim_time_s)
        improved = self.best is None or score > self.best
        eval_result = {"tracks": list(c.eval_tracks), "episodes": c.eval_episodes, "mean_m": round(mean_m, 1),
                    "min_m": round(float(np.min(distances)), 1), "mean_sim_time_s": round(sim_time_s, 1),
                    "at_step": int(self.num_timesteps)}
        if improved:
            self.best = score
            self.save("best.zip", eval_result)
        if c.keep_eval_checkpoints:
            (self.out_dir / "evaluated").mkdir(exist_ok=True)
            self.save(f"evaluated/step-{self.num_timesteps:09d}.zip", eval_result)
        tqdm.write(f"step {self.num_timesteps:>9,}  eval: mean {mean_m:7.0f} m, "
                   f"min {np.min(distances):7.0f} m, {sim_time_s:5.0f} s{'  (best)' if improved else ''}")


class RolloutProgressBar(BaseCallback):
    """A progress bar of the run's steps, advanced once a rollout: stable-baselines3's own
    (``progress_bar=True``) redraws a rich bar at every vector step, 3-9% of a 65,536-step sonar
    run's wall time as measured with the other core busy."""

    def __init__(self) -> None:
        super().__init__()
        self.bar = None
        self.shown = 0

    def _on_training_start(self) -> None:
        self.shown = self.num_timesteps
        self.bar = tqdm(total=self.locals["total_timesteps"], initial=self.shown, unit="step", unit_scale=True,
                        dynamic_ncols=True)

    def _on_step(self) -> bool:
        return True

    def _on_rollout_end(self) -> None:
        self.bar.update(self.num_timesteps - self.shown)
        self.shown = self.num_timesteps

    def _on_training_end(self) -> None:
        self._on_rollout_end()
        self.bar.close()


class ResumedCSVOutputFormat(CSVOutputFormat):
    """stable-baselines3's CSV log, continued: the rows and header already in the file are kept."""

    def __init__(self, filename: str) -> None:
        path = Path(filename)
        if not path.exists() or path.stat().st_size == 0:
            super().__init__(filename)
            return
        self.file = open(path, "r+")
        text = self.file.read()  # and the file position is at its end, where rows go on
        self.keys = [key for key in text.split("\n", 1)[0].split(",") if key]
        self.separator, self.quotechar = ",", '"'
        if not text.endswith("\n"):  # a row cut off by a kill
            self.file.write("\n")


def training_logger(logs: Path, resumed: bool) -> Logger:
    """TensorBoard and ``progress.csv`` under ``logs``; a resumed run appends to the CSV (its steps,
    and TensorBoard's, continue from the checkpoint's)."""
    logs.mkdir(parents=True, exist_ok=True)
    csv = (ResumedCSVOutputFormat if resumed else CSVOutputFormat)(str(logs / "progress.csv"))
    return Logger(str(logs), [csv, TensorBoardOutputFormat(str(logs))])


def check_resume(config: AgentConfig, resume: Path) -> dict:
    """The checkpoint's metadata, if ``config`` can resume it: the same policy layout and driving
    fields, and steps left to train."""
    metadata, recorded, _, _ = read_checkpoint(resume)
    for name in POLICY_FIELDS:
        if getattr(recorded, name) != getattr(config, name):
            raise CheckpointError(f"{resume}: trained with {name}={getattr(recorded, name)!r}, "
                                  f"but the config says {getattr(config, name)!r}")
    recorded_env, env = recorded.env.driving(), config.env.driving()
    for name in recorded_env:
        if recorded_env[name] != env[name]:
            raise CheckpointError(f"{resume}: trained with env.{name}={recorded_env[name]!r}, "
                                  f"but the config says {env[name]!r}")
    steps = metadata["num_timesteps"]
    if steps >= config.total_steps:
        raise CheckpointError(f"{resume}: already at {steps:,} steps, and the config's total_steps is "
                              f"{config.total_steps:,}; raise total_steps (--steps) to train on")
    return metadata


def resumed_model(config: AgentConfig, vec_env, resume: Path, metadata: dict):
    """The algorithm built from ``config`` with the checkpoint's weights, optimiser state and step
    count, read weights-only: its pickled ``data`` is never loaded."""
    model = build_model(config, vec_env)
    restore_weights(model, resume, metadata)
    if isinstance(vec_env, VecNormalize) and "reward_normalization" in metadata:
        stats = metadata["reward_normalization"]
        vec_env.ret_rms.mean, vec_env.ret_rms.var = np.float64(stats["mean"]), np.float64(stats["var"])
        vec_env.ret_rms.count = stats["count"]
    return model


def train_agent(config: AgentConfig, out_dir: str | Path, resume: str | Path | None = None,
                progress: bool = True, envs: TrainingEnvs = TrainingEnvs()) -> TrainingResult:
    """Train (or resume) an agent per ``config``; checkpoints and logs go to ``out_dir``.

    ``envs`` builds the training envs: their observation is the sonar vector (``config.env``'s
    rays and speeds), measured as the caller likes (the coupling layer trains on rays measured
    from pixels this way). Evaluation always drives the true sonar."""
    out_dir = Path(out_dir)
    check_train_tracks(config)
    metadata = None if resume is None else check_resume(config, Path(resume))
    out_dir.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(config.torch_threads)
    started = time.perf_counter()
    vec_env = make_train_vec_env(config, envs)
    best_mean, best_time = None, None
    if resume is not None:
        model = resumed_model(config, vec_env, Path(resume), metadata)
        best_file = out_dir / "best.zip"
        if best_file.exists():
            best_metadata = read_metadata(best_file)
            best_eval = best_metadata.get(EVAL_KEY, best_metadata.get("dev_eval", {}))  # "dev_eval": older checkpoints
            best_mean, best_time = best_eval.get("mean_m"), best_eval.get("mean_sim_time_s")
    else:
        model = build_model(config, vec_env)
    model.set_logger(training_logger(out_dir / "logs", resumed=resume is not None))
    monitor = CheckpointEvalCallback(config, out_dir, best_mean, best_time, started)
    callbacks = [monitor, RolloutProgressBar()] if progress else [monitor]
    model.learn(total_timesteps=config.total_steps - model.num_timesteps, callback=callbacks,
                reset_num_timesteps=resume is None)
    last = monitor.save("last.zip")
    vec_env.close()
    best = out_dir / "best.zip"
    return TrainingResult(last_path=last, best_path=best if best.exists() else None,
                          best_eval_mean_m=None if monitor.best is None else monitor.best[0],
                          num_timesteps=int(model.num_timesteps), wall_time_s=time.perf_counter() - started)
