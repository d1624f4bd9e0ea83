"""The perception, collect and coupled configs: checked where defined (errors name the key path),
read from TOML recipes with a command's options laid over them; the pipelines give the recipes in
pipelines/ and paths alone, and the CLI builds from them the configs their former flags built."""

import math
import re
import shlex
from pathlib import Path

import pytest
from typer.testing import CliRunner

from racing.cli import app
from racing.configuration import ConfigError, load_config, to_dict, with_overrides
from racing.coupling.coupled import CoupledConfig
from racing.errors import RacingError
from racing.perception.common.collect import CollectConfig
from racing.perception.recipes import training_config
from racing.perception.segmentation.train import LearnedGroundConfig, SegmenterTrainConfig
from racing.perception.sonarnet.train import PerceptionTrainConfig

PIPELINES = Path(__file__).resolve().parents[1] / "pipelines"


@pytest.mark.parametrize("load, overrides, message", [
    (lambda o: training_config(None, "rays", o), {"epochs": 0}, "epochs: must be positive, not 0"),
    (lambda o: training_config(None, "rays", o), {"weighting": "cubic"}, "weighting: must be one of uniform"),
    (lambda o: training_config(None, "rays", o), {"learning_rate": math.inf}, "learning_rate: must be a finite number"),
    (lambda o: training_config(None, "rays", o), {"model.encoder_channels": (8, 10**6)},
     "model.encoder_channels: must be whole numbers from 1 to 1024"),
    (lambda o: training_config(None, "rays", o), {"model.image_px": 60}, "model.image_px: 60 must be divisible by"),
    (lambda o: training_config(None, "segmentation", o), {"loss": "hinge"}, "loss: must be one of ce, wasserstein"),
    (lambda o: training_config(None, "joint", o), {"ray_weight": -1.0}, "ray_weight: must be at least 0"),
    (lambda o: training_config(None, "segmentation", o), {"learned.rounds": 0}, "learned.rounds: must be positive"),
    (lambda o: training_config(None, "segmentation", o), {"learned.trunk_lr_scale": -0.1},
     "learned.trunk_lr_scale: must be at least 0"),
    (lambda o: training_config(None, "segmentation", o), {"model.n_classes": 1}, "model.n_classes: must be a whole"),
    (lambda o: training_config(None, "rays", o), {"loss": "ce"}, "loss: unknown key; known keys are weighting"),
    (lambda o: CollectConfig.from_toml(None, o), {"drift_steps": (40, 10)}, "drift_steps: must be [from, to]"),
    (lambda o: CollectConfig.from_toml(None, o), {"procedural_styles": ("curvy",)}, "procedural_styles: give one"),
    (lambda o: CollectConfig.from_toml(None, o), {"drift_probability": 1.5}, "drift_probability: must be in [0, 1]"),
    (lambda o: CollectConfig.from_toml(None, o), {"shard_rows": 0}, "shard_rows: must be positive"),
    (lambda o: CollectConfig.from_toml(None, o), {"train_tracks": "sweepfield"}, "train_tracks: must be a list of"),
    (lambda o: CoupledConfig.from_toml(None, o), {"agent.learning_rate": -1e-4}, "agent.learning_rate: must be at"),
    (lambda o: CoupledConfig.from_toml(None, o), {"perception.max_grad_norm": 0.0},
     "perception.max_grad_norm: must be positive"),
    (lambda o: CoupledConfig.from_toml(None, o), {"perception.supervised_weight": math.nan},
     "perception.supervised_weight: must be a finite number"),
    (lambda o: CoupledConfig.from_toml(None, o), {"segmenter.supervised_weight": -1.0},
     "segmenter.supervised_weight: must be at least 0"),
    (lambda o: CoupledConfig.from_toml(None, o), {"segmenter.oracle.mode": "fuzzy"}, "segmenter.oracle.mode: must be one"),
    (lambda o: CoupledConfig.from_toml(None, o), {"eval_tracks": ("meadow",)},
     "eval_tracks: 'meadow' is a dev track; score the pair on train or procedural tracks"),
    (lambda o: CoupledConfig.from_toml(None, o), {"eval_tracks": ("nowhere",)}, "eval_tracks: nowhere: "),
    (lambda o: CoupledConfig.from_toml(None, o), {"iterations.first": 1}, "iterations: is not a table"),
])
def test_a_bad_value_is_refused_naming_its_key_path(load, overrides, message):
    with pytest.raises(ConfigError) as caught:
        load(overrides)
    assert str(caught.value).startswith(message), str(caught.value)


def test_an_error_in_a_recipe_names_the_file_table_and_key(tmp_path):
    recipe = tmp_path / "bad.toml"
    recipe.write_text((PIPELINES / "segmenter_wasserstein_learned.toml").read_text().replace("rounds = 3",
                                                                                            "rounds = 0"))
    with pytest.raises(ConfigError, match=f"^{re.escape(str(recipe))}: segnet.learned.rounds: must be positive"):
        training_config(recipe)
    recipe.write_text("[sonarnet]\nepochs = 'eight'\n")
    with pytest.raises(ConfigError, match=r"bad.toml: sonarnet.epochs: must be an integer, not 'eight'"):
        training_config(recipe)
    recipe.write_text("[sonarnet]\nepochs = 2\n[segnet]\nepochs = 2\n")
    with pytest.raises(ConfigError, match=r"a training recipe holds one table, \[sonarnet\] or \[segnet\]"):
        training_config(recipe)
    with pytest.raises(ConfigError, match=r"^task: joint trains a segnet model, and .* is a \[sonarnet\] recipe"):
        training_config(PIPELINES / "perception_gradient.toml", "joint")
    recipe.write_text("seed = [")
    with pytest.raises(ConfigError, match="bad.toml: not valid TOML"):
        CollectConfig.from_toml(recipe)
    with pytest.raises(ConfigError, match="none.toml: no such config file"):
        CoupledConfig.from_toml(tmp_path / "none.toml")


def test_every_error_a_user_can_meet_is_a_racing_error():
    from racing.agents.checkpoint import CheckpointError
    from racing.agents.sweep import SweepError
    from racing.distributed import RayError
    from racing.errors import TrainingDiverged
    from racing.evaluation.telemetry import TelemetryError
    from racing.perception.common.checkpoint import PerceptionCheckpointError
    from racing.perception.common.dataset import DatasetError
    from racing.perception.segmentation.wasserstein import GroundMatrixError
    from racing.tracks.errors import TrackError

    for error in (ConfigError, TrackError, CheckpointError, PerceptionCheckpointError, DatasetError, TelemetryError,
                  SweepError, RayError, GroundMatrixError, TrainingDiverged):
        assert issubclass(error, RacingError), error


def _toml(values: dict, table: str = "") -> str:
    """A nested dict of config values as TOML (None values are left out: they are the defaults here)."""
    def literal(value):
        if isinstance(value, bool):
            return "true" if value else "false"
        if isinstance(value, (tuple, list)):
            return "[" + ", ".join(literal(v) for v in value) + "]"
        return repr(value) if isinstance(value, float) else f'"{value}"' if isinstance(value, str) else str(value)

    lines = [f"[{table}]"] if table else []
    lines += [f"{key} = {literal(value)}" for key, value in values.items() if value is not None
              and not isinstance(value, dict)]
    for key, value in values.items():
        if isinstance(value, dict):
            lines += ["", _toml(value, f"{table}.{key}" if table else key)]
    return "\n".join(lines)


@pytest.mark.parametrize("config, table", [
    (PerceptionTrainConfig(weighting="uniform", epochs=3, learning_rate=2.5e-4, mirror=False), "sonarnet"),
    (SegmenterTrainConfig(task="joint", loss="wasserstein-learned", ray_weight=10.0,
                          learned=LearnedGroundConfig(rounds=2, rl_track="meadow")), "segnet"),
    (CollectConfig(train_tracks=("sweepfield",), procedural_styles=("circuit",), drift_steer=(0.1, 0.3)), None),
    (CoupledConfig(iterations=3, eval_tracks=("procedural:7",)), None),
])
def test_toml_round_trip(config, table, tmp_path):
    path = tmp_path / "recipe.toml"
    path.write_text(_toml(to_dict(config), table or ""))
    again = training_config(path) if table else load_config(type(config), path)
    assert again == config


def _shell_commands(script: str, command: str) -> list[list[str]]:
    """The arguments of every ``racing COMMAND`` line of a pipelines/*.sh script (continuations joined)."""
    text = (PIPELINES / script).read_text().replace("\\\n", " ")
    return [shlex.split(line.strip())[2:] for line in text.splitlines()
            if line.strip().startswith(f"racing {command} ")]


def _flags(args: list[str]) -> dict[str, str | None]:
    flags, k = {}, 0
    while k < len(args):
        takes_value = k + 1 < len(args) and not args[k + 1].startswith("--")
        flags[args[k]] = args[k + 1] if takes_value else None
        k += 2 if takes_value else 1
    return flags


# each option of the three commands → its config key and type, written out here apart from the CLI's
TRAIN_PERCEPTION = {"--task": ("task", str), "--weighting": ("weighting", str), "--epochs": ("epochs", int),
                    "--batch-size": ("batch_size", int), "--lr": ("learning_rate", float), "--seed": ("seed", int),
                    "--threads": ("torch_threads", int), "--max-train-frames": ("max_train_frames", int),
                    "--loss": ("loss", str), "--rounds": ("learned.rounds", int),
                    "--rl-steps": ("learned.rl_steps", int)}
COLLECT = {"--seed": ("seed", int), "--procedural-tracks": ("procedural_tracks", int),
           "--procedural-style": ("procedural_styles", lambda v: tuple(v.split("+"))),
           "--train-frames": ("train_frames", int), "--dev-frames": ("dev_frames", int),
           "--test-frames": ("test_frames", int), "--shard-rows": ("shard_rows", int)}
TRAIN_COUPLED = {"--iterations": ("iterations", int), "--rollout-steps": ("rollout_steps", int),
                 "--seed": ("seed", int), "--agent-lr": ("agent.learning_rate", float),
                 "--perception-lr": ("perception.learning_rate", float), "--threads": ("torch_threads", int),
                 "--eval-tracks": ("eval_tracks", lambda v: tuple(v.split(",")))}
PATHS = {"--agent", "--out", "--data", "--init", "--ground-matrix"}


def _expected(command: str, flags: list[str]):
    """The config ``flags`` (no recipe) stand for, by this file's own tables: each option sets its key."""
    table = {"train-perception": TRAIN_PERCEPTION, "collect": COLLECT, "train-coupled": TRAIN_COUPLED}[command]
    given = _flags(flags)
    assert set(given) <= set(table), f"options without a config key: {set(given) - set(table)}"
    overrides = {table[f][0]: table[f][1](v) for f, v in given.items()}
    if command == "collect":
        return CollectConfig(**overrides)
    if command == "train-coupled":
        return CoupledConfig.from_toml(None, overrides)
    task = overrides.pop("task", None)
    return training_config(None, task, overrides)


# the options each recipe's command gave before the recipe took them over (pipelines/*.sh at 95a71d8)
OLD_FLAGS = {
    "perception_uniform.toml": "--weighting uniform --epochs 8 --seed 0 --threads 1",
    "perception_heuristic.toml": "--weighting heuristic --epochs 8 --seed 0 --threads 1",
    "perception_gradient.toml": "--weighting gradient --epochs 8 --seed 0 --threads 1",
    "segmenter_ce_pretrain.toml": "--task segmentation --loss ce --max-train-frames 12000 --epochs 3 --batch-size 16 "
                                  "--seed 0 --threads 2",
    "segmenter_ce.toml": "--task segmentation --loss ce --max-train-frames 12000 --epochs 3 --batch-size 16 --lr 3e-4 "
                         "--seed 0 --threads 1",
    "segmenter_wasserstein.toml": "--task segmentation --loss wasserstein --max-train-frames 12000 --epochs 3 "
                                  "--batch-size 16 --lr 3e-4 --seed 0 --threads 1",
    "segmenter_wasserstein_learned.toml": "--task segmentation --loss wasserstein-learned --rounds 3 --rl-steps 2000 "
                                          "--max-train-frames 12000 --epochs 1 --batch-size 16 --lr 3e-4 --seed 0 "
                                          "--threads 1",
    "collect.toml": "--seed 0 --procedural-tracks 150 --procedural-style flowing+technical+circuit",
    "coupled.toml": "--iterations 10 --rollout-steps 1024 --seed 0 --agent-lr 1e-4 --perception-lr 1e-5 --threads 1 "
                    "--eval-tracks sweepfield,procedural:circuit:1000011,procedural:circuit:1000012,"
                    "procedural:technical:1000010",
}


class _Built(Exception):
    """What the trainer stubs raise: the config the command built, before any work."""


@pytest.fixture
def cli_config(monkeypatch):
    """The config a ``racing`` command line builds: the command run, from the repository root, up to
    its trainer, which stops it."""
    import racing.cli.coupling as coupling_cli
    import racing.cli.perception as perception_cli

    def stop(*args, **kwargs):
        [config] = [a for a in args if isinstance(a, (PerceptionTrainConfig, SegmenterTrainConfig, CollectConfig,
                                                      CoupledConfig))]
        raise _Built(config)

    for module, trainer in [(perception_cli, "train_perception"), (perception_cli, "train_segmenter"),
                            (perception_cli, "run_collect"), (coupling_cli, "train_coupled")]:
        monkeypatch.setattr(module, trainer, stop)
    monkeypatch.chdir(PIPELINES.parent)

    def build(args: list[str]):
        result = CliRunner().invoke(app, args)
        assert isinstance(result.exception, _Built), (args, result.output, result.exception)
        return result.exception.args[0]
    return build


@pytest.mark.parametrize("recipe, script, command", [
    ("perception_uniform.toml", "perception.sh", "train-perception"),
    ("perception_heuristic.toml", "perception.sh", "train-perception"),
    ("perception_gradient.toml", "perception.sh", "train-perception"),
    ("segmenter_ce_pretrain.toml", "segmenter_ce.sh", "train-perception"),
    ("segmenter_ce.toml", "segmenter_ce.sh", "train-perception"),
    ("segmenter_wasserstein.toml", "segmenter_wasserstein.sh", "train-perception"),
    ("segmenter_wasserstein_learned.toml", "segmenter_wasserstein_learned.sh", "train-perception"),
    ("collect.toml", "perception.sh", "collect"),
    ("collect.toml", "segmenter_ce.sh", "collect"),
    ("coupled.toml", "coupled.sh", "train-coupled"),
])
def test_a_pipeline_gives_its_recipe_and_paths_and_gets_the_config_of_its_old_flags(recipe, script, command,
                                                                                    cli_config):
    weighting = recipe.removeprefix("perception_").removesuffix(".toml")  # perception.sh's loop variable
    commands = [[a.replace("$weighting", weighting) for a in args] for args in _shell_commands(script, command)]
    [args] = [a for a in commands if _flags(a).get("--config") == f"pipelines/{recipe}"]
    paths = {flag: value for flag, value in _flags(args).items() if flag != "--config"}
    assert set(paths) <= PATHS, f"{script}: options beside the recipe that are not paths: {set(paths) - PATHS}"
    old = [command, *(part for flag, value in paths.items() for part in (flag, value)), *shlex.split(OLD_FLAGS[recipe])]
    from_recipe = cli_config([command, *args])
    assert from_recipe == cli_config(old) == _expected(command, shlex.split(OLD_FLAGS[recipe]))


def test_options_given_beside_a_recipe_override_it(cli_config):
    config = cli_config(["train-perception", "--config", "pipelines/segmenter_wasserstein_learned.toml",
                         "--ground-matrix", "pipelines/ground_matrix.toml", "--epochs", "2", "--rl-steps", "0",
                         "--lr", "1e-4", "--task", "joint"])
    assert (config.task, config.epochs, config.learning_rate, config.learned.rl_steps, config.learned.rounds,
            config.max_train_frames) == ("joint", 2, 1e-4, 0, 3, 12000)
    config = cli_config(["collect", "--config", "pipelines/collect.toml", "--procedural-style", "hairpin",
                         "--train-tracks", "sweepfield"])
    assert (config.procedural_styles, config.train_tracks, config.procedural_tracks) == (("hairpin",), ("sweepfield",),
                                                                                         150)
    config = cli_config(["train-coupled", "--config", "pipelines/coupled.toml", "--supervised-weight", "0.5",
                         "--eval-tracks", "procedural:7"])
    assert (config.perception.supervised_weight, config.perception.learning_rate, config.eval_tracks,
            config.torch_threads) == (0.5, 1e-5, ("procedural:7",), 1)


def test_without_a_recipe_the_commands_build_the_configs_defaults(cli_config):
    assert cli_config(["train-perception"]) == PerceptionTrainConfig()
    assert cli_config(["train-perception", "--task", "segmentation"]) == SegmenterTrainConfig()
    assert cli_config(["collect"]) == CollectConfig()
    assert cli_config(["train-coupled"]) == CoupledConfig()


def test_options_override_a_recipe_and_none_leaves_its_value():
    recipe = PIPELINES / "segmenter_wasserstein_learned.toml"
    config = training_config(recipe, None, {"epochs": 2, "learned.rl_steps": 0, "seed": None})
    assert (config.epochs, config.learned.rl_steps, config.learned.rounds, config.seed) == (2, 0, 3, 0)
    assert training_config(recipe, None, {"task": "joint"}).task == "joint"
    coupled = CoupledConfig.from_toml(PIPELINES / "coupled.toml", {"perception.supervised_weight": 0.5})
    assert coupled.perception.supervised_weight == 0.5 and coupled.perception.learning_rate == 1e-5
    assert with_overrides({"a": {"b": 1}}, {"a.b": 2, "c": None}) == {"a": {"b": 2}}


@pytest.mark.parametrize("half, ce", [("segmenter_half_pretrain.toml", "segmenter_ce_pretrain.toml"),
                                      ("segmenter_half.toml", "segmenter_ce.toml")])
def test_the_half_width_recipes_are_segmenter_ce_s_at_half_the_width_on_one_thread(half, ce):
    from dataclasses import replace

    from racing.perception.segmentation.model import SegNetConfig

    thin = training_config(PIPELINES / half)
    assert thin.model == SegNetConfig(encoder_channels=(8, 16, 32, 64), bottleneck_channels=128)
    assert replace(thin, model=SegNetConfig()) == replace(training_config(PIPELINES / ce), torch_threads=1)
