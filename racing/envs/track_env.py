"""``racing/Track-v0``: drive a car around a track from sonar rays, a camera, or both."""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Sequence

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from racing.sim.car import GRAVITY_MPS2, Car, CarParams
from racing.sim.client import BulletClient, direct_client
from racing.sim.sensors import Camera, CameraConfig, Sonar, TrackLocator
from racing.sim.sensors import ray_angles as resolve_ray_angles
from racing.sim.world import TrackWorld, WorldConfig
from racing.tracks.catalog import resolve_track
from racing.tracks.errors import TrackError
from racing.tracks.generator import STYLE_NAMES, generate_track_spec
from racing.tracks.geometry import Track, build_track

OBSERVATIONS = ("sonar", "camera", "both")
ACTIONS = ("steer_accel", "steer_throttle_brake")
PROCEDURAL = "procedural"


def procedural_source(style: str, seed: int) -> str:
    """The track source of a generated track: ``procedural:SEED`` (flowing) or ``procedural:STYLE:SEED``."""
    return f"{PROCEDURAL}:{seed}" if style == "flowing" else f"{PROCEDURAL}:{style}:{seed}"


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


@functools.lru_cache(maxsize=512)
def procedural_track(seed: int, style: str = "flowing") -> Track:
    """The procedural track of ``seed`` (cached: a training pool of seeds is built once)."""
    return build_track(generate_track_spec(seed, style=style), procedural_source(style, seed))


def parse_procedural(source: str) -> tuple[str, int] | None:
    """``procedural:SEED`` or ``procedural:STYLE:SEED`` as (style, seed); None for other sources."""
    parts = source.split(":")
    if parts[0] != PROCEDURAL or len(parts) not in (2, 3):
        return None
    style = parts[1] if len(parts) == 3 else "flowing"
    try:
        return style, int(parts[-1])
    except ValueError:
        raise ValueError(f"track {source!r}: the seed after the last ':' must be an integer") from None


@dataclass(frozen=True)
class TrackEnvConfig:
    """Everything about an episode except the track. Units in the names or comments."""

    control_hz: float = 20.0  # agent decisions per simulated second
    physics_hz: float = 100.0  # car integration rate; a multiple of control_hz
    action: str = "steer_accel"  # or "steer_throttle_brake"
    # speed-sensitive steering: above this speed (0: never) full steering turns the wheels by
    # car.max_steer_rad * this / speed, not by car.max_steer_rad
    full_steer_below_mps: float = 0.0
    ray_angles: str | tuple[float, ...] = "uniform"  # "uniform", "torcs" or angles in degrees
    max_range_m: float = 200.0
    sensor_noise_std: float = 0.0  # Gaussian noise on each normalised ray reading
    include_pose: bool = False  # append angle/pi and track_pos to the sonar vector
    speed_scale_mps: float = 50.0  # speeds are reported divided by this
    termination_penalty: float = 20.0  # subtracted from the reward when an episode terminates
    action_change_penalty: float = 0.0  # times the squared change of the action since the last step, subtracted
    stuck_timeout_s: float = 5.0  # no new progress for this long ends the episode
    stuck_min_progress_m: float = 1.0
    max_backward_m: float = 10.0  # driving this far back from the best point ends the episode
    off_track_terminates: bool = True  # False: drive on until a barrier is hit
    max_laps: int | None = None  # truncate once this many laps are complete
    start_jitter_s_m: float = 10.0  # start up to this far past the start line
    start_anywhere: bool = False  # start at a uniformly drawn point of the lap instead (training variety)
    start_jitter_lateral_m: float = 1.0
    start_jitter_yaw_deg: float = 3.0
    start_speed_mps: float = 0.0
    start_speed_max_mps: float = 0.0  # above start_speed_mps: the start speed is drawn up to this (training variety)
    start_speed_grip_share: float = 0.8  # a drawn start speed is capped at this share of the grip of the turn ahead
    start_speed_lookahead_m: float = 30.0  # how far ahead of the start that turn is looked for
    start_braking_share: float = 0.0  # with start_anywhere: this share of starts is in the braking zone of a tight turn
    braking_zone_m: float = 250.0  # the stretch before a tight turn such starts are drawn from
    braking_speed_floor_share: float = 0.0  # such starts' speed is drawn from [this share, 1] of their cap
    tight_turn_radius_m: float = 25.0  # a centre-line radius below this makes a turn tight
    tyre_grip_floor_share: float = 1.0  # each episode's tyre grip is drawn from [this share, 1] of car.tyre_grip
    car: CarParams = field(default_factory=CarParams)
    world: WorldConfig = field(default_factory=WorldConfig)
    camera: CameraConfig = field(default_factory=CameraConfig)


class TrackEnv(gym.Env):
    """A car on a closed track, TORCS-style sensors, reward in metres of progress.

    ## Action Space
    ``Box(-1, 1, (2,), float32)`` for ``action="steer_accel"``: steering (left positive) and
    acceleration (positive throttles, negative brakes). ``Box(-1, 1, (3,), float32)`` for
    ``"steer_throttle_brake"``, throttle and brake taken from [-1, 1] to [0, 1].

    Steering turns the front wheels by ``steer * car.max_steer_rad``. With
    ``full_steer_below_mps`` the steering is speed-sensitive, as a variable-ratio rack: above that
    speed the wheel angle is ``steer * car.max_steer_rad * full_steer_below_mps / speed``. At
    40 m/s full lock asks for many times the tyres' lateral grip, so a small change of the action
    swings the car; the scaled lock keeps more of the action range useful at speed. It limits the
    wheel angle only: a turn taken too fast still slides wide.

    ## Observation Space
    - ``"sonar"``: ``Box(float32)`` of the ray readings (19 by default, range normalised to
      [0, 1], 1 = nothing within ``max_range_m``), then longitudinal and lateral speed divided by
      ``speed_scale_mps``; with ``include_pose``, also the angle to the track axis / pi and the
      lateral position (-1 right edge … 1 left edge of the drivable surface).
    - ``"camera"``: ``Box(0, 255, (1, 64, 64), uint8)``, a grayscale front view. Stack frames with
      :class:`racing.envs.wrappers.FrameStack`.
    - ``"both"``: ``Dict(sonar=..., camera=...)``.

    ``info["segmentation"]`` holds the camera frame's surface classes in camera modes.

    ## Rewards
    Metres of progress along the centre line this step (negative when going back), minus
    ``termination_penalty`` on the step that terminates, minus ``action_change_penalty`` times
    the squared change of the (clipped) action since the last step (0 by default; it discourages
    a policy that chatters between full left and full right). ``info`` has the parts:
    ``reward_progress``, ``reward_penalty`` and ``reward_smoothness``.

    ## Starting State
    At rest on the centre line, up to ``start_jitter_s_m`` past the start line, jittered across
    and in heading; with ``start_anywhere``, at a uniformly drawn point of the lap (for training:
    every corner gets met, not only those near the start line). ``reset(options=...)`` takes
    ``start_s_m``, ``start_lateral_m`` and ``start_yaw_offset_rad``. With ``start_speed_max_mps``
    above ``start_speed_mps`` the start speed is drawn uniformly between them (for training: a car
    that arrives fast at a turn), capped at ``sqrt(share * mu * g * R)`` for the tightest radius
    ``R`` of the centre line within ``start_speed_lookahead_m``, so the car is never placed in a
    turn it cannot hold; the option ``start_speed_mps`` sets it. With ``start_braking_share``, that
    share of ``start_anywhere`` starts is drawn from the ``braking_zone_m`` before a turn tighter
    than ``tight_turn_radius_m``, with the speed also capped at what braking at the same share of
    the grip can bring down to each turn ahead in that zone, ``sqrt(share * mu * g * (R + 2 d))``
    for a turn of radius ``R`` at ``d`` metres: every such start can be saved, by braking hard
    (for training: the long straights into hairpins that a uniform start rarely meets at speed).
    ``braking_speed_floor_share`` draws those starts' speed between that share of the cap (or of
    ``start_speed_max_mps`` where it is lower) and the cap itself: the car arrives near the
    fastest speed it can still save, where the braking point decides the turn.
    With ``tyre_grip_floor_share`` below 1 each episode's tyre grip is drawn from [that share, 1]
    of ``car.tyre_grip`` (the start speed caps use the drawn grip): for training, a policy that
    cannot tell the grip from its sensors should learn to brake with a margin.

    ## Episode Termination
    Terminated when the car's footprint leaves the drivable surface (road and kerbs), when it
    touches a barrier (only reachable with ``off_track_terminates=False``), when it made no new
    progress for ``stuck_timeout_s``, or when it is ``max_backward_m`` behind its best point;
    ``info["termination"]`` says which. Truncated after ``max_laps`` laps
    (``info["truncation"] == "lap_limit"``) and by the registered step limit.

    Distance and laps count net progress along the centre line from the start pose, found by
    walking the centre line from the last match: a lap counts only when the whole lap was
    driven in order, and reversing over the start line counts nothing.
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
        if c.action not in ACTIONS:
            raise ValueError(f"action must be one of {ACTIONS}, not {c.action!r}")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be None or 'rgb_array', not {render_mode!r}")
        substeps = c.physics_hz / c.control_hz
        if c.control_hz <= 0 or abs(substeps - round(substeps)) > 1e-9 or round(substeps) < 1:
            raise ValueError(f"physics_hz ({c.physics_hz}) must be a positive multiple of control_hz ({c.control_hz})")
        if not 0.0 < c.start_speed_grip_share <= 1.0:
            raise ValueError(f"start_speed_grip_share must be in (0, 1], not {c.start_speed_grip_share}")
        if not 0.0 <= c.start_braking_share <= 1.0:
            raise ValueError(f"start_braking_share must be in [0, 1], not {c.start_braking_share}")
        if not 0.0 <= c.braking_speed_floor_share <= 1.0:
            raise ValueError(f"braking_speed_floor_share must be in [0, 1], not {c.braking_speed_floor_share}")
        if not 0.0 < c.tyre_grip_floor_share <= 1.0:
            raise ValueError(f"tyre_grip_floor_share must be in (0, 1], not {c.tyre_grip_floor_share}")
        if c.full_steer_below_mps < 0.0:
            raise ValueError(f"full_steer_below_mps must be at least 0 (0: off), not {c.full_steer_below_mps}")
        if not (c.braking_zone_m > 0.0 and c.tight_turn_radius_m > 0.0):
            raise ValueError(f"braking_zone_m ({c.braking_zone_m}) and tight_turn_radius_m ({c.tight_turn_radius_m}) "
                             "must be positive")
        self.observation_mode = observation
        self.render_mode = render_mode
        self.metadata = {**self.metadata, "render_fps": c.control_hz}
        self._substeps = int(round(substeps))
        self._dt = 1.0 / c.control_hz
        self.ray_angles_deg = resolve_ray_angles(c.ray_angles)
        self._tracks = self._track_sources(track)
        self._braking_zones: dict[str, np.ndarray] = {}  # per track: centre-line indices of braking zones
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
        for source in sources:
            if source == PROCEDURAL:
                continue
            procedural = parse_procedural(source)
            if procedural is None:
                resolve_track(source)  # fail now, with the track error, not at the first reset
            elif procedural[0] not in STYLE_NAMES:
                raise TrackError(source, f"unknown style {procedural[0]!r}; styles are {', '.join(STYLE_NAMES)}")
        return sources

    def _pick_track(self) -> tuple[str, Track]:
        source = self._tracks[int(self.np_random.integers(len(self._tracks)))] if len(self._tracks) > 1 else self._tracks[0]
        if source == PROCEDURAL:
            seed = int(self.np_random.integers(2**31))
            return f"{PROCEDURAL}:{seed}", build_track(generate_track_spec(seed), f"{PROCEDURAL}:{seed}")
        procedural = parse_procedural(source)
        if procedural is not None:
            return source, procedural_track(procedural[1], procedural[0])
        return source, resolve_track(source)

    def _load_world(self, key: str, track: Track) -> None:
        if key == self._world_key and self._world is not None:
            return
        if self._client is None:
            self._client = direct_client()
        else:
            self._world.remove()
            self._client.resetSimulation()
        self._world = TrackWorld(track, self._client, self.config.world,
                                 visuals=self._uses_camera or self.render_mode is not None)
        self._world_key = key
        self.track = track
        self._sonar = Sonar(self._world, self.ray_angles_deg, self.config.max_range_m)
        self._locator = TrackLocator(track, self._world.drivable_left_m, self._world.drivable_right_m)
        self._camera = Camera(self._world, self.config.camera) if self._uses_camera else None
        self._renderer = None

    # --- gymnasium API --------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        options = dict(options or {})
        unknown = set(options) - {"start_s_m", "start_lateral_m", "start_yaw_offset_rad", "start_speed_mps"}
        if unknown:
            raise ValueError(f"reset options: unknown keys {sorted(unknown)}")
        key, track = self._pick_track()
        self._load_world(key, track)
        c = self.config
        rng = self.np_random
        braking_start = (c.start_anywhere and c.start_braking_share > 0.0 and "start_s_m" not in options
                         and rng.uniform() < c.start_braking_share and len(self._braking_zone(key, track)) > 0)
        if braking_start:
            zone = self._braking_zone(key, track)
            s0 = float(track.s_m[zone[rng.integers(len(zone))]])
        else:
            s0 = options.get("start_s_m",
                             float(rng.uniform(0.0, track.length_m if c.start_anywhere else c.start_jitter_s_m)))
        lateral = options.get("start_lateral_m", float(rng.uniform(-c.start_jitter_lateral_m, c.start_jitter_lateral_m)))
        yaw_offset = options.get("start_yaw_offset_rad",
                                 math.radians(float(rng.uniform(-c.start_jitter_yaw_deg, c.start_jitter_yaw_deg))))
        index = int(round((s0 % track.length_m) / track.length_m * track.n_points)) % track.n_points
        x, y = track.xy_m[index] + track.normal[index] * lateral
        tx, ty = track.tangent[index]
        if c.tyre_grip_floor_share < 1.0:
            grip = float(rng.uniform(c.tyre_grip_floor_share, 1.0)) * c.car.tyre_grip
            self.car = Car(replace(c.car, tyre_grip=grip), c.physics_hz)
        speed = options.get("start_speed_mps", self._draw_start_speed(track, index, rng, braking_start))
        self.car.reset(float(x), float(y), math.atan2(ty, tx) + yaw_offset, float(speed))
        self._pose = self._locator.reset(index, float(x), float(y), self.car.state.yaw)
        self._distance_m = 0.0
        self._last_action = np.zeros(self.action_space.shape)
        self._best_m = 0.0
        self._laps = 0
        self._time_s = 0.0
        self._checkpoint_m = 0.0
        self._checkpoint_time_s = 0.0
        obs, segmentation = self._observe()
        return obs, self._info(0.0, 0.0, None, None, segmentation)

    def _braking_zone(self, key: str, track: Track) -> np.ndarray:
        """Indices of the centre-line points within ``braking_zone_m`` before a tight turn."""
        if key not in self._braking_zones:
            c = self.config
            tight = np.abs(track.curvature) > 1.0 / c.tight_turn_radius_m
            spacing_m = track.length_m / track.n_points
            zone = np.zeros(track.n_points, dtype=bool)
            for k in range(1, int(c.braking_zone_m / spacing_m) + 1):
                zone |= np.roll(tight, -k)  # a tight point k steps ahead
            self._braking_zones[key] = np.flatnonzero(zone & ~tight)
        return self._braking_zones[key]

    def _draw_start_speed(self, track: Track, index: int, rng: np.random.Generator, braking_start: bool) -> float:
        c = self.config
        if c.start_speed_max_mps <= c.start_speed_mps:
            return c.start_speed_mps
        spacing_m = track.length_m / track.n_points
        grip_mps2 = c.start_speed_grip_share * self.car.params.tyre_grip * GRAVITY_MPS2
        lookahead_m = max(c.start_speed_lookahead_m, c.braking_zone_m) if braking_start else c.start_speed_lookahead_m
        steps = np.arange(int(lookahead_m / spacing_m) + 1)
        curvature = np.abs(track.curvature[(index + steps) % track.n_points])
        if braking_start:  # brake at the same share of grip from d metres out: v² = a (R + 2 d)
            radius_m = np.divide(1.0, curvature, out=np.full_like(curvature, np.inf), where=curvature > 0)
            limit = math.sqrt(grip_mps2 * float(np.min(radius_m + 2.0 * steps * spacing_m)))
            if c.braking_speed_floor_share > 0.0:
                top = max(min(limit, c.start_speed_max_mps), c.start_speed_mps)
                return float(rng.uniform(max(c.braking_speed_floor_share * top, c.start_speed_mps), top))
        else:
            peak = float(curvature.max())
            limit = math.sqrt(grip_mps2 / peak) if peak > 0 else math.inf
        return min(float(rng.uniform(c.start_speed_mps, c.start_speed_max_mps)), max(limit, c.start_speed_mps))

    def step(self, action):
        steer, throttle, brake = self._controls(action)
        c = self.config
        # simulate
        self.car.advance(steer, throttle, brake, self._substeps)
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
        smoothness = 0.0
        if c.action_change_penalty:
            smoothness = -c.action_change_penalty * float(np.sum((self._action - self._last_action) ** 2))
            self._last_action = self._action
        reward = pose.progress_m + penalty + smoothness
        info = self._info(pose.progress_m, penalty, termination, truncation, segmentation, smoothness)
        return obs, float(reward), termination is not None, truncation is not None, info

    def _controls(self, action) -> tuple[float, float, float]:
        a = np.asarray(action, dtype=np.float64).reshape(-1)
        if a.shape != self.action_space.shape:
            raise ValueError(f"action must have shape {self.action_space.shape}, got {a.shape}")
        if not np.all(np.isfinite(a)):
            raise ValueError(f"action has a NaN or infinite value: {a}")
        a = np.clip(a, -1.0, 1.0)
        self._action = a
        steer = float(a[0])
        full_steer_below = self.config.full_steer_below_mps
        if full_steer_below > 0.0:
            steer *= min(1.0, full_steer_below / max(self.car.speed, 1e-6))
        if self.config.action == "steer_accel":
            accel = float(a[1])
            return steer, max(accel, 0.0), max(-accel, 0.0)
        return steer, 0.5 * (float(a[1]) + 1.0), 0.5 * (float(a[2]) + 1.0)

    def _termination(self, pose) -> str | None:
        c = self.config
        ext = self._half_length * abs(math.sin(pose.angle_rad)) + self._half_width * abs(math.cos(pose.angle_rad))
        left_reach = pose.lateral_m + ext
        right_reach = pose.lateral_m - ext
        if left_reach > pose.left_edge_m or right_reach < -pose.right_edge_m:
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
        if self.observation_mode != "camera":
            rays = self._sonar.read(s.x, s.y, s.yaw)
            if self.config.sensor_noise_std > 0.0:
                rays = list(np.asarray(rays) + self.np_random.normal(0.0, self.config.sensor_noise_std, len(rays)))
            self._last_rays = rays
            scale = self.config.speed_scale_mps
            values = rays + [s.vx / scale, s.vy / scale]
            if self.config.include_pose:
                values += [self._pose.angle_rad / math.pi, self._pose.track_pos]
            sonar = np.clip(np.array(values, dtype=np.float32), self._sonar_low, self._sonar_high)
        if self._uses_camera:
            gray, segmentation = self._camera.capture(s.x, s.y, s.yaw)
            frame = gray[None]
            self._last_frame = gray
        if self.observation_mode == "sonar":
            return sonar, None
        if self.observation_mode == "camera":
            return frame, segmentation
        return {"sonar": sonar, "camera": frame}, segmentation

    def _info(self, progress: float, penalty: float, termination, truncation, segmentation,
              smoothness: float = 0.0) -> dict:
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
            "angle_rad": pose.angle_rad,
            "track_pos": pose.track_pos,
            "lateral_m": pose.lateral_m,
            "reward_progress": progress,
            "reward_penalty": penalty,
            "reward_smoothness": smoothness,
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
        return self._renderer.render(s.x, s.y, s.yaw, self._last_rays, self._last_frame)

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
