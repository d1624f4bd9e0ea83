"""Bad inputs on the command line: each gives one line, ``error: <input>: <problem>``, exit code 2.

Every case names the input the message must name and a piece of the problem; none may print a
traceback or anything besides that line.
"""

import json
import math
import zipfile
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from racing.cli import app
from racing.agents.sweep import SweepDriving
from racing.perception.common.checkpoint import load_perception, save_perception
from racing.perception.common.dataset import FORMAT, FORMAT_VERSION, shard_arrays_spec, write_manifest, write_shard
from racing.shipped import SONAR_AGENT, ray_cnn
from racing.sim.sensors import ray_angles
from tests.conftest import REAL_TRACKS

CSV = str(REAL_TRACKS / "Spielberg.csv")


def agent_with(directory: Path, name: str, change=None, policy: bytes | None = None) -> Path:
    """The shipped agent with ``change`` applied to its racing.json (or the document it returns),
    or with ``policy`` as its policy.pth."""
    path = directory / f"{name}.zip"
    with zipfile.ZipFile(SONAR_AGENT) as source, zipfile.ZipFile(path, "w") as archive:
        for entry in source.namelist():
            content = source.read(entry)
            if entry == "racing.json" and change is not None:
                document = json.loads(content)
                document = change(document) or document
                content = json.dumps(document)
            elif entry == "policy.pth" and policy is not None:
                content = policy
            archive.writestr(entry, content)
    return path


def dataset_with_infinite_gradient(directory: Path) -> Path:
    angles = [float(a) for a in ray_angles("uniform")]
    spec = shard_arrays_spec(len(angles), 2)
    shards = []
    for split in ("train", "dev"):
        arrays = {key: np.full((4, *shape), 0.5 if np.dtype(dtype).kind == "f" else 0, dtype=dtype)
                  for key, (shape, dtype) in spec.items()}
        if split == "train":
            arrays["action_grad"][2, 0, 5] = math.inf
        file = f"{split}-00000.npz"
        shards.append({"file": file, "split": split, "rows": 4, "tracks": ["Sweepfield"],
                       "sha256": write_shard(directory / file, arrays)})
    write_manifest(directory, {"format": FORMAT, "format_version": FORMAT_VERSION, "ray_angles_deg": angles,
                               "n_actions": 2, "shards": shards})
    return directory


@pytest.fixture(scope="module")
def inputs(tmp_path_factory) -> dict[str, str]:
    d = tmp_path_factory.mktemp("bad")
    (d / "afile").write_text("x")
    (d / "adir").mkdir()
    (d / "deep.json").write_text("[" * 100_000 + "]" * 100_000)

    def set_env(key, value):
        def change(document):
            document["config"][key] = value  # the shipped agent's config is version 1: env keys at the top
        return change

    def set_bounds(value):
        def change(document):
            document["action_space"]["low"] = [value, value]
        return change

    agents = {
        "list": lambda document: [document],
        "no_space": lambda document: {k: v for k, v in document.items() if k != "observation_space"},
        "nan_bounds": set_bounds(math.nan),
        "str_bounds": set_bounds("low"),
        "rays": set_env("ray_angles", "bogus"),
        "hz0": set_env("control_hz", 0),
        "hz_neg": set_env("control_hz", -20.0),
        "fly": set_env("action", "fly"),
        "log_std": set_env("log_std_init", "small"),
    }
    paths = {name: str(agent_with(d, name, change)) for name, change in agents.items()}
    paths["garbage_pth"] = str(agent_with(d, "garbage_pth", policy=b"\x80\x04garbage"))
    model, metadata = load_perception(ray_cnn())
    header = {k: v for k, v in metadata.items() if k not in ("format", "format_version", "racing_version", "model")}
    short = d / "short.safetensors"
    save_perception(short, model, {**header, "ray_angles_deg": metadata["ray_angles_deg"][:-1]})
    paths["short_cnn"] = str(short)
    tomls = {"seed": "seed = -5", "n_envs": "n_envs = 2.5", "hidden": "hidden_sizes = 64", "gamma": 'gamma = "x"',
             "toml_hz": "[env]\ncontrol_hz = 0", "toml_fly": '[env]\naction = "fly"',
             "epochs": "[sonarnet]\nepochs = 0", "rounds": "[segnet]\n[segnet.learned]\nrounds = 0",
             "epochz": "[sonarnet]\nepochz = 8", "shard_rows": "shard_rows = 0", "sede": "[collect]\nsede = 0",
             "agent_lr": "[agent]\nlearning_rate = -1e-4", "agent_lr_key": "[agent]\nlr = 1e-4",
             "two_tables": "[sonarnet]\nepochs = 2\n[segnet]\nepochs = 2"}
    for name, text in tomls.items():
        (d / f"{name}.toml").write_text(text + "\n")
        paths[f"{name}_toml"] = str(d / f"{name}.toml")
    (d / "binary.toml").write_bytes(bytes(range(256)))
    (d / "env.toml").write_text("[env]\ncontrol_hz = 20.0\n")
    paths["env_toml"] = str(d / "env.toml")
    with zipfile.ZipFile(d / "plain.zip", "w") as archive:
        archive.writestr("notes.txt", "not a model")
    paths["plain_zip"] = str(d / "plain.zip")
    (d / "data").mkdir()
    paths["data"] = str(dataset_with_infinite_gradient(d / "data"))
    return {"file": str(d / "afile"), "dir": str(d / "adir"), "deep": str(d / "deep.json"),
            "binary_toml": str(d / "binary.toml"), "png": str(d / "out.png"), **paths}


CASES = [
    # outputs that are directories, or sit under a file, for every command that writes
    (["tracks", "show", "meadow", "--out", "{dir}"], "{dir}", "is a directory"),
    (["tracks", "show", "meadow", "--out", "{file}/x.png"], "{file}/x.png", "{file} is a file"),
    (["tracks", "import", CSV, "--out", "{dir}"], "{dir}", "is a directory"),
    (["tracks", "generate", "--seed", "1", "--out", "{file}/x.json"], "{file}/x.json", "is a file"),
    (["train-agent", "--out", "{file}"], "{file}", "is a file"),
    (["train-agent", "--out", "{file}/run"], "{file}/run", "is a file"),
    (["evaluate", "--json", "{dir}"], "{dir}", "is a directory"),
    (["evaluate", "--plot", "{file}/p.png"], "{file}/p.png", "is a file"),
    (["evaluate", "--video", "{dir}"], "{dir}", "is a directory"),
    (["select-agent", str(SONAR_AGENT), "--tracks", "meadow", "--out", "{dir}"], "{dir}", "is a directory"),
    (["select-agent", str(SONAR_AGENT), "--tracks", "meadow", "--json", "{file}/s.json"], "{file}/s.json",
     "is a file"),
    (["collect", "--out", "{file}"], "{file}", "is a file"),
    (["plot-weightings", "--out", "{dir}"], "{dir}", "is a directory"),
    (["train-perception", "--out", "{file}"], "{file}", "is a file"),
    (["train-coupled", "--out", "{file}/c"], "{file}/c", "is a file"),
    # seeds, non-finite numbers, splits and tracks
    (["evaluate", "--seed", "-1"], "--seed", "must be at least 0, not -1"),
    (["train-agent", "--seed", "-1"], "--seed", "must be at least 0"),
    (["train-agent", "--sonar-source", "sonar"], "--sonar-source", "is not true, oracle or pixels"),
    (["select-agent", "{file}", "--tracks", "meadow", "--sonar-source", "sonar"], "--sonar-source",
     "is not true, oracle or pixels"),
    (["sweep", "--config", "{file}", "--seeds", "1", "--rule", "{file}", "--out", "{dir}/sweep", "--sonar-source",
      "sonar"], "--sonar-source", "is not true, oracle or pixels"),
    (["select-agent", str(SONAR_AGENT), "--tracks", "meadow", "--seed", "-3"], "--seed", "must be at least 0"),
    (["collect", "--seed", "-1"], "--seed", "must be at least 0"),
    (["train-perception", "--seed", "-1"], "--seed", "must be at least 0"),
    (["train-coupled", "--seed", "-1"], "--seed", "must be at least 0"),
    (["bench", "--seed", "-1"], "--seed", "must be at least 0"),
    (["tracks", "generate", "--seed", "-1", "--out", "{png}"], "--seed", "must be at least 0"),
    (["evaluate", "--max-seconds", "inf"], "--max-seconds", "must be a finite number, not inf"),
    (["train-coupled", "--eval-seconds", "inf"], "--eval-seconds", "must be a finite number"),
    (["train-coupled", "--agent-lr", "inf"], "--agent-lr", "must be a finite number"),
    (["train-perception", "--lr", "inf"], "--lr", "must be a finite number"),
    (["bench", "--track", "nosuch"], "nosuch", "no such track"),
    (["tracks", "generate", "--seed", "1", "--split", "bogus", "--out", "{png}"], "--split", "unknown split 'bogus'"),
    (["tracks", "import", CSV, "--split", "bogus", "--out", "{png}"], "--split", "unknown split 'bogus'"),
    (["tracks", "show", "{deep}", "--out", "{png}"], "{deep}", "nested too deep"),
    # agent checkpoints
    (["evaluate", "--agent", "{dir}"], "{dir}", "is a directory without agent.zip inside"),
    (["evaluate", "--agent", "{list}"], "{list}", "racing.json must hold a JSON object, not list"),
    (["evaluate", "--agent", "{no_space}"], "{no_space}", "observation_space is missing"),
    (["evaluate", "--agent", "{nan_bounds}"], "{nan_bounds}", "action_space: low must be 2 finite numbers"),
    (["evaluate", "--agent", "{str_bounds}"], "{str_bounds}", "action_space: low must be 2 finite numbers"),
    (["evaluate", "--agent", "{rays}"], "{rays}", "unknown preset 'bogus'"),
    (["evaluate", "--agent", "{hz0}"], "{hz0}", "env.control_hz: must be positive"),
    (["evaluate", "--agent", "{hz_neg}"], "{hz_neg}", "env.control_hz: must be positive"),
    (["evaluate", "--agent", "{fly}"], "{fly}", "env.action: must be one of"),
    (["evaluate", "--agent", "{log_std}"], "{log_std}", "log_std_init: must be a finite number"),
    (["evaluate", "--agent", "{garbage_pth}"], "{garbage_pth}", "policy.pth is not readable weights"),
    (["train-coupled", "--agent", "{hz0}"], "{hz0}", "env.control_hz: must be positive"),
    (["train-agent", "--resume", "{garbage_pth}", "--out", "{dir}/r"], "{garbage_pth}", "trained with"),
    (["evaluate", "--driver", "pixels", "--perception", "{short_cnn}"], "{short_cnn}",
     "ray_angles_deg must be 19 finite angles"),
    (["evaluate", "--agent", "{plain_zip}"], "{plain_zip}", "not a racing agent checkpoint (no racing.json inside)"),
    (["evaluate", "--env-config", "{env_toml}"], SONAR_AGENT.name, "a racing checkpoint records the env"),
    (["evaluate", "--env-config", "{binary_toml}"], "{binary_toml}", "not valid TOML"),
    # the drivers and the options they read
    (["evaluate", "--driver", "sonar,bogus"], "--driver", "unknown driver 'bogus'"),
    (["telemetry", "--driver", "oracle", "--tracks", "meadow", "--out", "{dir}/t"], "--driver",
     "unknown driver 'oracle'"),
    (["evaluate", "--driver", "coupled", "--agent", str(SONAR_AGENT)], "--agent", "none of the drivers coupled"),
    (["evaluate", "--driver", "pixels", "--env-config", "{env_toml}"], "--env-config", "it is for sonar"),
    (["evaluate", "--weighting", "all"], "--weighting", "it is for ray-cnn"),
    (["evaluate", "--ray-cast", "soft"], "--ray-cast", "it is for pixels, oracle-truth"),
    (["evaluate", "--driver", "pixels", "--ray-cast", "fuzzy"], "--ray-cast", "'fuzzy' is not hard or soft"),
    (["evaluate", "--driver", "pixels", "--ray-cast", "soft", "--perception", str(ray_cnn())], "--ray-cast",
     "is a ray CNN, which regresses its rays"),
    (["evaluate", "--driver", "pixels", "--perception", "{dir}"], "{dir}",
     "is a directory without perception.safetensors inside (it holds no checkpoint)"),
    (["bench-pixels", "--weighting", "uniform,gradient"], "--weighting", "give one weighting"),
    # training configs
    (["train-agent", "--config", "{seed_toml}"], "{seed_toml}", "seed: must be at least 0"),
    (["train-agent", "--config", "{n_envs_toml}"], "{n_envs_toml}", "n_envs: must be an integer"),
    (["train-agent", "--config", "{hidden_toml}"], "{hidden_toml}", "hidden_sizes: must be a list"),
    (["train-agent", "--config", "{gamma_toml}"], "{gamma_toml}", "gamma: must be a finite number"),
    (["train-agent", "--config", "{toml_hz_toml}"], "{toml_hz_toml}", "env.control_hz: must be positive"),
    (["train-agent", "--config", "{toml_fly_toml}"], "{toml_fly_toml}", "env.action: must be one of"),
    (["train-agent", "--config", "{binary_toml}"], "{binary_toml}", "not valid TOML"),
    (["train-agent", "--config", "{dir}"], "{dir}", "is a directory"),
    # recipes of collect, train-perception and train-coupled: a bad value or unknown key names the file and key
    # path, a bad option its flag, with or without a recipe
    (["train-perception", "--config", "{epochs_toml}"], "{epochs_toml}: sonarnet.epochs", "must be positive, not 0"),
    (["train-perception", "--config", "{rounds_toml}"], "{rounds_toml}: segnet.learned.rounds", "must be positive"),
    (["train-perception", "--config", "{epochz_toml}"], "{epochz_toml}: sonarnet.epochz", "unknown key; known keys"),
    (["train-perception", "--config", "{two_tables_toml}"], "{two_tables_toml}", "holds one table"),
    (["collect", "--config", "{shard_rows_toml}"], "{shard_rows_toml}: shard_rows", "must be positive, not 0"),
    (["collect", "--config", "{sede_toml}"], "{sede_toml}: collect.sede", "unknown key"),
    (["train-coupled", "--config", "{agent_lr_toml}"], "{agent_lr_toml}: agent.learning_rate", "must be at least 0"),
    (["train-coupled", "--config", "{agent_lr_key_toml}"], "{agent_lr_key_toml}: agent.lr", "unknown key"),
    (["train-coupled", "--config", "{dir}"], "{dir}", "is a directory, not a config file"),
    (["train-perception", "--lr", "-1"], "--lr", "must be positive, not -1.0"),
    (["train-perception", "--config", "pipelines/perception_gradient.toml", "--epochs", "0"], "--epochs",
     "must be positive, not 0"),
    (["train-perception", "--task", "segmentation", "--rounds", "0"], "--rounds", "must be positive, not 0"),
    (["train-perception", "--task", "segmentation", "--loss", "hinge"], "--loss", "must be one of ce, wasserstein"),
    (["train-perception", "--task", "bogus"], "--task", "must be one of rays, segmentation, joint"),
    (["train-perception", "--weighting", "cubic"], "--weighting", "must be one of uniform"),
    (["collect", "--shard-rows", "0"], "--shard-rows", "must be positive, not 0"),
    (["collect", "--procedural-style", "flowing+curvy"], "--procedural-style", "give one or more of flowing"),
    (["collect", "--config", "pipelines/collect.toml", "--train-frames", "-5"], "--train-frames",
     "must be at least 0, not -5"),
    (["train-coupled", "--envs", "0"], "--envs", "must be positive, not 0"),
    (["train-coupled", "--config", "pipelines/coupled.toml", "--supervised-weight", "-1"], "--supervised-weight",
     "must be at least 0"),
    # options that only make sense together, from a recipe too
    (["train-perception", "--config", "pipelines/segmenter_wasserstein.toml"],
     "pipelines/segmenter_wasserstein.toml: segnet.loss wasserstein", "--ground-matrix FILE"),
    (["train-perception", "--task", "segmentation", "--loss", "wasserstein"], "--loss wasserstein",
     "--ground-matrix FILE"),
    (["train-perception", "--config", "pipelines/segmenter_ce.toml", "--ground-matrix", "pipelines/ground_matrix.toml"],
     "--ground-matrix", "the ce loss has no ground matrix"),
    (["train-perception", "--config", "pipelines/perception_gradient.toml", "--loss", "ce", "--rounds", "2"],
     "--loss, --rounds", "for segmenters only"),
    (["train-perception", "--config", "pipelines/perception_gradient.toml", "--task", "joint"], "--task",
     "joint trains a segnet model, and pipelines/perception_gradient.toml is a [sonarnet] recipe"),
    # perception data
    (["train-perception", "--data", "{data}", "--out", "{dir}/p"], "train-00000.npz",
     "'action_grad' has a NaN or infinite value in row 2"),
]


@pytest.mark.parametrize("args, names, problem", CASES, ids=lambda value: None)
def test_bad_input_gives_one_line_naming_it(inputs, args, names, problem):
    args = [arg.format(**inputs) for arg in args]
    result = CliRunner().invoke(app, args)
    output = result.output.strip()
    assert result.exit_code == 2, (args, result.output, result.exception)
    assert "\n" not in output and "Traceback" not in output, output
    assert output.startswith("error: ") and names.format(**inputs) in output and problem.format(**inputs) in output, \
        output


def test_ctrl_c_says_where_the_last_checkpoint_is(tmp_path, monkeypatch):
    def interrupted(source, config, out, resume=None, progress=True):
        (out / "last.zip").write_bytes(SONAR_AGENT.read_bytes())
        raise KeyboardInterrupt

    monkeypatch.setattr(SweepDriving, "train", interrupted)
    out = tmp_path / "run"
    out.mkdir()
    result = CliRunner().invoke(app, ["train-agent", "--out", str(out)])
    assert result.exit_code == 130
    assert result.output.strip() == f"interrupted: the last checkpoint is {out / 'last.zip'} (1,875,000 steps)"
