"""``racing bench --train``: PPO training throughput from step 0 on a recipe, and where the time goes.

The run is the recipe's own training (:func:`~racing.agents.train.make_train_vec_env` and
:func:`~racing.agents.train.build_model`, the same seed and pool) for N steps, without the
evaluation callback: scoring on the eval tracks is evaluation, not training. Four parts are
timed by wrapping the methods that do them: track resets and env steps (``TrackEnv.reset`` and
``.step`` of every training env), the policy's forward pass in the rollouts, and the PPO update
(``train``). What is left (vec-env and wrapper overhead, the rollout buffer, advantages, reward
normalisation) is "rest". Building the envs and the pool is "setup", counted in the total. With
``env_processes`` > 1 the envs step in other processes too, so "step" is the time this process
waits for a vector step (the resets at episode ends in it), and "reset" the first reset alone;
so it is too where a group wrapper perceives the envs' frames (its perception is in "step").
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace
from pathlib import Path

import torch
from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

from racing.agents.checkpoint import read_metadata
from racing.agents.config import AgentConfig
from racing.agents.train import (TrainingEnvs, build_model, check_resume, check_train_tracks, make_train_vec_env,
                                 resumed_model)
from racing.envs.vector import GroupedVecEnv
from racing.timing import Timed, peak_rss_mb, process_peak_rss_mb

PARTS = ("setup", "reset", "step", "policy", "update", "rest")


@dataclass(frozen=True)
class TrainBenchResult:
    steps: int
    resets: int
    seconds: float  # setup included
    steps_per_s: float  # steps / seconds
    breakdown_s: dict[str, float]  # PARTS → seconds in all
    peak_rss_mb: float  # of this process, the run included
    worker_peak_rss_mb: float  # of the largest env worker process (0 without one)


class _Counted(Timed):
    """A :class:`Timed` that also counts its calls."""

    def __init__(self, method, totals: dict, key: str, counts: dict) -> None:
        super().__init__(method, totals, key)
        self.counts = counts

    def __call__(self, *args, **kwargs):
        self.counts[self.key] += 1
        return super().__call__(*args, **kwargs)


class _CountedDones(Timed):
    """A timed vector ``step_wait`` that counts the episode ends, each a reset."""

    def __init__(self, method, totals: dict, key: str, counts: dict) -> None:
        super().__init__(method, totals, key)
        self.counts = counts

    def __call__(self, *args, **kwargs):
        result = super().__call__(*args, **kwargs)
        self.counts["reset"] += int(result[2].sum())
        return result


def bench_training(config: AgentConfig, steps: int, envs: TrainingEnvs = TrainingEnvs(),
                   resume: Path | None = None) -> TrainBenchResult:
    """Train ``config`` for ``steps`` steps (rounded up to whole rollouts, as PPO does), the
    training envs built by ``envs`` (what they sense): from step 0, or on from the checkpoint
    ``resume`` as a fine-tune runs (a driving policy's episodes are longer, so it resets less)."""
    start_steps = 0 if resume is None else read_metadata(resume)["num_timesteps"]
    config = replace(config, total_steps=start_steps + steps)
    check_train_tracks(config)
    metadata = None if resume is None else check_resume(config, resume)
    torch.set_num_threads(config.torch_threads)
    totals = dict.fromkeys(PARTS, 0.0)
    counts = {"reset": 0}
    start = time.perf_counter()
    vec_env = make_train_vec_env(config, envs)
    model = build_model(config, vec_env) if resume is None else resumed_model(config, vec_env, resume, metadata)
    totals["setup"] = time.perf_counter() - start
    stepped = vec_env.venv if isinstance(vec_env, VecNormalize) else vec_env
    if isinstance(stepped, DummyVecEnv):
        for env in stepped.envs:
            base = env.unwrapped
            base.reset = _Counted(base.reset, totals, "reset", counts)
            base.step = Timed(base.step, totals, "step")
    else:
        stepped.reset = _Counted(stepped.reset, totals, "reset", counts)
        stepped.step_wait = _CountedDones(stepped.step_wait, totals, "step", counts)
    model.policy.forward = Timed(model.policy.forward, totals, "policy")  # the rollouts' forward; updates use evaluate_actions
    model.train = Timed(model.train, totals, "update")
    model.learn(total_timesteps=steps, progress_bar=False, reset_num_timesteps=resume is None)
    seconds = time.perf_counter() - start
    pids = stepped.worker_pids() if isinstance(stepped, GroupedVecEnv) else []
    workers_mb = max((process_peak_rss_mb(pid) for pid in pids), default=0.0)
    vec_env.close()
    totals["rest"] = seconds - sum(totals[k] for k in PARTS if k != "rest")
    done = int(model.num_timesteps) - start_steps
    return TrainBenchResult(done, counts["reset"], seconds, done / seconds, totals, peak_rss_mb(), workers_mb)
