"""Reference laps: how fast this car can lap a track, from a quasi-steady-state speed profile.

Lap times alone do not say how good a driver is; against the fastest lap the car's own limits
allow, they do (``pace = reference / lap time``). The car of :mod:`racing.sim.car` is reduced
to a point mass on a line, with its static axle loads and a friction circle per axle:

- cornering takes the same share ``rho = v^2 |kappa| / (mu g)`` of each axle's grip (the axles
  share a steady turn's lateral force as they share the load);
- drive is the rear axle's ``min(max_drive_force_n, max_power_w / v)``, within what its circle
  leaves, ``mu Fz_rear sqrt(1 - rho^2)``;
- braking is each axle's share of ``max_brake_force_n``, within its own circle (the simulator
  clips each axle's braking at its grip too);
- drag and rolling resistance are the simulator's.

The cornering limit is the speed at which a steady turn fills the rear circle: the lateral share
plus the drive that holds the speed against drag and rolling resistance (a little below
``sqrt(mu g R)`` on a circle of radius ``R``: 0.2% at 15 m, 1.7% at 250 m), capped at the top
speed. A backward pass brakes into every limit, then a forward pass accelerates out of each,
every step within the circles at both of its ends; both start at the lap's slowest point, so
the profile is the periodic flying lap.
The standing lap starts at rest on the start line, as evaluation episodes do. Besides the centre
line, the profile runs on the minimum-curvature line (:func:`min_curvature_offsets`), a racing
line that uses the road's width, as a faster reference.

Left out, as the simulator's car has them: the tyres' lateral reserve beyond the circle (ABS-like),
slip angles and yaw transients. A driver that keeps to the centre line scores a pace below 1; one
that uses the road's width can beat the centre-line reference, not the racing line's.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from scipy import sparse
from scipy.sparse.linalg import spsolve

from racing.sim.car import GRAVITY_MPS2, CarParams
from racing.tracks.geometry import Track

LINES = ("centre", "min-curvature")


class _Forces:
    """The car's longitudinal limits at a speed and curvature, in m/s^2."""

    def __init__(self, car: CarParams) -> None:
        weight = car.mass_kg * GRAVITY_MPS2
        self.mass = car.mass_kg
        self.mu_g = car.tyre_grip * GRAVITY_MPS2
        self.grip_front = car.tyre_grip * weight * car.rear_axle_m / car.wheelbase_m
        self.grip_rear = car.tyre_grip * weight * car.front_axle_m / car.wheelbase_m
        self.drag = 0.5 * car.air_density_kgpm3 * car.drag_area_m2
        self.rolling = car.rolling_coefficient * weight
        self.drive = car.max_drive_force_n
        self.power = car.max_power_w
        self.brake_front = car.max_brake_force_n * car.brake_front_share
        self.brake_rear = car.max_brake_force_n - self.brake_front

    def _circle_left(self, v: float, curvature: float) -> float:
        """The share of each axle's grip the turn leaves for longitudinal force."""
        rho = v * v * abs(curvature) / self.mu_g
        return math.sqrt(1.0 - rho * rho) if rho < 1.0 else 0.0

    def accel(self, v: float, curvature: float) -> float:
        force = min(self.drive, self.power / max(v, 1.0), self.grip_rear * self._circle_left(v, curvature))
        return (force - self.drag * v * v - self.rolling) / self.mass

    def decel(self, v: float, curvature: float) -> float:
        left = self._circle_left(v, curvature)
        force = min(self.brake_front, self.grip_front * left) + min(self.brake_rear, self.grip_rear * left)
        return (force + self.drag * v * v + self.rolling) / self.mass


def top_speed_mps(car: CarParams) -> float:
    """Where the drive (power-limited at speed) just balances drag and rolling resistance."""
    f = _Forces(car)
    if min(f.drive, f.power) <= f.rolling:
        raise ValueError("the car's drive cannot overcome its rolling resistance")
    lo, hi = 0.0, 1.0
    while f.accel(hi, 0.0) > 0.0:
        lo, hi = hi, 2.0 * hi
    for _ in range(100):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if f.accel(mid, 0.0) > 0.0 else (lo, mid)
    return lo


def cornering_limit_mps(car: CarParams, curvature: np.ndarray) -> np.ndarray:
    """The steady-turn speed at each curvature, capped at the top speed.

    With ``u = v^2``: ``(u |kappa| / (mu g))^2 + ((drag u + rolling) / grip_rear)^2 = 1``, a quadratic."""
    f = _Forces(car)
    k = np.abs(np.asarray(curvature, dtype=np.float64))
    a = (k / f.mu_g) ** 2 + (f.drag / f.grip_rear) ** 2
    b = 2.0 * f.drag * f.rolling / f.grip_rear**2
    c = (f.rolling / f.grip_rear) ** 2 - 1.0
    u = (-b + np.sqrt(b * b - 4.0 * a * c)) / (2.0 * a)
    return np.minimum(np.sqrt(u), top_speed_mps(car))


def _backward(v: list[float], curvature: list[float], ds: list[float], f: _Forces, order: list[int]) -> None:
    """Lower ``v`` to what braking at the limit brings down to every later point, along ``order``
    (indices in driving direction, walked backwards from the last). Each step brakes at the
    lesser of the limits at its two ends, the far end's guessed no faster than ``v`` allows
    there: past the cornering limit the grip left for braking collapses, so a guess beyond it
    would stall the pass."""
    for j in range(len(order) - 1, 0, -1):
        i, nxt = order[j - 1], order[j]
        u_next = v[nxt] * v[nxt]
        d_end = f.decel(v[nxt], curvature[nxt])
        d_start = f.decel(min(math.sqrt(u_next + 2.0 * ds[i] * d_end), v[i]), curvature[i])
        v[i] = min(v[i], math.sqrt(u_next + 2.0 * ds[i] * min(d_end, d_start)))


def _forward(v: list[float], curvature: list[float], ds: list[float], f: _Forces, order: list[int]) -> None:
    """Lower ``v`` to what accelerating at the limit reaches from every earlier point, along
    ``order``, each step at the lesser of the limits at its two ends (as :func:`_backward`)."""
    for j in range(len(order) - 1):
        i, nxt = order[j], order[j + 1]
        u = v[i] * v[i]
        a_start = f.accel(v[i], curvature[i])
        a_end = f.accel(min(math.sqrt(max(u + 2.0 * ds[i] * a_start, 0.0)), v[nxt]), curvature[nxt])
        v[nxt] = min(v[nxt], math.sqrt(max(u + 2.0 * ds[i] * min(a_start, a_end), 0.0)))


def speed_profile(car: CarParams, curvature: np.ndarray, ds_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The flying lap's and the standing lap's speed at each point of a closed line.

    ``curvature[i]`` is the line's curvature at point ``i`` and ``ds_m[i]`` the length from point
    ``i`` to the next (the last closes the loop). The standing lap's array has one more entry:
    the speed back at the start line."""
    f = _Forces(car)
    limit = cornering_limit_mps(car, curvature)
    n = len(limit)
    k = [float(x) for x in curvature]
    ds = [float(x) for x in ds_m]
    slowest = int(np.argmin(limit))
    order = [(slowest + j) % n for j in range(n + 1)]  # once around, back to the slowest point
    v = [float(x) for x in limit]
    _backward(v, k, ds, f, order)
    _forward(v, k, ds, f, order)
    standing = v + [v[0]]
    standing[0] = 0.0
    k_standing = k + [k[0]]
    ds_standing = ds + [0.0]
    _forward(standing, k_standing, ds_standing, f, list(range(n + 1)))
    return np.array(v), np.array(standing)


def lap_time_s(speed_mps: np.ndarray, ds_m: np.ndarray) -> float:
    """Time along a profile, at constant acceleration on each segment (``v^2`` linear in ``s``)."""
    v = np.asarray(speed_mps, dtype=np.float64)
    ends = v[1:] if len(v) == len(ds_m) + 1 else np.roll(v, -1)
    return float(np.sum(2.0 * np.asarray(ds_m) / (v[: len(ds_m)] + ends)))


def _box_qp(h: sparse.csr_matrix, g: np.ndarray, lower: np.ndarray, upper: np.ndarray,
            start: np.ndarray, tol_m: float = 1e-6) -> np.ndarray:
    """``argmin 0.5 x'Hx + g'x`` within ``lower <= x <= upper``, by Bertsekas's (1982) projected
    Newton method: a Newton step on the variables off their bounds, a gradient step on those the
    gradient holds on a bound, projected onto the box, with an Armijo line search."""
    x = np.clip(start, lower, upper)
    diag = h.diagonal()

    def objective(z: np.ndarray) -> float:
        return float(0.5 * z @ (h @ z) + g @ z)

    value = objective(x)
    for _ in range(500):
        grad = h @ x + g
        gap = float(np.abs(np.clip(x - grad / diag, lower, upper) - x).max())
        if gap < tol_m:
            return x
        near = min(gap, 1e-3)
        held = ((x <= lower + near) & (grad > 0)) | ((x >= upper - near) & (grad < 0))
        free = ~held
        direction = -grad / diag
        direction[free] = spsolve(h[free][:, free].tocsc(), -grad[free])
        alpha = 1.0
        while alpha > 1e-12:
            trial = np.clip(x + alpha * direction, lower, upper)
            trial_value = objective(trial)
            if value - trial_value >= 1e-4 * float(grad @ (x - trial)):
                break
            alpha *= 0.5
        x, value = trial, trial_value
    raise RuntimeError("the minimum-curvature line did not converge in 500 projected Newton steps")


def min_curvature_offsets(track: Track, margin_m: float) -> np.ndarray:
    """Lateral offsets (m, left positive) of the line that bends least within the road.

    The line ``xy + offset * normal`` of a small offset ``e`` from a centre line of curvature
    ``kappa`` bends by ``kappa + kappa^2 e + e''`` (linearised): a move to the inside of a turn
    tightens it, a move to the outside widens it. The sum of its squares over the stations is a
    quadratic in the offsets, minimised within ``-width_right + margin <= e <= width_left - margin``;
    the speed profile then uses the resulting line's exact curvature."""
    n = track.n_points
    idx = np.arange(n)
    spacing = float(track.length_m / n)
    kappa = track.curvature
    a = sparse.csr_matrix((np.concatenate([np.full(n, 1.0), kappa**2 * spacing**2 - 2.0, np.full(n, 1.0)]),
                           (np.tile(idx, 3), np.concatenate([(idx - 1) % n, idx, (idx + 1) % n]))), shape=(n, n))
    b = kappa * spacing**2
    h = (a.T @ a).tocsr()
    h = h + sparse.identity(n, format="csr") * (1e-9 * float(h.diagonal().mean()))  # a straight's shift is free
    upper = np.maximum(track.width_left_m - margin_m, 0.0)
    lower = np.minimum(margin_m - track.width_right_m, 0.0)
    return _box_qp(h, a.T @ b, lower, upper, np.zeros(n))


def _line_geometry(xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Segment lengths and signed curvature (Menger: the circle through each point and its neighbours)."""
    before = xy - np.roll(xy, 1, axis=0)
    after = np.roll(xy, -1, axis=0) - xy
    ds = np.linalg.norm(after, axis=1)
    chord = np.linalg.norm(before + after, axis=1)
    cross = before[:, 0] * after[:, 1] - before[:, 1] * after[:, 0]
    curvature = 2.0 * cross / (np.linalg.norm(before, axis=1) * ds * chord)
    return ds, curvature


@dataclass(frozen=True, eq=False)
class ReferenceLap:
    """The reference on one line of one track, point by point at the track's stations."""

    track: str
    line: str  # "centre" or "min-curvature"
    xy_m: np.ndarray  # (n, 2) the line driven
    centre_s_m: np.ndarray  # (n,) the centre-line station of each point (what evaluation measures along)
    ds_m: np.ndarray  # (n,) from each point to the next along the line
    curvature: np.ndarray  # (n,) of the line, 1/m
    limit_mps: np.ndarray  # (n,) the cornering limit
    speed_mps: np.ndarray  # (n,) the flying lap
    standing_speed_mps: np.ndarray  # (n + 1,) the lap from rest, back to the start line
    lap_s: float  # the flying lap
    standing_lap_s: float  # the lap from rest at the start line
    top_speed_mps: float

    @property
    def length_m(self) -> float:
        return float(self.ds_m.sum())

    @property
    def mean_speed_mps(self) -> float:
        return self.length_m / self.lap_s


@lru_cache(maxsize=64)
def reference_lap(track: Track, car: CarParams = CarParams(), line: str = "centre") -> ReferenceLap:
    """The reference lap of ``car`` on ``track``'s centre line or its minimum-curvature line (the
    car's centre kept half its width inside the road, kerbs left out)."""
    if line == "centre":
        xy = track.xy_m
        ds = np.diff(np.append(track.s_m, track.length_m))
        curvature = track.curvature
    elif line == "min-curvature":
        xy = track.xy_m + track.normal * min_curvature_offsets(track, 0.5 * car.width_m)[:, None]
        ds, curvature = _line_geometry(xy)
    else:
        raise ValueError(f"line must be one of {', '.join(LINES)}, not {line!r}")
    flying, standing = speed_profile(car, curvature, ds)
    return ReferenceLap(track=track.name, line=line, xy_m=xy, centre_s_m=track.s_m, ds_m=ds, curvature=curvature,
                        limit_mps=cornering_limit_mps(car, curvature), speed_mps=flying,
                        standing_speed_mps=standing, lap_s=lap_time_s(flying, ds),
                        standing_lap_s=lap_time_s(standing, ds), top_speed_mps=top_speed_mps(car))


@dataclass(frozen=True, eq=False)
class DrivenLap:
    """One lap of a driver's trace against the reference: its speed along the lap, and its pace."""

    label: str  # "agent lap 2, 61.3 s (pace 0.93)", or why it was not completed
    along_m: np.ndarray  # centre-line metres into the lap at each step
    speed_mps: np.ndarray
    pace: float | None  # reference / lap time; None for the lap the episode ended in


def driven_laps(reference: ReferenceLap, track_length_m: float, distance_m: np.ndarray, speed_mps: np.ndarray,
                lap_times_s: tuple[float, ...], end: str, who: str = "agent") -> list[DrivenLap]:
    """A trace (net distance and speed each step) split into its laps, each completed one timed
    against the reference (the first from rest, the rest flying), and the lap it ended in, if the
    episode ended before its lap cap."""
    lap_index = np.floor(distance_m / track_length_m).astype(int)
    driven = len(lap_times_s) + (end != "lap_limit")
    laps = []
    for k in range(driven):
        here = lap_index == k
        pace = None
        if k < len(lap_times_s):
            pace = (reference.standing_lap_s if k == 0 else reference.lap_s) / lap_times_s[k]
            label = f"{who} lap {k + 1}, {lap_times_s[k]:.1f} s (pace {pace:.2f})"
        else:
            label = f"{who} lap {k + 1}, not completed ({end})"
        laps.append(DrivenLap(label, distance_m[here] - k * track_length_m, speed_mps[here], pace))
    return laps
