"""How and where a fine-tune's training episodes end, for an agent in a recipe's own training envs.

    python benchmarks/training_episode_ends.py --config pipelines/pixel_agent_cruise.toml \
        --agent models/pixel-pipeline/agent.zip [--sonar-source pixels] [--steps N] [--seed S]

Builds the recipe's training envs as ``racing train-agent`` does (its track pool, starts and
episode limit, sensing ``--sonar-source``), drives them with the agent's policy sampled as in
training (not its mean action) for ``--steps`` env steps over all envs, and prints, for the
episodes that ended, their count, lengths and how they ended, apart for the envs on the
procedural pool and those on the named train tracks, with the env steps driven per episode end
(episodes still running at the end count their steps, so long episodes are not left out). The
training log's ``ep_len_mean`` says how long episodes are; this says why (section 10 of
docs/experiments/pixels.md).
"""

from __future__ import annotations

import argparse
from collections import Counter, defaultdict
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

from racing.agents.config import AgentConfig
from racing.agents.train import check_resume, make_train_vec_env, resumed_model, track_sources_per_env
from racing.coupling.drivers import sonar_source
from racing.shipped import checkpoint_in


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--config", type=Path, required=True, help="an AgentConfig TOML (pipelines/)")
    parser.add_argument("--agent", type=Path, required=True, help="an agent checkpoint or its model folder")
    parser.add_argument("--sonar-source", default="pixels", help="train-agent's --sonar-source")
    parser.add_argument("--steps", type=int, default=40_000, help="env steps over all envs")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()

    agent = checkpoint_in(args.agent, "agent.zip")
    config = AgentConfig.from_toml(args.config)
    config = replace(config, seed=args.seed, total_steps=max(config.total_steps, 1 << 40))
    torch.manual_seed(args.seed)
    torch.set_num_threads(config.torch_threads)
    vec_env = make_train_vec_env(config, sonar_source(args.sonar_source).envs)
    model = resumed_model(config, vec_env, agent, check_resume(config, agent))
    procedural = [sources == config.procedural_pool() for sources in track_sources_per_env(config)]

    ends: dict[str, Counter] = defaultdict(Counter)
    lengths: dict[str, list[int]] = defaultdict(list)
    pools = ["procedural pool" if on_pool else "train tracks" for on_pool in procedural]
    obs = vec_env.reset()
    rounds = args.steps // config.n_envs
    for step in range(rounds):
        if config.use_sde and step % config.sde_sample_freq == 0:
            model.policy.reset_noise(config.n_envs)  # as PPO's rollouts redraw the gSDE noise
        action, _ = model.predict(obs, deterministic=False)
        obs, _, dones, infos = vec_env.step(action)
        for k in np.flatnonzero(dones):
            info = infos[k]
            ends[pools[k]][info["termination"] or info["truncation"] or "episode_steps"] += 1
            lengths[pools[k]].append(info["episode"]["l"])
    vec_env.close()
    for pool in sorted(set(pools)):
        steps = rounds * pools.count(pool)
        how = ", ".join(f"{name} {count}" for name, count in ends[pool].most_common())
        if not lengths[pool]:
            print(f"{pool}: {steps} env steps, no episode ended")
            continue
        print(f"{pool}: {steps} env steps, {len(lengths[pool])} episodes ended ({steps / len(lengths[pool]):.0f} "
              f"steps per end), the ended ones {np.mean(lengths[pool]):.0f} steps on average, median "
              f"{np.median(lengths[pool]):.0f}; {how}")


if __name__ == "__main__":
    main()
