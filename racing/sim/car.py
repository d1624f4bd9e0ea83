"""The car: a dynamic bicycle model with saturating tyres, integrated in plain Python floats.

Model (SI units throughout). State in the world frame: position ``x, y`` (m) and heading ``yaw``
(rad); in the body frame: longitudinal speed ``vx`` and lateral speed ``vy`` (m/s, left positive)
and yaw rate ``r`` (rad/s, anticlockwise positive).

- Steering: the front wheel angle is ``steer * max_steer_rad``, ``steer`` in [-1, 1], left positive.
- Drive (rear axle): ``throttle * min(max_drive_force_n, max_power_w / vx)``.
- Brakes: ``brake * max_brake_force_n``, split ``brake_front_share`` to the front axle.
- Resistance: aerodynamic drag ``0.5 * air_density * drag_area_m2 * v * vx`` and rolling
  resistance ``rolling_coefficient * m * g``.
- Tyres: each axle's lateral force is ``-D * tanh(C * alpha / D)``, with ``C`` the cornering
  stiffness (N/rad), ``alpha`` the slip angle and ``D`` the grip left after the axle's
  longitudinal force on the friction circle, ``D = sqrt((mu * Fz)^2 - Fx^2)``, but never below
  ``lateral_reserve * mu * Fz`` (as ABS and traction control keep some steering). The force
  saturates at the grip limit, so a corner taken too fast makes the car slide wide.
- Below ``kinematic_below_mps`` the slip angles are ill-conditioned, so the lateral state blends
  into the kinematic bicycle model (no slip) until ``dynamic_above_mps``.

- On a road with heights, gravity's component along the road's plane pulls the car: ``-g *
  sin(theta)`` along the steepest descent, split into the body's longitudinal (the grade) and
  lateral (the banking) axes. The tyres' loads stay those of level ground (at 25% grade and 30°
  banking the load is 3-13% less; the model ignores it).

There is no reverse gear: braking stops the car and holds it. Integration is semi-implicit
Euler at ``physics_hz``; the env calls :meth:`Car.advance` once per control step.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

from racing.configuration import check_fields, positive, require, share

GRAVITY_MPS2 = 9.81


@dataclass(frozen=True)
class CarParams:
    length_m: float = 4.5
    width_m: float = 1.9
    mass_kg: float = 1200.0
    yaw_inertia_kgm2: float = 2000.0
    front_axle_m: float = 1.25  # centre of mass to front axle
    rear_axle_m: float = 1.45  # centre of mass to rear axle
    max_steer_rad: float = 0.35
    max_drive_force_n: float = 5500.0
    max_power_w: float = 150_000.0
    max_brake_force_n: float = 16_000.0
    brake_front_share: float = 0.6
    drag_area_m2: float = 0.9  # drag coefficient times frontal area
    air_density_kgpm3: float = 1.2
    rolling_coefficient: float = 0.015
    tyre_grip: float = 1.4  # friction coefficient mu
    cornering_stiffness_npr: float = 80_000.0  # per axle
    lateral_reserve: float = 0.3  # share of an axle's grip kept for cornering at full drive or brake (ABS-like)
    kinematic_below_mps: float = 3.0
    dynamic_above_mps: float = 6.0

    def __post_init__(self) -> None:
        check_fields(self)
        positive(self, *(f.name for f in dataclasses.fields(self) if f.name not in ("brake_front_share",
                                                                                   "lateral_reserve")))
        share(self, "brake_front_share", "lateral_reserve")
        require(self.kinematic_below_mps < self.dynamic_above_mps, "dynamic_above_mps",
                f"must be above kinematic_below_mps ({self.kinematic_below_mps}), not {self.dynamic_above_mps}")

    @property
    def wheelbase_m(self) -> float:
        return self.front_axle_m + self.rear_axle_m


@dataclass
class CarState:
    x: float = 0.0
    y: float = 0.0
    yaw: float = 0.0
    vx: float = 0.0
    vy: float = 0.0
    r: float = 0.0


class Car:
    """Integrates :class:`CarParams` dynamics; holds the :class:`CarState`."""

    def __init__(self, params: CarParams, physics_hz: float) -> None:
        self.params = params
        self.dt = 1.0 / physics_hz
        self.state = CarState()
        p = params
        wheelbase = p.wheelbase_m
        self._fz_front = p.mass_kg * GRAVITY_MPS2 * p.rear_axle_m / wheelbase
        self._fz_rear = p.mass_kg * GRAVITY_MPS2 * p.front_axle_m / wheelbase
        self._grip_front = p.tyre_grip * self._fz_front
        self._grip_rear = p.tyre_grip * self._fz_rear
        self._reserve_front = (p.lateral_reserve * self._grip_front) ** 2
        self._reserve_rear = (p.lateral_reserve * self._grip_rear) ** 2
        self._drag = 0.5 * p.air_density_kgpm3 * p.drag_area_m2
        self._rolling = p.rolling_coefficient * p.mass_kg * GRAVITY_MPS2

    def reset(self, x: float, y: float, yaw: float, speed: float = 0.0) -> None:
        self.state = CarState(x=x, y=y, yaw=yaw, vx=speed)

    @property
    def speed(self) -> float:
        return math.hypot(self.state.vx, self.state.vy)

    def advance(self, steer: float, throttle: float, brake: float, substeps: int,
                gradient: tuple[float, float] | None = None) -> None:
        """Integrate ``substeps`` physics steps with the controls held (each in its range).

        ``gradient`` is the road plane's slope (dz/dx, dz/dy, world frame) under the car, held
        over the steps; None on level ground, where the steps are exactly those of a flat world."""
        p = self.params
        dt = self.dt
        m = p.mass_kg
        iz = p.yaw_inertia_kgm2
        lf = p.front_axle_m
        lr = p.rear_axle_m
        wheelbase = lf + lr
        stiffness = p.cornering_stiffness_npr
        delta = steer * p.max_steer_rad
        cos_d = math.cos(delta)
        sin_d = math.sin(delta)
        tan_d = math.tan(delta)
        brake_force = brake * p.max_brake_force_n
        blend_lo = p.kinematic_below_mps
        blend_span = p.dynamic_above_mps - blend_lo
        s = self.state
        x, y, yaw, vx, vy, r = s.x, s.y, s.yaw, s.vx, s.vy, s.r
        if gradient is not None:  # gravity along the plane: -g sin(theta) down the steepest descent
            pull = -GRAVITY_MPS2 / math.sqrt(1.0 + gradient[0] ** 2 + gradient[1] ** 2)
            pull_x, pull_y = pull * gradient[0], pull * gradient[1]
        for _ in range(substeps):
            drive = throttle * min(p.max_drive_force_n, p.max_power_w / max(vx, 1.0))
            moving = 1.0 if vx > 0.05 else vx / 0.05
            fx_front = -brake_force * p.brake_front_share * moving
            fx_rear = drive - brake_force * (1.0 - p.brake_front_share) * moving
            fx_rear = max(-self._grip_rear, min(self._grip_rear, fx_rear))
            fx_front = max(-self._grip_front, min(self._grip_front, fx_front))
            speed = math.hypot(vx, vy)
            resist = self._drag * speed * vx + self._rolling * moving
            vx_eff = max(vx, 1.0)
            alpha_front = math.atan2(vy + lf * r, vx_eff) - delta
            alpha_rear = math.atan2(vy - lr * r, vx_eff)
            grip_front = math.sqrt(max(self._grip_front**2 - fx_front**2, self._reserve_front))
            grip_rear = math.sqrt(max(self._grip_rear**2 - fx_rear**2, self._reserve_rear))
            fy_front = -grip_front * math.tanh(stiffness * alpha_front / grip_front)
            fy_rear = -grip_rear * math.tanh(stiffness * alpha_rear / grip_rear)
            ax = (fx_rear + fx_front * cos_d - fy_front * sin_d - resist) / m + vy * r
            ay = (fy_front * cos_d + fx_front * sin_d + fy_rear) / m - vx * r
            if gradient is not None:
                cos_y = math.cos(yaw)
                sin_y = math.sin(yaw)
                ax += pull_x * cos_y + pull_y * sin_y
                ay += pull_y * cos_y - pull_x * sin_y
            r_dot = (lf * (fy_front * cos_d + fx_front * sin_d) - lr * fy_rear) / iz
            vx_new = vx + ax * dt
            if vx_new < 0.0 and vx >= 0.0:
                vx_new = 0.0
            vy += ay * dt
            r += r_dot * dt
            vx = vx_new
            if vx < blend_lo + blend_span:
                w = max(0.0, min(1.0, (vx - blend_lo) / blend_span))
                vy = w * vy + (1.0 - w) * vx * tan_d * lr / wheelbase
                r = w * r + (1.0 - w) * vx * tan_d / wheelbase
            cos_y = math.cos(yaw)
            sin_y = math.sin(yaw)
            x += (vx * cos_y - vy * sin_y) * dt
            y += (vx * sin_y + vy * cos_y) * dt
            yaw += r * dt
        s.x, s.y, s.yaw, s.vx, s.vy, s.r = x, y, yaw, vx, vy, r
