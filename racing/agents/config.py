"""The sonar agent's training configuration: one frozen dataclass, loadable from a TOML file.

The env the agent senses and acts in is a nested :class:`~racing.envs.track_env.TrackEnvConfig`,
the TOML ``[env]`` table (``[env.start]``, ``[env.car]``, … inside it); the top level holds what
only training reads: the algorithm, its hyperparameters, the tracks and the bookkeeping.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from racing.configuration import ConfigError, check_fields, from_dict, load_config, positive, require, to_dict
from racing.envs.track_env import TrackEnvConfig
from racing.sim.sensors import mirror_symmetric, ray_angles
from racing.tracks.catalog import procedural_source
from racing.tracks.generator import STYLE_NAMES

ALGORITHMS = ("ppo", "a2c")


@dataclass(frozen=True)
class AgentConfig:
    """How to train a sonar agent. ``n_steps`` is per env and rollout; A2C ignores the PPO-only
    ``batch_size``, ``n_epochs`` and ``clip_range``."""

    algorithm: str = "ppo"
    total_steps: int = 3_000_000  # env steps over all envs
    seed: int = 0
    train_tracks: tuple[str, ...] = ("sweepfield",)  # shipped train-split names or train-split files
    procedural: bool = False  # also train on procedurally generated tracks
    procedural_tracks: int = 200  # the pool: generator seeds 0 … N-1 (``racing tracks generate --seed``)
    # a style of racing.tracks.generator.STYLE_NAMES, several joined by "+" (the pool's seeds take
    # them in turn), or "mixed" for "flowing+technical"
    procedural_style: str = "flowing"
    procedural_share: float = 0.5  # share of the envs that draw from the pool when ``procedural``
    n_envs: int = 8
    env_processes: int = 1  # processes the envs step in, side by side (GroupedVecEnv); 1: DummyVecEnv
    n_steps: int = 256
    batch_size: int = 512
    n_epochs: int = 10
    learning_rate: float = 3e-4
    learning_rate_final: float | None = None  # anneal linearly to this by the last step; None: constant
    gamma: float = 0.99
    gae_lambda: float = 0.95
    clip_range: float = 0.2
    ent_coef: float = 0.0
    vf_coef: float = 0.5
    max_grad_norm: float = 0.5
    hidden_sizes: tuple[int, ...] = (64, 64)  # per layer, leaky ReLU, separate actor and critic
    ray_features: str = "linear"  # the policy sees the rays as they are, or "log": also their logs
    log_std_init: float = -0.5
    use_sde: bool = False  # generalised state-dependent exploration (smoother, state-dependent noise)
    sde_sample_freq: int = 4  # steps between redraws of the gSDE noise matrix
    normalize_reward: bool = True  # scale rewards by a running std of the return (VecNormalize)
    mirror_symmetric: bool = False  # the actor is mirror-equivariant (racing.agents.policy.MirrorSymmetricPolicy)
    env: TrackEnvConfig = field(default_factory=TrackEnvConfig)  # what the agent senses and does, and its starts
    episode_steps: int = 6000  # training episode step limit (5 simulated minutes at 20 Hz)
    # bookkeeping: the best checkpoint is chosen on these tracks (never a test track, never the pool)
    eval_tracks: tuple[str, ...] = ("meadow", "procedural:1000000", "procedural:1000001")
    eval_every_steps: int = 100_000
    eval_episodes: int = 3
    eval_max_laps: int = 2
    checkpoint_every_steps: int = 100_000
    keep_eval_checkpoints: bool = False  # also keep each evaluated policy as evaluated/step-N.zip (for later selection)
    torch_threads: int = 1  # the small MLP updates fastest on one thread

    def __post_init__(self) -> None:
        check_fields(self)
        require(self.algorithm in ALGORITHMS, "algorithm", f"must be one of {', '.join(ALGORITHMS)}, "
                                                            f"not {self.algorithm!r}")
        positive(self, "total_steps", "n_envs", "n_steps", "batch_size", "n_epochs", "eval_every_steps",
                 "eval_episodes", "eval_max_laps", "checkpoint_every_steps", "episode_steps", "procedural_tracks",
                 "torch_threads", "env_processes", "learning_rate", "max_grad_norm", "clip_range", "sde_sample_freq")
        require(self.env_processes <= self.n_envs, "env_processes",
                f"must be at most n_envs ({self.n_envs}), not {self.env_processes}")
        require(self.seed >= 0, "seed", f"must be at least 0, not {self.seed}")
        require(self.learning_rate_final is None or self.learning_rate_final > 0, "learning_rate_final",
                f"must be positive or absent, not {self.learning_rate_final}")
        require(0.0 < self.gamma <= 1.0, "gamma", f"must be in (0, 1], not {self.gamma}")
        require(0.0 <= self.gae_lambda <= 1.0, "gae_lambda", f"must be in [0, 1], not {self.gae_lambda}")
        require(self.ent_coef >= 0 and self.vf_coef >= 0, "ent_coef" if self.ent_coef < 0 else "vf_coef",
                "must be at least 0")
        require(bool(self.hidden_sizes) and min(self.hidden_sizes) >= 1 and max(self.hidden_sizes) <= 4096
                and len(self.hidden_sizes) <= 16, "hidden_sizes",
                f"must be 1-16 layer widths of 1-4096, not {list(self.hidden_sizes)}")
        require(0.0 <= self.procedural_share < 1.0, "procedural_share", f"must be in [0, 1), not {self.procedural_share}")
        require(self.ray_features in ("linear", "log"), "ray_features",
                f"must be linear or log, not {self.ray_features!r}")
        require(-20.0 <= self.log_std_init <= 2.0, "log_std_init", f"must be in [-20, 2], not {self.log_std_init}")
        if self.mirror_symmetric:
            angles = ray_angles(self.env.ray_angles)
            require(mirror_symmetric(angles), "mirror_symmetric",
                    f"needs ray angles symmetric about 0°, not {list(angles)}")
        unknown = [style for style in self.procedural_styles() if style not in STYLE_NAMES]
        require(not unknown, "procedural_style", f"unknown style(s) {unknown} in {self.procedural_style!r}; "
                                                 f"styles are {', '.join(STYLE_NAMES)}, joined by '+', or 'mixed'")
        pool_seeds = set(self.procedural_pool())
        require(bool(self.eval_tracks) and not pool_seeds & set(self.eval_tracks), "eval_tracks",
                f"must be non-empty and outside the training pool, not {list(self.eval_tracks)}")
        require(bool(self.train_tracks) or self.procedural, "train_tracks",
                "is empty and procedural is off: nothing to train on")

    def procedural_styles(self) -> list[str]:
        return ["flowing", "technical"] if self.procedural_style == "mixed" else self.procedural_style.split("+")

    def procedural_pool(self) -> list[str]:
        """The procedural track sources trained on (empty without ``procedural``): seed k has
        the (k mod number of styles)-th style."""
        if not self.procedural:
            return []
        styles = self.procedural_styles()
        return [procedural_source(styles[k % len(styles)], k) for k in range(self.procedural_tracks)]

    def to_dict(self) -> dict:
        return to_dict(self)

    @classmethod
    def from_dict(cls, values: dict, source: str = "config") -> "AgentConfig":
        """A config from a checkpoint's dict; a version-1 (flat) one from an older checkpoint is migrated first."""
        try:
            return from_dict(cls, migrate(values))
        except ConfigError as err:
            raise err.under(f"{source}: ") from None

    @classmethod
    def from_toml(cls, path: str | Path, overrides: dict | None = None) -> "AgentConfig":
        """A recipe (keys at the top level or under ``[agent]``) with the command's ``overrides``."""
        return load_config(cls, path, overrides, table="agent")


# version 1's top-level fields that now live in the env table, by their new path
_V1_ENV_FIELDS = {"action": ("action",), "ray_angles": ("ray_angles",), "control_hz": ("control_hz",),
                  "include_pose": ("include_pose",), "sensor_noise_std": ("sensor_noise_std",),
                  "termination_penalty": ("termination_penalty",), "start_anywhere": ("start", "anywhere"),
                  "start_speed_max_mps": ("start", "speed_max_mps"), "start_braking_share": ("start", "braking_share"),
                  "tight_turn_radius_m": ("start", "tight_turn_radius_m"),
                  "braking_speed_floor_share": ("start", "braking_speed_floor_share")}
# version 1's knobs that were removed (no shipped recipe used them); a checkpoint is read only at their neutral value
_V1_REMOVED = {"full_steer_below_mps": 0.0, "tyre_grip_floor_share": 1.0, "action_change_penalty": 0.0,
               "mirror_share": 0.0, "target_kl": None}


def migrate(values: dict) -> dict:
    """A config dict from one of a checkpoint written before the ``env`` table (which kept the
    env's fields at the top level); unchanged if it has an ``env`` table."""
    if not isinstance(values, dict) or "env" in values:
        return values
    values = dict(values)
    env: dict = {}
    for old, path in _V1_ENV_FIELDS.items():
        if old in values:
            table = env
            for key in path[:-1]:
                table = table.setdefault(key, {})
            table[path[-1]] = values.pop(old)
    for old, neutral in _V1_REMOVED.items():
        if old in values:
            value = values.pop(old)
            if value != neutral:
                raise ConfigError(old, f"was removed (no shipped recipe used it); this config sets it to {value!r}")
    return {**values, "env": env} if env else values
