"""``racing/Track-v0``: drive a car around a track from sonar rays, a camera, or both."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Sequence

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from racing.configuration import ConfigError, check_fields, non_negative, positive, require
from racing.envs.starts import StartConfig, StartSampler
from racing.sim.car import Car, CarParams
from racing.sim.client import BulletClient, direct_client
from racing.sim.sensors import Camera, CameraConfig, Sonar, TrackLocator
from racing.sim.sensors import ray_angles as resolve_ray_angles
from racing.sim.world import TrackWorld, TrackWorlds, WorldConfig
from racing.tracks.catalog import PROCEDURAL, parse_procedural, procedural_source, resolve_source
from racing.tracks.generator import generate_track_spec
from racing.tracks.geometry import Track, build_track

OBSERVATIONS = ("sonar", "camera", "both")
ACTIONS = ("steer_accel", "steer_throttle_brake")


def sonar_mirror(n_rays: int, include_pose: bool) -> tuple[list[int], list[float]]:
    """The sonar vector of the mirror-image world as ``mirrored = vector[order] * sign``: the rays
    reversed (for angles symmetric about the heading), the lateral speed negated, and with
    ``include_pose`` the angle to the track axis and the lateral position negated."""
    size = n_rays + (4 if include_pose else 2)
    order = list(range(n_rays))[::-1] + list(range(n_rays, size))
    sign = [1.0] * size
    for negated in [n_rays + 1] + ([n_rays + 2, n_rays + 3] if include_pose else []):
        sign[negated] = -1.0
    return order, sign


@dataclass(frozen=True)
class TrackEnvConfig:
    """Everything about an episode except the track. Units in the names or comments.

    Fields fall in two groups. The driving fields (:data:`DRIVING_FIELDS`: sensors, actions,
    control rate, car, world) are what a trained policy was made for: a checkpoint is driven
    only in an env that matches them. The training-only fields (:data:`TRAINING_ONLY_FIELDS`:
    start-state randomisation, sensor noise, the reward's termination penalty) shape what a
    policy meets in training; :meth:`for_evaluation` resets them, so every driver is scored alike.
    """

    control_hz: float = 20.0  # agent decisions per simulated second
    physics_hz: float = 100.0  # car integration rate; a multiple of control_hz
    action: str = "steer_accel"  # or "steer_throttle_brake"
    ray_angles: str | tuple[float, ...] = "uniform"  # "uniform", "torcs" or angles in degrees
    max_range_m: float = 200.0
    sensor_noise_std: float = 0.0  # Gaussian noise on each normalised ray reading
    include_pose: bool = False  # append angle/pi and track_pos to the sonar vector
    speed_scale_mps: float = 50.0  # speeds are reported divided by this
    termination_penalty: float = 20.0  # subtracted from the reward when an episode terminates
    stuck_timeout_s: float = 5.0  # no new progress for this long ends the episode
    stuck_min_progress_m: float = 1.0
    max_backward_m: float = 10.0  # driving this far back from the best point ends the episode
    off_track_terminates: bool = True  # False: drive on until a barrier is hit
    max_laps: int | None = None  # truncate once this many laps are complete
    kept_worlds: int = 64  # sonar-only worlds one env holds for a quick switch back (about 1 MB each)
    start: StartConfig = field(default_factory=StartConfig)
    car: CarParams = field(default_factory=CarParams)
    world: WorldConfig = field(default_factory=WorldConfig)
    camera: CameraConfig = field(default_factory=CameraConfig)

    def __post_init__(self) -> None:
        check_fields(self)
        positive(self, "control_hz", "physics_hz", "max_range_m", "speed_scale_mps", "stuck_timeout_s")
        non_negative(self, "sensor_noise_std", "termination_penalty", "stuck_min_progress_m", "max_backward_m")
        require(self.action in ACTIONS, "action", f"must be one of {', '.join(ACTIONS)}, not {self.action!r}")
        substeps = self.physics_hz / self.control_hz
        require(abs(substeps - round(substeps)) <= 1e-9 and round(substeps) >= 1, "physics_hz",
                f"must be a multiple of control_hz ({self.control_hz}), not {self.physics_hz}")
        require(self.max_laps is None or self.max_laps >= 1, "max_laps", f"must be at least 1, not {self.max_laps}")
        require(self.kept_worlds >= 1, "kept_worlds", f"must be at least 1, not {self.kept_worlds}")
        try:
            resolve_ray_angles(self.ray_angles)
        except ValueError as err:
            raise ConfigError("ray_angles", str(err).removeprefix("ray_angles: ")) from None

    def driving(self) -> dict:
        """The fields a checkpoint must match to be driven, as plain values."""
        values = dataclasses.asdict(self)
        values["ray_angles"] = list(resolve_ray_angles(self.ray_angles))
        return {name: values[name] for name in DRIVING_FIELDS}

    def for_evaluation(self, max_laps: int | None) -> "TrackEnvConfig":
        """The same driving fields with the training-only ones at their defaults and the lap cap set."""
        defaults = TrackEnvConfig()
        return replace(self, max_laps=max_laps, **{name: getattr(defaults, name) for name in TRAINING_ONLY_FIELDS})


DRIVING_FIELDS = ("control_hz", "physics_hz", "action", "ray_angles", "max_range_m", "include_pose",
                  "speed_scale_mps", "car", "world", "camera")
TRAINING_ONLY_FIELDS = ("start", "sensor_noise_std", "termination_penalty")


class TrackEnv(gym.Env):
    """A car on a closed track, TORCS-style sensors, reward in metres of progress.

    ## Description
    The car (:mod:`racing.sim.car`, a dynamic bicycle model with saturating tyres) drives on a
    track built into a headless pybullet world. The agent senses range rays to the edge of the
    drivable surface ("sonar"), a grayscale front camera, or both, and steers and accelerates.

    ## Action Space
    ``Box(-1, 1, (2,), float32)`` for ``action="steer_accel"``: steering (left positive, the
    front wheels turn by ``steer * car.max_steer_rad``) and acceleration (positive throttles,
    negative brakes). ``Box(-1, 1, (3,), float32)`` for ``"steer_throttle_brake"``, throttle and
    brake taken from [-1, 1] to [0, 1].

    ## Observation Space
    - ``"sonar"``: ``Box(float32)`` of the ray readings (19 by default, range normalised to
      [0, 1], 1 = nothing within ``max_range_m``), then longitudinal and lateral speed divided by
      ``speed_scale_mps``; with ``include_pose``, also the angle to the track axis / pi and the
      lateral position (-1 right edge … 1 left edge of the drivable surface).
    - ``"camera"``: ``Box(0, 255, (1, 64, 64), uint8)``, a grayscale front view. Stack frames with
      :class:`racing.envs.wrappers.FrameStack`.
    - ``"both"``: ``Dict(sonar=..., camera=...)``.

    ``info["segmentation"]`` holds the camera frame's surface classes in camera modes;
    ``info["off_track"]`` says whether any part of the car's footprint is off the drivable surface.

    ## Rewards
    Metres of progress along the centre line this step (negative when going back), minus
    ``termination_penalty`` on the step that terminates. ``info`` has the parts:
    ``reward_progress`` and ``reward_penalty``.

    ## Starting State
    Per ``config.start`` (:class:`racing.envs.starts.StartConfig`): by default at rest on the
    centre line, up to ``jitter_s_m`` past the start line, jittered across and in heading; for
    training, anywhere on the lap, at a drawn speed the turn ahead can hold, or in the braking
    zone of a tight turn. ``reset(options=...)`` takes ``start_s_m``, ``start_lateral_m``,
    ``start_yaw_offset_rad`` and ``start_speed_mps``.

    ## Episode Termination
    Terminated when the car's footprint leaves the drivable surface (road and kerbs), when it
    touches a barrier (only reachable with ``off_track_terminates=False``), when it made no new
    progress for ``stuck_timeout_s``, or when it is ``max_backward_m`` behind its best point;
    ``info["termination"]`` says which. Truncated after ``max_laps`` laps
    (``info["truncation"] == "lap_limit"``) and by the registered step limit. A step after the
    episode ended, or before the first reset, raises ``gymnasium.error.ResetNeeded``.

    Distance and laps count net progress along the centre line from the start pose, found by
    walking the centre line from the last match: a lap counts only when the whole lap was
    driven in order, and reversing over the start line counts nothing.

    ## Arguments
    - ``track``: a track source (:func:`racing.tracks.catalog.resolve_source`: a shipped name,
      a file, ``procedural:STYLE:SEED``), ``"procedural"`` (a fresh generated track each reset),
      or a list of them (one is drawn each reset).
    - ``observation``: ``"sonar"``, ``"camera"`` or ``"both"``.
    - ``render_mode``: ``None`` or ``"rgb_array"`` (a chase view, :mod:`racing.envs.render`).
    - ``config``: a :class:`TrackEnvConfig`; ``action``, ``ray_angles``, ``sensor_noise_std``,
      ``control_hz`` and ``max_laps`` override its fields (as ``gymnasium.make`` passes them).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 20}

    def __init__(
        self,
        track: str | Path | Sequence[str | Path] = "sweepfield",
        observation: str = "sonar",
        render_mode: str | None = None,
        config: TrackEnvConfig | None = None,
        *,
        action: str | None = None,
        ray_angles: str | tuple[float, ...] | None = None,
        sensor_noise_std: float | None = None,
        control_hz: float | None = None,
        max_laps: int | None = None,
    ) -> None:
        self._init_args = dict(track=track, observation=observation, render_mode=render_mode, config=config,
                               action=action, ray_angles=ray_angles, sensor_noise_std=sensor_noise_std,
                               control_hz=control_hz, max_laps=max_laps)
        config = config or TrackEnvConfig()
        overrides = {k: v for k, v in dict(action=action, ray_angles=ray_angles, sensor_noise_std=sensor_noise_std,
                                           control_hz=control_hz, max_laps=max_laps).items() if v is not None}
        self.config = replace(config, **overrides)
        c = self.config
        if observation not in OBSERVATIONS:
            raise ValueError(f"observation must be one of {OBSERVATIONS}, not {observation!r}")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be None or 'rgb_array', not {render_mode!r}")
        self.observation_mode = observation
        self.render_mode = render_mode
        self.metadata = {**self.metadata, "render_fps": c.control_hz}
        self._substeps = int(round(c.physics_hz / c.control_hz))
        self._dt = 1.0 / c.control_hz
        self.ray_angles_deg = resolve_ray_angles(c.ray_angles)
        self._tracks = self._track_sources(track)
        self._starts = StartSampler(c.start, c.car.tyre_grip, c.kept_worlds)
        self._client: BulletClient | None = None
        self._world: TrackWorld | None = None
        self._world_key: str | None = None
        self.car = Car(c.car, c.physics_hz)
        self._half_length = 0.5 * c.car.length_m
        self._half_width = 0.5 * c.car.width_m

        n_rays = len(self.ray_angles_deg)
        extra_low = [-2.0, -2.0] + ([-1.0, -3.0] if c.include_pose else [])
        extra_high = [2.0, 2.0] + ([1.0, 3.0] if c.include_pose else [])
        self._sonar_low = np.array([0.0] * n_rays + extra_low, dtype=np.float32)
        self._sonar_high = np.array([1.0] * n_rays + extra_high, dtype=np.float32)
        sonar_space = spaces.Box(self._sonar_low, self._sonar_high, dtype=np.float32)
        camera_space = spaces.Box(0, 255, (1, c.camera.height_px, c.camera.width_px), dtype=np.uint8)
        self.observation_space = {
            "sonar": sonar_space,
            "camera": camera_space,
            "both": spaces.Dict({"sonar": sonar_space, "camera": camera_space}),
        }[observation]
        n_actions = 2 if c.action == "steer_accel" else 3
        self.action_space = spaces.Box(-1.0, 1.0, (n_actions,), dtype=np.float32)
        self._uses_camera = observation in ("camera", "both")
        self.track: Track | None = None
        self._ended: str | None = "the env was never reset"  # why step() needs a reset first
        self._last_rays: list[float] = []
        self._last_frame: np.ndarray | None = None

    # --- tracks ---------------------------------------------------------------------------
    @staticmethod
    def _track_sources(track) -> list[str]:
        if isinstance(track, (str, Path)):
            sources = [str(track)]
        else:
            sources = [str(t) for t in track]
        if not sources:
            raise ValueError("track: give at least one track name, file, or 'procedural'")
        for source in sources:  # fail now, with the track error, not at the first reset
            if source != PROCEDURAL and parse_procedural(source) is None:
                resolve_source(source)
        # a generated track is built at its first draw: its seed parsed, it cannot fail, and a pool
        # of hundreds would otherwise be generated before the first step
        return sources

    def _pick_track(self) -> tuple[str, Track]:
        source = self._tracks[int(self.np_random.integers(len(self._tracks)))] if len(self._tracks) > 1 else self._tracks[0]
        if source == PROCEDURAL:
            seed = int(self.np_random.integers(2**31))
            return procedural_source("flowing", seed), build_track(generate_track_spec(seed), procedural_source("flowing", seed))
        return source, resolve_source(source).track

    def _load_world(self, key: str, track: Track) -> None:
        if key == self._world_key and self._world is not None:
            return
        if self._client is None:
            self._client = direct_client()
            self._worlds = TrackWorlds(self._client, self.config.world,
                                       visuals=self._uses_camera or self.render_mode is not None,
                                       max_kept=self.config.kept_worlds)
        self._world = self._worlds.activate(key, track, keep=key in self._tracks)  # not a fresh seed's
        self._world_key = key
        self.track = track
        self._sonar = Sonar(self._world, self.ray_angles_deg, self.config.max_range_m)
        self._locator = TrackLocator.on(self._world)
        self._camera = Camera(self._world, self.config.camera) if self._uses_camera else None
        self._renderer = None

    # --- gymnasium API --------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        key, track = self._pick_track()
        self._load_world(key, track)
        start = self._starts.sample(key, track, self.np_random, dict(options or {}))
        self.car.reset(start.x_m, start.y_m, start.yaw_rad, start.speed_mps)
        self._off_track = False
        self._pose = self._locator.reset(start.index, start.x_m, start.y_m, self.car.state.yaw)
        self._distance_m = 0.0
        self._best_m = 0.0
        self._laps = 0
        self._time_s = 0.0
        self._checkpoint_m = 0.0
        self._checkpoint_time_s = 0.0
        self._ended = None
        obs, segmentation = self._observe()
        return obs, self._info(0.0, 0.0, None, None, segmentation)

    def step(self, action):
        if self._ended is not None:
            raise gym.error.ResetNeeded(f"call reset() before step(): {self._ended}")
        steer, throttle, brake = self._controls(action)
        c = self.config
        # simulate
        surface = self._surface  # the road under the car, as last observed; None on a flat track
        self.car.advance(steer, throttle, brake, self._substeps,
                         None if surface is None else (surface.gradient_x, surface.gradient_y))
        self._time_s += self._dt
        s = self.car.state
        pose = self._locator.locate(s.x, s.y, s.yaw)
        self._pose = pose
        self._distance_m += pose.progress_m
        if self._distance_m > self._best_m:
            self._best_m = self._distance_m
            self._laps = int(self._best_m // self.track.length_m)
        # observe
        obs, segmentation = self._observe()
        # terminated / truncated
        termination = self._termination(pose)
        truncation = "lap_limit" if c.max_laps is not None and self._laps >= c.max_laps and termination is None else None
        # reward
        penalty = -c.termination_penalty if termination is not None else 0.0
        reward = pose.progress_m + penalty
        info = self._info(pose.progress_m, penalty, termination, truncation, segmentation)
        if termination or truncation:
            self._ended = f"the episode ended ({termination or truncation})"
        return obs, float(reward), termination is not None, truncation is not None, info

    def _controls(self, action) -> tuple[float, float, float]:
        a = np.asarray(action, dtype=np.float64).reshape(-1)
        if a.shape != self.action_space.shape:
            raise ValueError(f"action must have shape {self.action_space.shape}, got {a.shape}")
        if not np.all(np.isfinite(a)):
            raise ValueError(f"action has a NaN or infinite value: {a}")
        a = np.clip(a, -1.0, 1.0)
        steer = float(a[0])
        if self.config.action == "steer_accel":
            accel = float(a[1])
            return steer, max(accel, 0.0), max(-accel, 0.0)
        return steer, 0.5 * (float(a[1]) + 1.0), 0.5 * (float(a[2]) + 1.0)

    def _termination(self, pose) -> str | None:
        c = self.config
        ext = self._half_length * abs(math.sin(pose.angle_rad)) + self._half_width * abs(math.cos(pose.angle_rad))
        left_reach = pose.lateral_m + ext
        right_reach = pose.lateral_m - ext
        self._off_track = left_reach > pose.left_edge_m or right_reach < -pose.right_edge_m
        if self._off_track:
            if c.off_track_terminates:
                return "off_track"
            i = pose.index
            if left_reach > self._world.barrier_left_m[i] or right_reach < -self._world.barrier_right_m[i]:
                return "crashed"
        if self._distance_m < self._best_m - c.max_backward_m:
            return "backwards"
        if self._best_m >= self._checkpoint_m + c.stuck_min_progress_m:
            self._checkpoint_m = self._best_m
            self._checkpoint_time_s = self._time_s
        elif self._time_s - self._checkpoint_time_s > c.stuck_timeout_s:
            return "stuck"
        return None

    def _observe(self):
        s = self.car.state
        segmentation = None
        frame = None
        surface = self._surface = self._locator.surface()
        if self.observation_mode != "camera":
            rays = self._sonar.read(s.x, s.y, s.yaw, surface)
            if self.config.sensor_noise_std > 0.0:
                rays = list(np.asarray(rays) + self.np_random.normal(0.0, self.config.sensor_noise_std, len(rays)))
            self._last_rays = rays
            scale = self.config.speed_scale_mps
            values = rays + [s.vx / scale, s.vy / scale]
            if self.config.include_pose:
                values += [self._pose.angle_rad / math.pi, self._pose.track_pos]
            sonar = np.clip(np.array(values, dtype=np.float32), self._sonar_low, self._sonar_high)
        if self._uses_camera:
            gray, segmentation = self._camera.capture(s.x, s.y, s.yaw, surface)
            frame = gray[None]
            self._last_frame = gray
        if self.observation_mode == "sonar":
            return sonar, None
        if self.observation_mode == "camera":
            return frame, segmentation
        return {"sonar": sonar, "camera": frame}, segmentation

    def _info(self, progress: float, penalty: float, termination, truncation, segmentation) -> dict:
        s = self.car.state
        pose = self._pose
        info = {
            "track": self.track.name,
            "distance_m": self._distance_m,
            "laps": self._laps,
            "sim_time_s": self._time_s,
            "speed_mps": self.car.speed,
            "vx_mps": s.vx,
            "vy_mps": s.vy,
            "yaw_rate_rps": s.r,  # a gyro's reading: with the speeds, the car's odometry
            "angle_rad": pose.angle_rad,
            "track_pos": pose.track_pos,
            "lateral_m": pose.lateral_m,
            "off_track": self._off_track,
            "reward_progress": progress,
            "reward_penalty": penalty,
            "termination": termination,
            "truncation": truncation,
        }
        if segmentation is not None:
            info["segmentation"] = segmentation
        return info

    # --- rendering ------------------------------------------------------------------------
    def render(self):
        if self.render_mode != "rgb_array":
            return None
        from racing.envs.render import ChaseRenderer

        if self._renderer is None:
            self._renderer = ChaseRenderer(self._world, self.config.car, self._sonar)
        s = self.car.state
        return self._renderer.render(s.x, s.y, s.yaw, self._last_rays, self._last_frame, self._surface)

    def close(self) -> None:
        if self._client is not None:
            if self._world is not None:
                self._world.remove()
            self._client.disconnect()
            self._client = None
            self._world = None
            self._world_key = None

    def __getstate__(self):
        return self._init_args

    def __setstate__(self, state) -> None:
        self.__init__(**state)
