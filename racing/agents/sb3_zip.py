"""Drive any stable-baselines3 PPO or A2C zip, such as one RL Zoo trained on ``racing/Track-v0``.

A plain SB3 zip has no ``racing.json``: nothing in it says which env it was trained in, so the env
config is given (``racing evaluate --agent X.zip --env-config FILE``; ``racing/Track-v0``'s defaults
otherwise). Nothing in the zip is unpickled: the policy's layout comes from the readable parts of
its ``data`` JSON (the policy class's name, the ``net_arch`` and the activation's name, ``use_sde``),
its weights from ``policy.pth`` through ``torch.load(weights_only=True)``, and the spaces from
the env config, checked against the shapes the zip records. Only the MLP actor-critic on the
sonar vector (``MlpPolicy``) is read, and a ``policy_kwargs`` key this reader does not understand
is refused rather than guessed.
"""

from __future__ import annotations

import json
import re
import zipfile
from pathlib import Path

from stable_baselines3.common.policies import ActorCriticPolicy
from torch import nn

from racing.agents.checkpoint import METADATA_NAME, CheckpointError, load_policy_weights
from racing.agents.policy import SonarAgent
from racing.configuration import load_config
from racing.envs.track_env import TrackEnv, TrackEnvConfig

ACTIVATIONS = {cls.__name__: cls for cls in (nn.Tanh, nn.ReLU, nn.LeakyReLU, nn.ELU, nn.GELU, nn.SiLU, nn.Sigmoid)}
TRAINING_ONLY_KWARGS = ("log_std_init", "ortho_init", "optimizer_class", "optimizer_kwargs", "normalize_images",
                        "share_features_extractor")
"""``policy_kwargs`` that shape training only: the weights read replace what they set."""
LAYOUT_KWARGS = ("net_arch", "activation_fn", "full_std", "use_expln")


def is_racing_checkpoint(path: str | Path) -> bool:
    """True unless ``path`` is a zip with SB3's ``data`` and no ``racing.json`` (what cannot be
    read as a zip is left to the racing reader, which says why)."""
    try:
        with zipfile.ZipFile(path) as archive:
            names = archive.namelist()
    except (OSError, zipfile.BadZipFile, EOFError):
        return True
    return METADATA_NAME in names or "data" not in names


def read_env_config(path: str | Path) -> TrackEnvConfig:
    """``--env-config``: a TOML of ``TrackEnvConfig`` keys, at the top or in an ``[env]`` table (as
    in an agent recipe)."""
    return load_config(TrackEnvConfig, path, table="env")


def _data(path: Path) -> dict:
    try:
        with zipfile.ZipFile(path) as archive:
            raw = archive.read("data")
    except (OSError, zipfile.BadZipFile, EOFError, KeyError) as err:
        raise CheckpointError(f"{path}: not a stable-baselines3 zip ({err})") from None
    try:
        data = json.loads(raw)
    except (ValueError, RecursionError) as err:
        raise CheckpointError(f"{path}: its data entry is not valid JSON: {err}") from None
    if not isinstance(data, dict):
        raise CheckpointError(f"{path}: its data entry is not a JSON object")
    return data


def _readable(entry) -> dict:
    """An entry SB3 wrote as a pickle beside its readable attributes: the attributes only."""
    if not isinstance(entry, dict):
        return {}
    return {k: v for k, v in entry.items() if k not in (":type:", ":serialized:")}


def _layout(path: Path, data: dict) -> dict:
    """The ActorCriticPolicy keyword arguments the zip's readable ``policy_kwargs`` give."""
    policy_class = _readable(data.get("policy_class"))
    if not (policy_class.get("__module__") == "stable_baselines3.common.policies"
            and "ActorCriticPolicy." in str(policy_class.get("__init__", ""))):
        raise CheckpointError(f"{path}: its policy is not stable-baselines3's ActorCriticPolicy (MlpPolicy); "
                              "only a PPO or A2C MlpPolicy on the sonar vector is driven")
    kwargs = _readable(data.get("policy_kwargs"))
    unknown = sorted(set(kwargs) - set(TRAINING_ONLY_KWARGS) - set(LAYOUT_KWARGS))
    if unknown:
        raise CheckpointError(f"{path}: policy_kwargs {', '.join(unknown)} cannot be read without unpickling; "
                              f"readable: {', '.join(LAYOUT_KWARGS + TRAINING_ONLY_KWARGS)}")
    layout = {k: kwargs[k] for k in ("net_arch", "full_std", "use_expln") if k in kwargs}
    if "activation_fn" in kwargs:
        found = re.fullmatch(r"<class 'torch\.nn\.modules\.activation\.(\w+)'>", str(kwargs["activation_fn"]))
        if found is None or found.group(1) not in ACTIVATIONS:
            raise CheckpointError(f"{path}: activation_fn {kwargs['activation_fn']} is not one of torch.nn's "
                                  f"{', '.join(ACTIVATIONS)}")
        layout["activation_fn"] = ACTIVATIONS[found.group(1)]
    layout["use_sde"] = data.get("use_sde") is True
    return layout


def _check_shape(path: Path, data: dict, key: str, space) -> None:
    recorded = _readable(data.get(key)).get("_shape")
    if recorded is not None and list(recorded) != list(space.shape):
        raise CheckpointError(f"{path}: its {key} has shape {list(recorded)}; the env config gives "
                              f"{list(space.shape)} (give the env it was trained in with --env-config)")


def load_sb3_agent(path: str | Path, env_config: TrackEnvConfig = TrackEnvConfig()) -> SonarAgent:
    """The policy of a stable-baselines3 PPO/A2C zip as a :class:`SonarAgent` in ``env_config``,
    read without unpickling anything."""
    path = Path(path)
    data = _data(path)
    layout = _layout(path, data)
    env = TrackEnv(observation="sonar", config=env_config)
    observation_space, action_space = env.observation_space, env.action_space
    env.close()
    _check_shape(path, data, "observation_space", observation_space)
    _check_shape(path, data, "action_space", action_space)
    try:
        policy = ActorCriticPolicy(observation_space, action_space, lr_schedule=lambda _: 0.0, ortho_init=False,
                                   **layout)
    except (TypeError, ValueError, AssertionError) as err:
        raise CheckpointError(f"{path}: its policy_kwargs do not build a policy: {err}") from None
    load_policy_weights(policy, path, "the policy its data describes")
    steps = data.get("num_timesteps")
    metadata = {"format": "stable-baselines3", "num_timesteps": steps if isinstance(steps, int) else 0,
                "seed": data.get("seed")}
    return SonarAgent(policy, env_config, metadata)


def load_agent(path: str | Path, env_config: TrackEnvConfig | None = None) -> SonarAgent:
    """A racing agent checkpoint, or any stable-baselines3 PPO/A2C zip driven in ``env_config``
    (``racing/Track-v0``'s defaults when None); a racing checkpoint records its own env."""
    if is_racing_checkpoint(path):
        if env_config is not None:
            raise CheckpointError(f"{path}: a racing checkpoint records the env it was trained in; "
                                  "--env-config is for a plain stable-baselines3 zip")
        return SonarAgent.load(path)
    return load_sb3_agent(path, env_config or TrackEnvConfig())
