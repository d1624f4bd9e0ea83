"""racing bench --train, and that the speed-ups of training leave its results bit-identical."""

from dataclasses import replace
from pathlib import Path

import pytest
import torch

from racing.agents.bench import PARTS, bench_training
from racing.agents.checkpoint import CheckpointError, read_policy_state
from racing.agents.config import AgentConfig
from racing.agents.train import train_agent
from racing.tracks.catalog import procedural_track

# the shipped recipe, shrunk to a few seconds: its pool styles, rays, starts and policy
SHIPPED = AgentConfig.from_toml(Path(__file__).resolve().parents[2] / "pipelines" / "sonar_agent.toml")
SHORT = replace(SHIPPED, n_envs=2, procedural_tracks=4, n_steps=64, batch_size=64, n_epochs=2, total_steps=256,
                eval_every_steps=10_000, checkpoint_every_steps=10_000, keep_eval_checkpoints=False)


def _weights_after_training(out, monkeypatch, cache_dir) -> dict[str, torch.Tensor]:
    monkeypatch.setenv("RACING_CACHE_DIR", str(cache_dir))
    procedural_track.cache_clear()  # this process's copies, so every run meets the disk cache as set
    train_agent(SHORT, out, progress=False)
    return read_policy_state(out / "last.zip")


@pytest.mark.slow
def test_same_seed_gives_bit_identical_weights_with_the_track_cache_cold_warm_or_off(tmp_path, monkeypatch):
    cache = tmp_path / "cache"
    cold = _weights_after_training(tmp_path / "cold", monkeypatch, cache)  # generates and writes the pool
    warm = _weights_after_training(tmp_path / "warm", monkeypatch, cache)  # reads it back
    off = _weights_after_training(tmp_path / "off", monkeypatch, "")  # generates, keeps nothing
    procedural_track.cache_clear()
    assert cold.keys() == warm.keys() == off.keys()
    for name in cold:
        assert torch.equal(cold[name], warm[name]), name
        assert torch.equal(cold[name], off[name]), name


def test_training_bench_accounts_for_its_time():
    result = bench_training(SHORT, 256)
    assert result.steps == 256
    assert result.resets >= SHORT.n_envs  # every env resets once at the start
    assert set(result.breakdown_s) == set(PARTS)
    assert all(result.breakdown_s[k] > 0 for k in ("setup", "reset", "step", "policy", "update"))
    assert result.breakdown_s["rest"] >= 0.0  # the timed parts never add up to more than the run
    assert result.steps_per_s == pytest.approx(result.steps / result.seconds)


def test_training_bench_from_a_checkpoint_trains_on_from_it_and_counts_only_its_own_steps(tmp_path):
    train_agent(SHORT, tmp_path, progress=False)
    result = bench_training(SHORT, 256, resume=tmp_path / "last.zip")  # on from step 256
    assert result.steps == 256 and result.steps_per_s == pytest.approx(256 / result.seconds)
    with pytest.raises(CheckpointError, match="hidden_sizes"):  # the checkpoint is read, and must fit the recipe
        bench_training(replace(SHORT, hidden_sizes=(32,)), 256, resume=tmp_path / "last.zip")
