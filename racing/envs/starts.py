"""Where and how fast an episode starts: the start line for evaluation, anywhere for training.

Training variety comes from here: starts anywhere on the lap (every corner gets met, not only
those near the start line), at a drawn speed capped by the grip of the turn ahead (a car that
arrives fast), and in the braking zone of a tight turn (the long straights into hairpins that a
uniform start rarely meets at speed). Evaluation uses the defaults: at rest near the start line.
"""

from __future__ import annotations

import math
from collections import OrderedDict
from dataclasses import dataclass
from typing import Any

import numpy as np

from racing.configuration import ConfigError, check_fields, non_negative, positive, require, share
from racing.sim.car import GRAVITY_MPS2
from racing.tracks.geometry import Track

OPTIONS = ("start_s_m", "start_lateral_m", "start_yaw_offset_rad", "start_speed_mps")
"""The ``reset(options=...)`` keys that set a start directly."""


@dataclass(frozen=True)
class StartConfig:
    """The start pose and speed drawn at each reset; every field but the jitters is training-only.

    With ``speed_max_mps`` above ``speed_mps`` the speed is drawn uniformly between them, capped
    at ``sqrt(speed_grip_share * mu * g * R)`` for the tightest centre-line radius ``R`` within
    ``speed_lookahead_m``: the car is never placed in a turn it cannot hold. With
    ``braking_share``, that share of ``anywhere`` starts lies in the ``braking_zone_m`` before a
    turn tighter than ``tight_turn_radius_m``, with the speed also capped at what braking at the
    same share of grip brings down to each turn ahead, ``sqrt(share * mu * g * (R + 2 d))`` for
    a turn of radius ``R`` at ``d`` metres, so every such start can be saved by braking hard.
    ``braking_speed_floor_share`` draws those speeds from [that share of the cap, the cap]: the
    car arrives near the fastest speed it can still save, where the braking point decides the turn.
    """

    jitter_s_m: float = 10.0  # start up to this far past the start line
    jitter_lateral_m: float = 1.0
    jitter_yaw_deg: float = 3.0
    anywhere: bool = False  # start at a uniformly drawn point of the lap instead
    speed_mps: float = 0.0
    speed_max_mps: float = 0.0  # above speed_mps: the start speed is drawn up to this
    speed_grip_share: float = 0.8  # a drawn speed is capped at this share of the grip of the turn ahead
    speed_lookahead_m: float = 30.0  # how far ahead of the start that turn is looked for
    braking_share: float = 0.0  # with anywhere: this share of starts is in the braking zone of a tight turn
    braking_zone_m: float = 250.0  # the stretch before a tight turn such starts are drawn from
    braking_speed_floor_share: float = 0.0  # such starts' speed is drawn from [this share, 1] of their cap
    tight_turn_radius_m: float = 25.0  # a centre-line radius below this makes a turn tight

    def __post_init__(self) -> None:
        check_fields(self)
        non_negative(self, "jitter_s_m", "jitter_lateral_m", "jitter_yaw_deg", "speed_mps", "speed_max_mps",
                     "speed_lookahead_m")
        positive(self, "braking_zone_m", "tight_turn_radius_m")
        share(self, "braking_share", "braking_speed_floor_share")
        require(0.0 < self.speed_grip_share <= 1.0, "speed_grip_share",
                f"must be in (0, 1], not {self.speed_grip_share}")


@dataclass(frozen=True)
class Start:
    index: int  # the centre-line point nearest the start
    x_m: float
    y_m: float
    yaw_rad: float
    speed_mps: float


class StartSampler:
    """Draws starts per :class:`StartConfig` from the env's random generator; caches the braking
    zones of the ``kept_tracks`` most recently started tracks by their source key."""

    def __init__(self, config: StartConfig, tyre_grip: float, kept_tracks: int) -> None:
        self.config = config
        self.tyre_grip = tyre_grip
        self.kept_tracks = kept_tracks
        self._braking_zones: OrderedDict[str, np.ndarray] = OrderedDict()

    def sample(self, key: str, track: Track, rng: np.random.Generator, options: dict[str, Any]) -> Start:
        unknown = set(options) - set(OPTIONS)
        if unknown:
            raise ConfigError("reset options", f"unknown keys {sorted(unknown)}; known keys are {', '.join(OPTIONS)}")
        c = self.config
        braking_start = (c.anywhere and c.braking_share > 0.0 and "start_s_m" not in options
                         and rng.uniform() < c.braking_share and len(self.braking_zone(key, track)) > 0)
        # every draw is made even when an option overrides it: an option changes one value, not the others
        if braking_start:
            zone = self.braking_zone(key, track)
            s0 = float(track.s_m[zone[rng.integers(len(zone))]])
        else:
            s0 = options.get("start_s_m", float(rng.uniform(0.0, track.length_m if c.anywhere else c.jitter_s_m)))
        lateral = options.get("start_lateral_m", float(rng.uniform(-c.jitter_lateral_m, c.jitter_lateral_m)))
        yaw_offset = options.get("start_yaw_offset_rad",
                                 math.radians(float(rng.uniform(-c.jitter_yaw_deg, c.jitter_yaw_deg))))
        index = int(round((s0 % track.length_m) / track.length_m * track.n_points)) % track.n_points
        x, y = track.xy_m[index] + track.normal[index] * lateral
        tx, ty = track.tangent[index]
        speed = options.get("start_speed_mps", self._draw_speed(track, index, rng, braking_start))
        return Start(index, float(x), float(y), math.atan2(ty, tx) + yaw_offset, float(speed))

    def braking_zone(self, key: str, track: Track) -> np.ndarray:
        """Indices of the centre-line points within ``braking_zone_m`` before a tight turn."""
        if key in self._braking_zones:
            self._braking_zones.move_to_end(key)
        else:
            c = self.config
            tight = np.abs(track.curvature) > 1.0 / c.tight_turn_radius_m
            spacing_m = track.length_m / track.n_points
            zone = np.zeros(track.n_points, dtype=bool)
            for k in range(1, int(c.braking_zone_m / spacing_m) + 1):
                zone |= np.roll(tight, -k)  # a tight point k steps ahead
            self._braking_zones[key] = np.flatnonzero(zone & ~tight)
            if len(self._braking_zones) > self.kept_tracks:
                self._braking_zones.popitem(last=False)
        return self._braking_zones[key]

    def _draw_speed(self, track: Track, index: int, rng: np.random.Generator, braking_start: bool) -> float:
        c = self.config
        if c.speed_max_mps <= c.speed_mps:
            return c.speed_mps
        spacing_m = track.length_m / track.n_points
        grip_mps2 = c.speed_grip_share * self.tyre_grip * GRAVITY_MPS2
        lookahead_m = max(c.speed_lookahead_m, c.braking_zone_m) if braking_start else c.speed_lookahead_m
        steps = np.arange(int(lookahead_m / spacing_m) + 1)
        curvature = np.abs(track.curvature[(index + steps) % track.n_points])
        if braking_start:  # brake at the same share of grip from d metres out: v² = a (R + 2 d)
            radius_m = np.divide(1.0, curvature, out=np.full_like(curvature, np.inf), where=curvature > 0)
            limit = math.sqrt(grip_mps2 * float(np.min(radius_m + 2.0 * steps * spacing_m)))
            if c.braking_speed_floor_share > 0.0:
                top = max(min(limit, c.speed_max_mps), c.speed_mps)
                return float(rng.uniform(max(c.braking_speed_floor_share * top, c.speed_mps), top))
        else:
            peak = float(curvature.max())
            limit = math.sqrt(grip_mps2 / peak) if peak > 0 else math.inf
        return min(float(rng.uniform(c.speed_mps, c.speed_max_mps)), max(limit, c.speed_mps))
