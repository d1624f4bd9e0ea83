"""``racing collect``: drive a teacher (the sonar agent) with perturbations and record what the camera saw.

The teacher drives from the true sonar. To cover the states a CNN-fed driver will reach, not
only the ideal line, every episode starts at a random point of the lap, off-centre and
yawed, the applied action carries Gaussian noise, and now and then a drift pushes the
steering to one side for a while before the teacher recovers. Every ``record_every``-th step
is recorded, with the teacher's gradient ∂(action)/∂(sonar) at that state.

With ``behaviour_perception`` (DAgger), the teacher drives on a CNN's rays instead of the true
ones, so the frames come from the states the pixel pipeline itself reaches, with its own
mistakes; the labels stay the true rays. Rounds of collect → retrain on the aggregate → collect
with the new CNN are DAgger's (Ross et al. 2011), with the true sonar as the expert.

Shards are independent: shard ``k`` of a split draws everything from the generator
``(seed, split, k)``, so a resumed collection writes the same shards an uninterrupted one
would, and shards are collected in parallel processes.
"""

from __future__ import annotations

import json
import math
import multiprocessing
import os
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable, Mapping, Protocol

import numpy as np
import torch
from tqdm import tqdm

import racing
from racing.configuration import check_fields, load_config, non_negative, positive, require, share, to_dict
from racing.envs.track_env import TrackEnv, TrackEnvConfig
from racing.envs.wrappers import FrameStack
from racing.sim.sensors import ray_angles
from racing.tracks.catalog import procedural_source, resolve_track, tracks_in_split
from racing.tracks.generator import STYLE_NAMES
from racing.perception.common.checkpoint import load_perception
from racing.perception.common.dataset import (FORMAT, FORMAT_VERSION, SPLITS, DatasetError, read_manifest, read_shard,
                                       shard_arrays_spec, write_manifest, write_shard)

if TYPE_CHECKING:  # DAgger's behaviour CNN; common imports no model at run time
    from racing.perception.sonarnet.model import SonarNet


class Teacher(Protocol):
    """What collection needs of a driver: sonar in, actions and their sonar gradient out."""

    env_config: TrackEnvConfig

    def actions(self, observations: np.ndarray) -> np.ndarray:
        """Deterministic actions (N, A) for sonar observations (N, D)."""

    def action_jacobian(self, observations: np.ndarray) -> np.ndarray:
        """∂(mean action)/∂(observation), (N, A, D)."""


def split_tracks(split: str) -> tuple[str, ...]:
    """The names of the shipped tracks of ``split``, sorted: what a split's frames come from by default."""
    return tuple(sorted(t.name for t in tracks_in_split(split)))


@dataclass(frozen=True)
class CollectConfig:
    train_tracks: tuple[str, ...] = field(default_factory=lambda: split_tracks("train"))
    dev_tracks: tuple[str, ...] = field(default_factory=lambda: split_tracks("dev"))
    test_tracks: tuple[str, ...] = field(default_factory=lambda: split_tracks("test"))
    procedural_tracks: int = 100  # also train on this many procedural tracks, split among the styles
    procedural_styles: tuple[str, ...] = ("flowing", "technical")  # style k takes seeds 0, 1, … of its share
    train_frames: int = 30_000
    dev_frames: int = 3_000
    test_frames: int = 3_000
    shard_rows: int = 1_000
    seed: int = 0
    n_frames: int = 3
    record_every: int = 2  # record every k-th control step (consecutive frames are near-duplicates)
    max_episode_steps: int = 1_200  # control steps; then a new episode, elsewhere
    start_lateral_m: float = 3.0  # start up to this far off the centre line
    start_yaw_deg: float = 10.0  # and up to this yawed against the track axis
    steer_noise_std: float = 0.1  # Gaussian noise on the applied steering
    accel_noise_std: float = 0.1  # and acceleration
    drift_probability: float = 0.01  # per control step, when not drifting already
    drift_steps: tuple[int, ...] = (10, 40)  # a drift lasts this many control steps (from, to)
    drift_steer: tuple[float, ...] = (0.2, 0.6)  # and adds this much steering, to a random side (from, to)
    behaviour_perception: str | None = None  # DAgger: a CNN checkpoint whose rays the teacher drives on

    def __post_init__(self) -> None:
        check_fields(self)
        non_negative(self, "train_frames", "dev_frames", "test_frames", "procedural_tracks", "seed", "start_lateral_m",
                     "start_yaw_deg", "steer_noise_std", "accel_noise_std")
        positive(self, "shard_rows", "record_every", "max_episode_steps", "n_frames")
        share(self, "drift_probability")
        unknown = [style for style in self.procedural_styles if style not in STYLE_NAMES]
        require(bool(self.procedural_styles) and not unknown, "procedural_styles",
                f"give one or more of {', '.join(STYLE_NAMES)}, not {list(self.procedural_styles)}")
        for name in ("drift_steps", "drift_steer"):
            low_high = getattr(self, name)
            require(len(low_high) == 2 and 0 <= low_high[0] <= low_high[1], name,
                    f"must be [from, to] with 0 <= from <= to, not {list(low_high)}")

    def sources(self, split: str) -> list[str]:
        """The track sources episodes of ``split`` are drawn from."""
        if split == "train":
            share = self.procedural_tracks // len(self.procedural_styles)
            counts = [share] * (len(self.procedural_styles) - 1)
            counts.append(self.procedural_tracks - sum(counts))
            pool = [procedural_source(style, k) for style, count in zip(self.procedural_styles, counts)
                    for k in range(count)]
            return list(self.train_tracks) + pool
        return list(self.dev_tracks if split == "dev" else self.test_tracks)

    def frames(self, split: str) -> int:
        return {"train": self.train_frames, "dev": self.dev_frames, "test": self.test_frames}[split]

    @classmethod
    def from_toml(cls, path: str | Path | None, overrides: Mapping[str, Any] | None = None) -> "CollectConfig":
        """A recipe (keys at the top level or under ``[collect]``; the defaults without one) with the
        command's ``overrides`` (dotted keys for nested tables, None for an option not given)."""
        return load_config(cls, path, overrides, table="collect")


@dataclass(frozen=True)
class ShardPlan:
    split: str
    index: int
    rows: int

    @property
    def file(self) -> str:
        return f"{self.split}-{self.index:05d}.npz"


def plan_shards(config: CollectConfig) -> list[ShardPlan]:
    plans = []
    for split in SPLITS:
        total = config.frames(split)
        for index, start in enumerate(range(0, total, config.shard_rows)):
            plans.append(ShardPlan(split, index, min(config.shard_rows, total - start)))
    return plans


def _perturbed(action: np.ndarray, config: CollectConfig, rng: np.random.Generator, drift: dict) -> np.ndarray:
    action = action.copy()
    if drift["left"] > 0:
        drift["left"] -= 1
        action[0] += drift["steer"]
    elif rng.random() < config.drift_probability:
        drift["left"] = int(rng.integers(config.drift_steps[0], config.drift_steps[1] + 1))
        drift["steer"] = float(rng.choice([-1.0, 1.0]) * rng.uniform(*config.drift_steer))
    action[0] += rng.normal(0.0, config.steer_noise_std)
    action[1:] += rng.normal(0.0, config.accel_noise_std, len(action) - 1)
    return np.clip(action, -1.0, 1.0).astype(np.float32)


def collect_shard(teacher: Teacher, config: CollectConfig, plan: ShardPlan,
                  perception: SonarNet | None = None) -> tuple[dict[str, np.ndarray], list[str]]:
    """Drive perturbed episodes until ``plan.rows`` steps are recorded; the arrays and track names.

    With ``perception`` the teacher acts on that CNN's rays (and the true speeds), not the true rays."""
    rng = np.random.default_rng([config.seed, SPLITS.index(plan.split), plan.index])
    sources = config.sources(plan.split)
    env_config = replace(teacher.env_config, sensor_noise_std=0.0, max_laps=None)
    env = FrameStack(TrackEnv(sources, observation="both", config=env_config), config.n_frames)
    n_rays = len(env.unwrapped.ray_angles_deg)
    rows: dict[str, list] = {key: [] for key in ("frames", "segmentation", "sonar", "speed", "pose", "action",
                                                   "teacher_action", "observation", "episode", "track")}
    tracks: list[str] = []
    episode = 0
    try:
        while len(rows["sonar"]) < plan.rows:
            episode_seed = int(rng.integers(2**31))
            env.reset(seed=episode_seed)  # draws the track; the second reset places the car on it
            track = env.unwrapped.track
            options = {"start_s_m": float(rng.uniform(0.0, track.length_m)),
                       "start_lateral_m": float(rng.uniform(-config.start_lateral_m, config.start_lateral_m)),
                       "start_yaw_offset_rad": math.radians(float(rng.uniform(-config.start_yaw_deg,
                                                                              config.start_yaw_deg)))}
            observation, info = env.reset(seed=episode_seed, options=options)
            if track.name not in tracks:
                tracks.append(track.name)
            drift = {"left": 0, "steer": 0.0}
            for step in range(config.max_episode_steps):
                sonar = observation["sonar"]
                clean = teacher.actions(sonar[None])[0]
                driven = clean if perception is None else teacher.actions(perceived(perception, observation)[None])[0]
                action = _perturbed(driven, config, rng, drift)
                if step % config.record_every == 0:
                    rows["frames"].append(observation["camera"])
                    rows["segmentation"].append(info["segmentation"])
                    rows["sonar"].append(sonar[:n_rays])
                    rows["speed"].append((info["vx_mps"], info["vy_mps"]))
                    rows["pose"].append((info["distance_m"], info["track_pos"], info["angle_rad"], info["laps"]))
                    rows["action"].append(action)
                    rows["teacher_action"].append(clean)
                    rows["observation"].append(sonar)
                    rows["episode"].append(episode)
                    rows["track"].append(tracks.index(track.name))
                    if len(rows["sonar"]) == plan.rows:
                        break
                observation, _, terminated, truncated, info = env.step(action)
                if terminated or truncated:
                    break
            episode += 1
    finally:
        env.close()
    observations = np.asarray(rows.pop("observation"), dtype=np.float32)
    spec = shard_arrays_spec(n_rays, env.action_space.shape[0], config.n_frames)
    arrays = {key: np.asarray(value, dtype=spec[key][1]) for key, value in rows.items()}
    arrays["action_grad"] = teacher.action_jacobian(observations)[:, :, :n_rays].astype(np.float32)
    return arrays, tracks


def perceived(model: SonarNet, observation: dict) -> np.ndarray:
    """The sonar vector with its rays predicted from the stacked frames (what PerceivedSonar hands a driver)."""
    with torch.no_grad():
        rays = model(torch.from_numpy(observation["camera"][None]))[0].numpy()
    sonar = observation["sonar"].copy()
    sonar[:len(rays)] = rays
    return sonar


def _behaviour_model(config: CollectConfig, angles_deg: list[float] | None = None) -> SonarNet | None:
    """The CNN of ``behaviour_perception``; with ``angles_deg``, checked to predict those rays."""
    if config.behaviour_perception is None:
        return None
    model, metadata = load_perception(config.behaviour_perception)
    trained_for = metadata.get("ray_angles_deg")
    if angles_deg is not None and (trained_for is None or len(trained_for) != len(angles_deg)
                                   or not np.allclose(trained_for, angles_deg)):
        raise DatasetError(f"{config.behaviour_perception}: the CNN predicts rays at {trained_for}; the teacher reads "
                           f"{angles_deg}")
    return model.eval()


class _ShardCollector:
    """A worker's teacher (and behaviour CNN), built once: a shard's arrays and track names."""

    def __init__(self, make_teacher: Callable[[], Teacher], config: CollectConfig) -> None:
        self.teacher = make_teacher()
        self.config = config
        self.perception = _behaviour_model(config)

    def __call__(self, plan: ShardPlan) -> tuple[dict[str, np.ndarray], list[str]]:
        return collect_shard(self.teacher, self.config, plan, self.perception)


def _write_shard(directory: Path, config: CollectConfig, plan: ShardPlan, arrays: dict[str, np.ndarray],
                 tracks: list[str]) -> dict:
    """The shard's file, written; its manifest entry."""
    sha256 = write_shard(directory / plan.file, arrays)
    return {"file": plan.file, "split": plan.split, "index": plan.index, "rows": plan.rows,
            "episodes": int(arrays["episode"].max()) + 1, "tracks": tracks,
            "seed": [config.seed, SPLITS.index(plan.split), plan.index], "sha256": sha256}


class _ShardWorker(_ShardCollector):
    """A pool worker: collects a shard and writes it into ``directory``."""

    def __init__(self, make_teacher: Callable[[], Teacher], config: CollectConfig, directory: Path) -> None:
        super().__init__(make_teacher, config)
        self.directory = directory

    def __call__(self, plan: ShardPlan) -> dict:
        return _write_shard(self.directory, self.config, plan, *super().__call__(plan))


_worker: _ShardWorker | None = None


def _init_worker(make_teacher, config, directory) -> None:
    global _worker
    torch.set_num_threads(1)
    _worker = _ShardWorker(make_teacher, config, directory)


def _run(plan: ShardPlan) -> dict:
    return _worker(plan)


def _shard_done(directory: Path, entry: dict, spec: dict) -> bool:
    try:
        read_shard(directory / entry["file"], entry["rows"], spec, entry["sha256"])
    except DatasetError:
        return False
    return True


def collect(make_teacher: Callable[[], Teacher], config: CollectConfig, out_dir: str | Path,
            teacher_info: dict, workers: int | None = None, progress: bool = True, ray: str | None = None) -> dict:
    """Collect every shard of ``config`` into ``out_dir`` (resuming one that is there); the manifest.

    ``make_teacher`` builds the teacher once per process (it must pickle when ``workers`` > 1).
    ``teacher_info`` describes it in the manifest; a resumed collection must match it and
    ``config`` exactly. With ``ray`` (:mod:`racing.distributed`) the shards are collected by
    Ray actors (the cluster's CPUs by default) and written here: the nodes need no shared disk.
    """
    directory = Path(out_dir)
    for split in SPLITS:
        for name in {"train": config.train_tracks, "dev": config.dev_tracks, "test": config.test_tracks}[split]:
            actual = resolve_track(name).split
            if actual != split:
                raise DatasetError(f"track {name!r} is a {actual} track; it cannot be collected as {split} data")
    teacher = make_teacher()
    angles = [float(a) for a in ray_angles(teacher.env_config.ray_angles)]
    _behaviour_model(config, angles)  # fail now, not in a worker
    n_actions = 2 if teacher.env_config.action == "steer_accel" else 3
    header = {"format": FORMAT, "format_version": FORMAT_VERSION, "racing_version": racing.__version__,
              "config": to_dict(config), "teacher": teacher_info, "ray_angles_deg": angles,
              "n_actions": n_actions, "image_px": teacher.env_config.camera.width_px}
    header = json.loads(json.dumps(header))  # tuples as lists, as they come back from the file
    shards: list[dict] = []
    if (directory / "manifest.json").exists():
        manifest = read_manifest(directory)
        for key, value in header.items():
            if key != "racing_version" and manifest.get(key) != value:
                raise DatasetError(f"{directory / 'manifest.json'}: collected with a different {key}; resume with "
                                   "the same options, or collect into a new directory")
        spec = shard_arrays_spec(len(angles), n_actions, config.n_frames)
        shards = [entry for entry in manifest["shards"] if _shard_done(directory, entry, spec)]
    done = {entry["file"] for entry in shards}
    todo = [plan for plan in plan_shards(config) if plan.file not in done]
    order = {plan.file: k for k, plan in enumerate(plan_shards(config))}

    def record(entry: dict) -> None:
        shards.append(entry)
        shards.sort(key=lambda e: order.get(e["file"], len(order)))
        write_manifest(directory, {**header, "shards": shards})

    write_manifest(directory, {**header, "shards": shards})
    total = sum(p.rows for p in plan_shards(config))
    if ray is not None:
        from racing.distributed import connect, on_actors

        connect(ray)  # before the bar: an address where nothing answers is one line
    bar = tqdm(total=total, initial=total - sum(p.rows for p in todo), desc="frames", unit="frame",
               disable=not progress)
    processes = min(workers or os.cpu_count() or 1, max(len(todo), 1))
    try:
        if ray is not None:
            for k, (arrays, tracks) in on_actors(ray, _ShardCollector, (make_teacher, config), todo, workers):
                record(_write_shard(directory, config, todo[k], arrays, tracks))
                bar.update(todo[k].rows)
        elif processes <= 1:
            worker = _ShardWorker(lambda: teacher, config, directory)
            for plan in todo:
                record(worker(plan))
                bar.update(plan.rows)
        else:
            context = multiprocessing.get_context("spawn")
            with context.Pool(processes, initializer=_init_worker, initargs=(make_teacher, config, directory)) as pool:
                for entry in pool.imap_unordered(_run, todo):
                    record(entry)
                    bar.update(entry["rows"])
    finally:
        bar.close()
    return {**header, "shards": shards}
