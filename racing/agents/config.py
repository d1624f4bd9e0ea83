"""The sonar agent's training configuration: one frozen dataclass, loadable from a TOML file."""

from __future__ import annotations

import dataclasses
import tomllib
from dataclasses import dataclass, fields
from pathlib import Path

from racing.envs.track_env import TrackEnvConfig, procedural_source
from racing.sim.sensors import mirror_symmetric, ray_angles
from racing.tracks.generator import STYLE_NAMES

ALGORITHMS = ("ppo", "a2c")


class ConfigError(ValueError):
    """A training config that cannot be used; the message names the source and the key."""


@dataclass(frozen=True)
class AgentConfig:
    """How to train a sonar agent. ``n_steps`` is per env and rollout; A2C ignores the PPO-only
    ``batch_size``, ``n_epochs``, ``clip_range`` and ``target_kl``."""

    algorithm: str = "ppo"
    total_steps: int = 3_000_000  # env steps over all envs
    seed: int = 0
    train_tracks: tuple[str, ...] = ("sweepfield",)  # shipped train-split names or train-split files
    procedural: bool = False  # also train on procedurally generated tracks
    procedural_tracks: int = 200  # the pool: generator seeds 0 … N-1 (``racing tracks generate --seed``)
    # "flowing", "technical" (hairpins, chicanes), "circuit" (straights into hairpins and chicanes),
    # several joined by "+" (the pool's seeds take them in turn), or "mixed" for "flowing+technical"
    procedural_style: str = "flowing"
    procedural_share: float = 0.5  # share of the envs that draw from the pool when ``procedural``
    n_envs: int = 8  # envs stepped in this one process (DummyVecEnv)
    n_steps: int = 256
    batch_size: int = 512
    n_epochs: int = 10
    learning_rate: float = 3e-4
    learning_rate_final: float | None = None  # anneal linearly to this by the last step; None: constant
    gamma: float = 0.99
    gae_lambda: float = 0.95
    clip_range: float = 0.2
    target_kl: float | None = None  # PPO: end a rollout's epochs early once the approximate KL passes 1.5x this
    ent_coef: float = 0.0
    vf_coef: float = 0.5
    max_grad_norm: float = 0.5
    hidden_sizes: tuple[int, ...] = (64, 64)  # per layer, leaky ReLU, separate actor and critic
    ray_features: str = "linear"  # the policy sees the rays as they are, or "log": also their logs
    log_std_init: float = -0.5
    use_sde: bool = False  # generalised state-dependent exploration (smoother, state-dependent noise)
    sde_sample_freq: int = 4  # steps between redraws of the gSDE noise matrix
    normalize_reward: bool = True  # scale rewards by a running std of the return (VecNormalize)
    # what the agent senses and does: recorded in the checkpoint and used again to evaluate it
    action: str = "steer_accel"
    full_steer_below_mps: float = 0.0  # speed-sensitive steering above this speed; 0: off (see TrackEnvConfig)
    ray_angles: str | tuple[float, ...] = "uniform"
    control_hz: float = 20.0
    include_pose: bool = False  # add the angle to the track axis and the lateral position
    sensor_noise_std: float = 0.0  # training-time noise on the normalised rays
    termination_penalty: float = 20.0  # reward subtracted when a training episode terminates
    episode_steps: int = 6000  # training episode step limit (5 simulated minutes at 20 Hz)
    start_anywhere: bool = False  # training episodes start at a random point of the lap, not the start line
    start_speed_max_mps: float = 0.0  # training episodes start at a speed drawn up to this (see TrackEnvConfig)
    start_braking_share: float = 0.0  # of start_anywhere starts, in the braking zone of a tight turn (TrackEnvConfig)
    tight_turn_radius_m: float = 25.0  # a turn tighter than this has a braking zone (TrackEnvConfig)
    braking_speed_floor_share: float = 0.0  # braking-zone starts arrive at [this share, 1] of the savable speed
    tyre_grip_floor_share: float = 1.0  # each training episode's tyre grip is drawn from [this share, 1] of the car's
    action_change_penalty: float = 0.0  # reward cost of a change of action (see TrackEnvConfig)
    mirror_symmetric: bool = False  # the actor is mirror-equivariant (racing.agents.policy.MirrorSymmetricPolicy)
    mirror_share: float = 0.0  # share of training episodes shown mirrored (racing.envs.wrappers.MirroredEpisodes)
    # bookkeeping
    # the best checkpoint is chosen on the dev track and on procedural tracks outside the training pool
    eval_tracks: tuple[str, ...] = ("meadow", "procedural:1000000", "procedural:1000001")
    eval_every_steps: int = 100_000
    eval_episodes: int = 3
    eval_max_laps: int = 2
    checkpoint_every_steps: int = 100_000
    keep_eval_checkpoints: bool = False  # also keep each evaluated policy as evaluated/step-N.zip (for later selection)
    torch_threads: int = 1  # the small MLP updates fastest on one thread; envs step in this process anyway

    def __post_init__(self) -> None:
        if self.algorithm not in ALGORITHMS:
            raise ConfigError(f"algorithm must be one of {ALGORITHMS}, not {self.algorithm!r}")
        for name in ("total_steps", "n_envs", "n_steps", "batch_size", "n_epochs", "eval_every_steps",
                     "eval_episodes", "eval_max_laps", "checkpoint_every_steps", "episode_steps", "procedural_tracks",
                     "torch_threads"):
            if getattr(self, name) < 1:
                raise ConfigError(f"{name} must be at least 1, not {getattr(self, name)}")
        if not self.hidden_sizes or min(self.hidden_sizes) < 1:
            raise ConfigError(f"hidden_sizes must be positive layer widths, not {self.hidden_sizes}")
        rates = [self.learning_rate] + ([] if self.learning_rate_final is None else [self.learning_rate_final])
        if min(rates) <= 0.0:
            raise ConfigError(f"learning rates must be positive, not {rates}")
        if self.target_kl is not None and self.target_kl <= 0.0:
            raise ConfigError(f"target_kl must be positive or absent, not {self.target_kl}")
        if self.start_speed_max_mps < 0.0:
            raise ConfigError(f"start_speed_max_mps must be at least 0, not {self.start_speed_max_mps}")
        if self.full_steer_below_mps < 0.0:
            raise ConfigError(f"full_steer_below_mps must be at least 0 (0: off), not {self.full_steer_below_mps}")
        if self.tight_turn_radius_m <= 0.0:
            raise ConfigError(f"tight_turn_radius_m must be positive, not {self.tight_turn_radius_m}")
        if not 0.0 <= self.start_braking_share <= 1.0:
            raise ConfigError(f"start_braking_share must be in [0, 1], not {self.start_braking_share}")
        if not 0.0 <= self.braking_speed_floor_share <= 1.0:
            raise ConfigError(f"braking_speed_floor_share must be in [0, 1], not {self.braking_speed_floor_share}")
        if not 0.0 < self.tyre_grip_floor_share <= 1.0:
            raise ConfigError(f"tyre_grip_floor_share must be in (0, 1], not {self.tyre_grip_floor_share}")
        if not 0.0 <= self.mirror_share <= 1.0:
            raise ConfigError(f"mirror_share must be in [0, 1], not {self.mirror_share}")
        if (self.mirror_share > 0.0 or self.mirror_symmetric) and not mirror_symmetric(ray_angles(self.ray_angles)):
            raise ConfigError("mirror_share and mirror_symmetric need ray angles symmetric about 0°, "
                              f"not {list(ray_angles(self.ray_angles))}")
        if not 0.0 <= self.procedural_share < 1.0:
            raise ConfigError(f"procedural_share must be in [0, 1), not {self.procedural_share}")
        if self.ray_features not in ("linear", "log"):
            raise ConfigError(f"ray_features must be linear or log, not {self.ray_features!r}")
        unknown = [style for style in self.procedural_styles() if style not in STYLE_NAMES]
        if unknown:
            raise ConfigError(f"procedural_style {self.procedural_style!r}: unknown style(s) {unknown}; "
                              f"styles are {', '.join(STYLE_NAMES)}, joined by '+', or 'mixed'")
        pool_seeds = set(self.procedural_pool())
        if not self.eval_tracks or pool_seeds & set(self.eval_tracks):
            raise ConfigError(f"eval_tracks must be non-empty and outside the training pool, not {self.eval_tracks}")
        if not self.train_tracks and not self.procedural:
            raise ConfigError("train_tracks is empty and procedural is off: nothing to train on")

    def procedural_styles(self) -> list[str]:
        return ["flowing", "technical"] if self.procedural_style == "mixed" else self.procedural_style.split("+")

    def procedural_pool(self) -> list[str]:
        """The procedural track sources trained on (empty without ``procedural``): seed k has
        the (k mod number of styles)-th style."""
        if not self.procedural:
            return []
        styles = self.procedural_styles()
        return [procedural_source(styles[k % len(styles)], k) for k in range(self.procedural_tracks)]

    def env_config(self) -> TrackEnvConfig:
        return TrackEnvConfig(action=self.action, full_steer_below_mps=self.full_steer_below_mps,
                              ray_angles=self.ray_angles, control_hz=self.control_hz,
                              include_pose=self.include_pose, sensor_noise_std=self.sensor_noise_std,
                              termination_penalty=self.termination_penalty, start_anywhere=self.start_anywhere,
                              start_speed_max_mps=self.start_speed_max_mps, start_braking_share=self.start_braking_share,
                              tight_turn_radius_m=self.tight_turn_radius_m,
                              braking_speed_floor_share=self.braking_speed_floor_share,
                              tyre_grip_floor_share=self.tyre_grip_floor_share,
                              action_change_penalty=self.action_change_penalty)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, values: dict, source: str = "config") -> "AgentConfig":
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise ConfigError(f"{source}: unknown key(s) {unknown}; known keys are {sorted(known)}")
        values = dict(values)
        for key in ("train_tracks", "hidden_sizes", "eval_tracks"):
            if key in values:
                values[key] = tuple(values[key])
        if isinstance(values.get("ray_angles"), list):
            values["ray_angles"] = tuple(float(a) for a in values["ray_angles"])
        try:
            return cls(**values)
        except ConfigError as err:
            raise ConfigError(f"{source}: {err}") from None
        except TypeError as err:
            raise ConfigError(f"{source}: {err}") from None

    @classmethod
    def from_toml(cls, path: str | Path) -> "AgentConfig":
        path = Path(path)
        try:
            values = tomllib.loads(path.read_text())
        except FileNotFoundError:
            raise ConfigError(f"{path}: no such config file") from None
        except tomllib.TOMLDecodeError as err:
            raise ConfigError(f"{path}: not valid TOML: {err}") from None
        return cls.from_dict(values.get("agent", values), str(path))
