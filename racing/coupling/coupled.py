"""``racing train-coupled``: retrain the agent and the CNN together, driving from pixels (paper §3.4).

Each side keeps its own parameters, optimiser, learning rate and checkpoint. Per iteration:
collect rollouts from pixels, then for each minibatch the paper's steps:

1. the CNN predicts ŷ from the frames (:class:`PredictedRays` crosses to the agent);
2. the agent acted on ŷ and the measured speed during the rollout;
3. its PPO policy loss is computed on ŷ, given as an input that requires grad;
4. the agent updates its own parameters;
5. ∂L_RL/∂ŷ crosses back (:class:`RaysGradient`);
6. the CNN updates with the loss (∂L_RL/∂ŷ)·ŷ, the gradient held constant (Eq. 2), plus,
   when ``perception.supervised_weight > 0``, the L2 loss to the true rays the simulator
   measured on those frames (the states the pixel pipeline itself reaches);
7. with learning rates that are separate options of the two sides.

The CNN is the start checkpoint's: a ray CNN (SonarNet, ``perception`` settings), or a
segmenter (SegNet, ``segmenter`` settings), whose rays are the soft Oracle's and whose
supervised term is the cross-entropy to the true masks (:mod:`racing.coupling.perception_sides`).

Iteration 0 is the plug-and-play pair, evaluated before any update. After every iteration the
deterministic pixel pipeline is evaluated on ``eval_tracks`` (never dev or test tracks): that
is the roll-out distance per iteration of the paper's Fig. 5; the best pair is kept.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Mapping

import numpy as np
import torch
from gymnasium.wrappers import TimeLimit
from tqdm import tqdm

from racing.agents.learner import AgentLearner, AgentUpdateConfig
from racing.agents.train import track_sources_per_env
from racing.atomic import atomic_write_text
from racing.configuration import ConfigError, check_fields, load_config, non_negative, positive, require, to_dict
from racing.coupling.messages import PredictedRays, RaysGradient
from racing.coupling.perception_sides import RayCNNSide, SegmenterSide
from racing.envs.track_env import TrackEnv
from racing.envs.wrappers import FrameStack
from racing.evaluation.rollout import EpisodeCap, evaluate
from racing.figures import pyplot, save_figure
from racing.perception.common.checkpoint import load_perception, read_perception_metadata, save_perception
from racing.perception.segmentation.learner import SegmenterLearner, SegmenterUpdateConfig
from racing.perception.segmentation.model import is_segmenter, load_segmenter
from racing.perception.sonarnet.learner import PerceptionLearner, PerceptionUpdateConfig
from racing.sim.sensors import ray_angles
from racing.tracks.catalog import PROCEDURAL_SPLIT, resolve_source
from racing.tracks.errors import TrackError


@dataclass(frozen=True)
class CoupledConfig:
    iterations: int = 10
    n_envs: int = 8  # on the agent's own training tracks and procedural pool
    rollout_steps: int = 1024  # per env and iteration
    n_epochs: int = 2  # passes over each rollout
    batch_size: int = 256
    episode_steps: int = 6_000  # control steps before an episode is truncated
    agent: AgentUpdateConfig = field(default_factory=AgentUpdateConfig)
    perception: PerceptionUpdateConfig = field(default_factory=PerceptionUpdateConfig)  # a ray CNN's side
    segmenter: SegmenterUpdateConfig = field(default_factory=SegmenterUpdateConfig)  # a segmenter's side
    # the pair is scored on these after every iteration: train or procedural tracks, never dev or test
    eval_tracks: tuple[str, ...] = ("sweepfield", "procedural:1000000", "procedural:technical:1000000")
    eval_episodes: int = 1
    eval_max_laps: int = 1
    eval_max_sim_time_s: float = 1200.0
    seed: int = 0
    torch_threads: int = 2

    def __post_init__(self) -> None:
        check_fields(self)
        positive(self, "iterations", "n_envs", "rollout_steps", "n_epochs", "batch_size", "episode_steps",
                 "eval_episodes", "eval_max_laps", "eval_max_sim_time_s", "torch_threads")
        non_negative(self, "seed")
        require(bool(self.eval_tracks), "eval_tracks", "is empty: the pair must be scored on at least one track")
        for source in self.eval_tracks:
            try:
                split = resolve_source(source).split
            except TrackError as err:
                raise ConfigError("eval_tracks", str(err)) from None
            require(split in ("train", PROCEDURAL_SPLIT), "eval_tracks",
                    f"{source!r} is a {split} track; score the pair on train or procedural tracks, "
                    "and keep dev and test held out")

    @classmethod
    def from_toml(cls, path: str | Path | None, overrides: Mapping[str, Any] | None = None) -> "CoupledConfig":
        """A recipe (keys at the top level or under ``[coupled]``; the defaults without one) with the
        command's ``overrides`` (dotted keys for nested tables, None for an option not given)."""
        return load_config(cls, path, overrides, table="coupled")


@dataclass(frozen=True)
class CoupledResult:
    history: list[dict]
    best_iteration: int
    agent_path: Path
    perception_path: Path
    wall_time_s: float


class _PixelEnvs:
    """The rollout envs, auto-reset: stacked frames, the sonar vector (its rays are replaced by
    predictions; the true ones supervise a ray CNN), the true masks (which supervise a
    segmenter) and the yaw rates (the gyro that carries a segmenter side's memory)."""

    def __init__(self, sources: list[list[str]], env_config, n_frames: int, episode_steps: int, seed: int) -> None:
        self.envs = [TimeLimit(FrameStack(TrackEnv(s, observation="both", config=env_config), n_frames), episode_steps)
                     for s in sources]
        first = [env.reset(seed=seed + k) for k, env in enumerate(self.envs)]
        self.frames = np.stack([o["camera"] for o, _ in first])
        self.measured = np.stack([o["sonar"] for o, _ in first])
        self.masks = np.stack([info["segmentation"] for _, info in first])
        self.yaw_rates = np.array([self._yaw_rate(env) for env in self.envs], dtype=np.float32)

    @staticmethod
    def _yaw_rate(env) -> float:
        return float(env.unwrapped.car.state.r)

    def step(self, actions: np.ndarray):
        rewards = np.zeros(len(self.envs), dtype=np.float32)
        dones = np.zeros(len(self.envs), dtype=bool)
        truncated_obs: dict[int, tuple[dict, float]] = {}  # the last observation and yaw rate of a cut episode
        finished: list[dict] = []
        for k, env in enumerate(self.envs):
            obs, reward, terminated, truncated, info = env.step(actions[k])
            rewards[k] = reward
            if terminated or truncated:
                dones[k] = True
                finished.append({"track": info["track"], "distance_m": info["distance_m"],
                                 "end": info["termination"] or info["truncation"] or "time_limit"})
                if truncated and not terminated:
                    truncated_obs[k] = (obs, self._yaw_rate(env))
                obs, info = env.reset()
            self.frames[k], self.measured[k], self.masks[k] = obs["camera"], obs["sonar"], info["segmentation"]
            self.yaw_rates[k] = self._yaw_rate(env)
        return rewards, dones, truncated_obs, finished

    def close(self) -> None:
        for env in self.envs:
            env.close()


def _observations(rays: PredictedRays, measured: np.ndarray) -> torch.Tensor:
    n = rays.shape[1]
    return torch.cat([rays.rays, torch.as_tensor(measured[:, n:], dtype=torch.float32)], dim=1)


def coupled_step(agent: AgentLearner, perception: RayCNNSide | SegmenterSide, frames: np.ndarray,
                 measured: np.ndarray, actions: torch.Tensor, old_log_probs: torch.Tensor, advantages: torch.Tensor,
                 returns: torch.Tensor, masks: np.ndarray | None = None,
                 record: dict[str, np.ndarray] | None = None) -> dict:
    """Steps 1 and 3–6 on one minibatch; only the two messages cross between the sides. ``masks``
    and ``record`` (the side's, from the rollout) are the minibatch's rows."""
    sent = PredictedRays(perception.predict_for_update(frames, record or {}))
    observations = _observations(sent, measured).requires_grad_(True)
    update = agent.update(observations, actions, old_log_probs, advantages, returns)
    back = RaysGradient(update.observation_grad[:, :sent.shape[1]].contiguous())
    back.check_matches(sent)
    cnn = perception.update(back.d_loss_d_rays, measured, masks)
    return {"policy_loss": update.policy_loss, "value_loss": update.value_loss, "approx_kl": update.approx_kl, **cnn}


def _advantages(rewards, values, dones_after, last_values, gamma, lam):
    """GAE over a (T, n_envs) rollout; ``dones_after[t]`` says the episode ended after step t."""
    steps = len(rewards)
    advantages = np.zeros_like(rewards)
    running = np.zeros(rewards.shape[1], dtype=np.float32)
    for t in reversed(range(steps)):
        next_values = last_values if t == steps - 1 else values[t + 1]
        alive = 1.0 - dones_after[t]
        delta = rewards[t] + gamma * next_values * alive - values[t]
        running = delta + gamma * lam * alive * running
        advantages[t] = running
    return advantages, advantages + values


def _evaluate(agent: AgentLearner, perception: RayCNNSide | SegmenterSide, config: CoupledConfig) -> dict:
    driver = perception.driver(agent.driver())
    results = evaluate(lambda: driver, list(config.eval_tracks), config.eval_episodes, config.seed,
                       EpisodeCap(config.eval_max_laps, config.eval_max_sim_time_s), workers=1, progress=False)
    per_track: dict[str, list[float]] = {}
    for r in results:
        per_track.setdefault(r.track, []).append(r.distance_m)
    return {"eval_mean_m": float(np.mean([r.distance_m for r in results])),
            "eval_m": {t: float(np.mean(d)) for t, d in per_track.items()}}


def plot_rollout_distance(history: list[dict], path: Path) -> None:
    """The paper's Fig. 5: roll-out distance per coupled iteration."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(7, 3.8))
    iterations = [h["iteration"] for h in history]
    for track in history[0]["eval_m"]:
        ax.plot(iterations, [h["eval_m"][track] for h in history], "o-", label=f"{track} (deterministic)")
    training = [(h["iteration"], h["train_episode_mean_m"]) for h in history if h.get("train_episode_mean_m") is not None]
    if training:
        ax.plot(*zip(*training), "k--", label="training episodes (stochastic)")
    ax.set_xlabel("coupled iteration (0 = plug and play)")
    ax.set_ylabel("roll-out distance [m]")
    ax.set_title("Coupled retraining: roll-out distance from pixels")
    ax.legend(fontsize=8)
    fig.tight_layout()
    save_figure(fig, path)


def train_coupled(agent_path: str | Path, perception_path: str | Path, out_dir: str | Path, config: CoupledConfig,
                  progress: bool = True, log=print) -> CoupledResult:
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    started = time.perf_counter()
    torch.set_num_threads(config.torch_threads)
    torch.manual_seed(config.seed)
    agent = AgentLearner(agent_path, config.agent)
    env_config = agent.agent_config.env
    sources = track_sources_per_env(replace(agent.agent_config, n_envs=config.n_envs))
    if is_segmenter(read_perception_metadata(perception_path)):
        model, perception_meta = load_segmenter(perception_path)
        angles = [float(a) for a in ray_angles(env_config.ray_angles)]
        perception = SegmenterSide(SegmenterLearner(model, env_config.camera, angles, env_config.max_range_m,
                                                    config.segmenter), env_config, angles, config.n_envs)
    else:
        model, perception_meta = load_perception(perception_path)
        perception = RayCNNSide(PerceptionLearner(model, config.perception))
    kept_meta = {k: v for k, v in perception_meta.items() if k not in ("format", "format_version", "racing_version",
                                                                       "model")}
    provenance = {"agent": str(agent_path), "perception": str(perception_path), "config": to_dict(config)}

    def save(directory: Path, iteration: int, steps: int, entry: dict) -> tuple[Path, Path]:
        record = {"coupled": {**provenance, "iteration": iteration, "steps": steps, "eval": entry}}
        agent_file = agent.save(directory / "agent.zip", steps, record)
        cnn_file = directory / "perception.safetensors"
        save_perception(cnn_file, perception.model, {**kept_meta, **record})
        return agent_file, cnn_file

    history = [{"iteration": 0, "steps": 0, **_evaluate(agent, perception, config), "train_episode_mean_m": None,
                "wall_time_s": round(time.perf_counter() - started, 1)}]
    log(f"iteration  0 (plug and play): eval mean {history[0]['eval_mean_m']:.0f} m")
    best_paths = save(out, 0, 0, history[0])
    best = (history[0]["eval_mean_m"], 0)
    envs = _PixelEnvs(sources, env_config, model.config.n_frames, config.episode_steps, config.seed)
    shuffle = np.random.default_rng(config.seed)
    sde_every = agent.agent_config.sde_sample_freq if agent.policy.use_sde else 0
    T, N = config.rollout_steps, config.n_envs
    steps_done = 0
    every_env = list(range(N))

    def perceive() -> tuple[PredictedRays, dict[str, np.ndarray]]:
        """The rays of the envs' current frames, once per frame (a segmenter side's memory moves on)."""
        rays, record = perception.rays(every_env, envs.frames, envs.measured, envs.yaw_rates)
        return PredictedRays(rays), record

    sent, record = perceive()
    bar = tqdm(range(1, config.iterations + 1), desc="coupled", unit="iter", disable=not progress)
    try:
        for iteration in bar:
            frames = np.zeros((T, N, *envs.frames.shape[1:]), dtype=np.uint8)
            measured = np.zeros((T, N, envs.measured.shape[1]), dtype=np.float32)
            actions = np.zeros((T, N, agent.policy.action_space.shape[0]), dtype=np.float32)
            log_probs, values, rewards = (np.zeros((T, N), dtype=np.float32) for _ in range(3))
            dones = np.zeros((T, N), dtype=np.float32)
            masks = np.zeros((T, *envs.masks.shape), dtype=np.uint8)
            records = {name: np.zeros((T, *array.shape), dtype=array.dtype) for name, array in record.items()}
            finished: list[dict] = []
            for t in range(T):
                if sde_every and t % sde_every == 0:
                    agent.reset_noise(N)
                frames[t], measured[t], masks[t] = envs.frames, envs.measured, envs.masks
                for name, array in record.items():
                    records[name][t] = array
                raw, values[t], log_probs[t], clipped = agent.sample(_observations(sent, envs.measured))
                actions[t] = raw
                step_rewards, step_dones, truncated_obs, ended = envs.step(clipped)
                rewards[t] = step_rewards * agent.reward_scale
                for k, (obs, yaw_rate) in truncated_obs.items():  # bootstrap a time-limit cut with the critic
                    tail = PredictedRays(perception.rays([k], obs["camera"][None], obs["sonar"][None],
                                                         np.array([yaw_rate]))[0])
                    rewards[t, k] += agent.gamma * agent.values(_observations(tail, obs["sonar"][None]))[0]
                for k in np.flatnonzero(step_dones):
                    perception.reset(k)
                dones[t] = step_dones
                finished += ended
                sent, record = perceive()
            last = agent.values(_observations(sent, envs.measured))
            advantages, returns = _advantages(rewards, values, dones, last, agent.gamma, agent.gae_lambda)
            steps_done += T * N
            batch = {name: array.reshape(T * N, *array.shape[2:]) for name, array in
                     (("frames", frames), ("measured", measured), ("masks", masks), ("actions", actions),
                      ("log_probs", log_probs), ("advantages", advantages), ("returns", returns))}
            flat_records = {name: array.reshape(T * N, *array.shape[2:]) for name, array in records.items()}
            stats = []
            for _ in range(config.n_epochs):
                order = shuffle.permutation(T * N)
                for start in range(0, T * N, config.batch_size):
                    rows = order[start:start + config.batch_size]
                    stats.append(coupled_step(agent, perception, batch["frames"][rows], batch["measured"][rows],
                                              *(torch.as_tensor(batch[k][rows]) for k in
                                                ("actions", "log_probs", "advantages", "returns")),
                                              batch["masks"][rows], {n: a[rows] for n, a in flat_records.items()}))
            entry = {"iteration": iteration, "steps": steps_done, **_evaluate(agent, perception, config),
                     "train_episode_mean_m": float(np.mean([e["distance_m"] for e in finished])) if finished else None,
                     "train_episodes": len(finished),
                     **{k: float(np.mean([s[k] for s in stats])) for k in stats[0]},
                     "wall_time_s": round(time.perf_counter() - started, 1)}
            history.append(entry)
            save(out / "last", iteration, steps_done, entry)
            improved = entry["eval_mean_m"] > best[0]
            if improved:
                best = (entry["eval_mean_m"], iteration)
                best_paths = save(out, iteration, steps_done, entry)
            log(f"iteration {iteration:>2}: eval mean {entry['eval_mean_m']:.0f} m "
                f"({', '.join(f'{t} {d:.0f}' for t, d in entry['eval_m'].items())}), policy loss "
                f"{entry['policy_loss']:+.4f}, kl {entry['approx_kl']:.4f}{'  (best)' if improved else ''}")
            bar.set_postfix(eval_m=f"{entry['eval_mean_m']:.0f}", best=best[1])
            atomic_write_text(out / "history.json", json.dumps(history, indent=1) + "\n")
            plot_rollout_distance(history, out / "rollout_distance.png")
    finally:
        bar.close()
        envs.close()
    atomic_write_text(out / "history.json", json.dumps(history, indent=1) + "\n")
    plot_rollout_distance(history, out / "rollout_distance.png")
    return CoupledResult(history, best[1], best_paths[0], best_paths[1], time.perf_counter() - started)
