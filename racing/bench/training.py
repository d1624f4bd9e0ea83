"""``racing bench --train``: one training run of a recipe, its rate and the split of its time."""

from __future__ import annotations

import datetime
import os
import platform
from collections.abc import Callable
from pathlib import Path

import torch

from racing.agents.bench import PARTS, TrainBenchResult, bench_training
from racing.agents.config import AgentConfig
from racing.agents.sweep import SweepDriving


def report_training(config_path: Path, steps: int, source: SweepDriving, resume: Path | None = None,
                    log: Callable[[str], None] = print) -> TrainBenchResult:
    config = AgentConfig.from_toml(config_path)
    log(f"racing bench --train, {datetime.date.today()}, {platform.machine()}, python {platform.python_version()}, "
        f"torch {torch.__version__}, {len(os.sched_getaffinity(0))} cores")
    log(f"recipe {config_path}: {config.n_envs} envs in {config.env_processes} process(es), seed {config.seed}, "
        f"--sonar-source {source.name}, {steps:,} steps from {resume or 'step 0'}, no eval callback")
    r = bench_training(config, steps, source.envs, resume)
    log(f"{r.steps:,} steps in {r.seconds:.1f} s: {r.steps_per_s:.0f} steps/s, {r.resets:,} resets, "
        f"peak RSS {r.peak_rss_mb:,.0f} MB" + (f" (and {config.env_processes - 1} env worker(s): the largest "
                                               f"{r.worker_peak_rss_mb:,.0f} MB)" if r.worker_peak_rss_mb else ""))
    log("  ".join(f"{k} {r.breakdown_s[k]:.1f} s ({r.breakdown_s[k] / r.seconds:.0%})" for k in PARTS))
    return r
