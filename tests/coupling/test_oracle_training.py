"""--sonar-source oracle: the training envs sense the Oracle's rays and the checkpoint is a sonar agent
(train-agent); checkpoints are scored driving from pixels (select-agent)."""

import json
from dataclasses import replace
from functools import partial
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from racing.agents.config import AgentConfig
from racing.agents.policy import SonarAgent
from racing.agents.select import score_checkpoints
from racing.agents.sweep import SelectionRule, SweepError, SweepRule, run_sweep
from racing.cli import app
from racing.coupling.drivers import ORACLE_SOURCE
from racing.coupling.oracle_driver import OracleDriver, OracleSonar
from racing.coupling.oracle_training import oracle_train_env
from racing.coupling.pixel_driver import load_pixel_driver
from racing.evaluation.rollout import evaluate
from racing.shipped import PIXEL_PIPELINE_AGENT, SEGMENTER, SONAR_AGENT

pytestmark = pytest.mark.slow  # see pyproject.toml: python -m pytest -m "not slow"

TINY = AgentConfig(total_steps=256, n_envs=2, n_steps=128, batch_size=128, n_epochs=1, train_tracks=("sweepfield",),
                   procedural=False, eval_tracks=("sweepfield",), eval_every_steps=10**6,
                   checkpoint_every_steps=10**6, seed=5)


def test_the_training_env_measures_its_rays_on_the_segmentation():
    env = oracle_train_env(["sweepfield"], TINY)
    assert isinstance(env, OracleSonar) and env.observation_space.shape == (21,)
    observation, info = env.reset(seed=0)
    for _ in range(20):
        observation, _, _, _, info = env.step(np.array([0.0, 0.3], dtype=np.float32))
    true = info["true_sonar"]
    assert not np.allclose(observation[:19], true[:19])  # measured, not the sonar's exact rays
    assert np.median(np.abs(observation[:19] - true[:19])) < 0.02  # yet close: most rays within 4 m
    np.testing.assert_array_equal(observation[19:], true[19:])  # the car's own speeds
    env.close()


def test_training_on_oracle_rays_writes_a_sonar_agent(tmp_path):
    result = ORACLE_SOURCE.train(replace(TINY), tmp_path, progress=False)
    assert result.num_timesteps == 256
    agent = SonarAgent.load(result.last_path)
    assert agent.metadata["env"]["observation"] == "sonar" and agent.num_rays == 19


def test_select_agent_sonar_source_oracle_passes_the_pixel_driver_and_records_it(tmp_path, monkeypatch):
    import racing.agents.select as select
    import racing.cli.agent

    seen = {}

    def score(paths, tracks, *args):  # the CLI passes make_driver last
        seen["driver"] = args[-1](Path(paths[0]))
        return [select.CheckpointScore(Path(paths[0]), 0, 1.0, 1.0, 0, len(tracks), (1.0,))]

    monkeypatch.setattr(racing.cli.agent, "score_checkpoints", score)
    result = CliRunner().invoke(app, ["select-agent", str(PIXEL_PIPELINE_AGENT), "--tracks", "meadow",
                                      "--sonar-source", "oracle", "--no-progress", "--json", str(tmp_path / "s.json")])
    assert result.exit_code == 0, result.output
    assert isinstance(seen["driver"], OracleDriver)
    assert json.loads((tmp_path / "s.json").read_text())["sonar_source"] == "oracle"


def test_a_sweep_for_pixels_fine_tunes_on_the_oracles_rays_and_scores_from_pixels(tmp_path):
    start = SONAR_AGENT  # a driver that moves, so that its scores can tell pixels from sonar
    steps = SonarAgent.load(start).num_timesteps
    recipe = AgentConfig.from_toml(Path(__file__).parents[2] / "pipelines" / "sonar_agent_oracle.toml")
    config = replace(recipe, total_steps=steps + 128, n_envs=2, n_steps=64, batch_size=128, n_epochs=1,
                     procedural=False, train_tracks=("sweepfield",), eval_tracks=("sweepfield",),
                     eval_every_steps=128, checkpoint_every_steps=10**6)
    rule = SweepRule(SelectionRule(tracks=("meadow",), max_seconds=6.0))
    out = tmp_path / "sweep"
    result = run_sweep(config, [1], rule, out, progress=False, driving=ORACLE_SOURCE, resume=start)
    kept = sorted((out / "seed-1" / "evaluated").glob("step-*.zip"))
    assert kept and all(SonarAgent.load(p).num_timesteps > steps for p in kept)  # fine-tuned from the start
    scored = [c["mean_m"] for c in result.trials[0]["checkpoints"]]
    driven = [evaluate(partial(load_pixel_driver, p, SEGMENTER), ["meadow"], 1, 0, rule.selection.cap,
                       workers=1, progress=False)[0].distance_m for p in kept]
    on_sonar = score_checkpoints(kept, ["meadow"], 1, cap=rule.selection.cap, workers=1, progress=False)
    assert scored == [round(d, 1) for d in driven]  # as the pixel pipeline drives them
    assert scored != [s.mean_m for s in on_sonar], (scored, on_sonar)  # not on the true sonar
    assert min(scored) > 50.0  # it drove
    recorded = json.loads((out / "sweep.json").read_text())
    assert recorded["sonar_source"] == "oracle" and recorded["resume"] == str(start)
    assert (out / "winner.zip").is_file()
    with pytest.raises(SweepError, match="different --sonar-source"):
        run_sweep(config, [1], rule, out, progress=False, resume=start)  # the same directory, on the true sonar
