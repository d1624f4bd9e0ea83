import math
from dataclasses import replace

import numpy as np
import pytest

from racing.evaluation.reference import (cornering_limit_mps, lap_time_s, min_curvature_offsets, reference_lap,
                                         speed_profile, top_speed_mps)
from racing.sim.car import GRAVITY_MPS2, Car, CarParams
from racing.tracks.catalog import resolve_track
from racing.tracks.io import load_track
from tests.conftest import circle_track_dict

CAR = CarParams()
WEIGHT = CAR.mass_kg * GRAVITY_MPS2
GRIP_REAR = CAR.tyre_grip * WEIGHT * CAR.front_axle_m / CAR.wheelbase_m
DRAG = 0.5 * CAR.air_density_kgpm3 * CAR.drag_area_m2
ROLLING = CAR.rolling_coefficient * WEIGHT


def resistance(v):
    return DRAG * v * v + ROLLING


def stadium(straight_m: float, radius_m: float, ds: float = 2.0):
    """Curvature and spacing of a straight from the start line into a semicircle, twice."""
    straight = np.zeros(int(straight_m / ds))
    arc = np.full(int(round(math.pi * radius_m / ds)), 1.0 / radius_m)
    curvature = np.concatenate([straight, arc, straight, arc])
    return curvature, np.full(len(curvature), ds)


@pytest.mark.parametrize("radius_m", [15.0, 60.0, 250.0])
def test_circle_holds_the_grip_limit(radius_m):
    n = int(2 * math.pi * radius_m / 2.0)
    frictionless = replace(CAR, drag_area_m2=1e-12, rolling_coefficient=1e-12)
    flying, _ = speed_profile(frictionless, np.full(n, 1.0 / radius_m), np.full(n, 2.0))
    assert flying == pytest.approx(math.sqrt(CAR.tyre_grip * GRAVITY_MPS2 * radius_m), rel=1e-9)
    # with drag and rolling resistance the rear axle also drives to hold the speed: a little slower
    flying, _ = speed_profile(CAR, np.full(n, 1.0 / radius_m), np.full(n, 2.0))
    v = flying[0]
    assert np.ptp(flying) < 1e-9
    assert (v * v / radius_m / (CAR.tyre_grip * GRAVITY_MPS2)) ** 2 + (resistance(v) / GRIP_REAR) ** 2 == \
        pytest.approx(1.0, abs=1e-9)
    assert v < math.sqrt(CAR.tyre_grip * GRAVITY_MPS2 * radius_m)


def test_wide_circle_and_straight_are_capped_at_the_power_limited_top_speed():
    v_top = top_speed_mps(CAR)
    assert CAR.max_power_w / v_top < CAR.max_drive_force_n  # power-limited, not drive-force limited
    assert CAR.max_power_w / v_top == pytest.approx(resistance(v_top), rel=1e-9)
    assert cornering_limit_mps(CAR, np.array([1.0 / 5000.0, 0.0])) == pytest.approx([v_top, v_top], rel=1e-12)
    curvature, ds = stadium(6000.0, 20.0)
    flying, standing = speed_profile(CAR, curvature, ds)
    assert flying.max() == pytest.approx(v_top, rel=2e-3)
    assert standing[:3000].max() == pytest.approx(v_top, rel=2e-3)
    assert flying.max() <= v_top


def test_standing_start_and_braking_match_the_simulated_car():
    """The simulator's own car, at full throttle and then full brake on a straight, 1 kHz."""
    curvature, ds = stadium(3000.0, 15.0)
    flying, standing = speed_profile(CAR, curvature, ds)
    car = Car(CAR, physics_hz=1000.0)
    car.reset(0.0, 0.0, 0.0)
    xs, vs = [0.0], [0.0]
    while car.state.x < 1400.0:
        car.advance(0.0, 1.0, 0.0, 1)
        xs.append(car.state.x)
        vs.append(car.state.vx)
    s = np.arange(1, 700) * 2.0
    assert standing[1:700] == pytest.approx(np.interp(s, xs, vs), rel=0.01)
    # braking from the top of the straight to the last point before the semicircle (point 1500)
    braking = flying[1300:1500]
    start = int(np.argmax(np.diff(braking) < 0)) + 1  # the first segment is where speeding up meets braking
    car.reset(0.0, 0.0, 0.0, speed=float(braking[start]))
    xs, vs = [0.0], [car.state.vx]
    while car.state.vx > braking[-1] - 1.0:
        car.advance(0.0, 0.0, 1.0, 1)
        xs.append(car.state.x)
        vs.append(car.state.vx)
    s = (np.arange(start, len(braking)) - start) * 2.0
    assert len(s) > 40 and s[-1] < xs[-1]
    assert braking[start:] == pytest.approx(np.interp(s, xs, vs), rel=0.01)


def required_forces(speed, curvature, ds):
    """Longitudinal tyre force and lateral share at both ends of each segment, to follow ``speed``."""
    v0, v1 = speed[:-1], speed[1:]
    accel = (v1**2 - v0**2) / (2.0 * ds[: len(v0)])
    out = []
    for v, k in ((v0, curvature[: len(v0)]), (v1, np.roll(curvature, -1)[: len(v0)])):
        out.append((CAR.mass_kg * accel + resistance(v), v * v * np.abs(k) / (CAR.tyre_grip * GRAVITY_MPS2)))
    return out


@pytest.mark.slow
@pytest.mark.parametrize("track, line", [("monza", "centre"), ("norisring", "centre"), ("norisring", "min-curvature")])
def test_profiles_stay_within_the_friction_circles(track, line):
    ref = reference_lap(resolve_track(track), CAR, line)
    for speed in (np.append(ref.speed_mps, ref.speed_mps[0]), ref.standing_speed_mps):
        for fx, share in required_forces(speed, ref.curvature, ref.ds_m):
            assert share.max() <= 1.0 + 1e-9
            # the whole car's circle, and the rear axle's for the drive it alone gives
            assert np.all((fx / (CAR.tyre_grip * WEIGHT)) ** 2 + share**2 <= 1.0 + 1e-6)
            drive = np.maximum(fx, 0.0) / GRIP_REAR
            assert np.all(drive**2 + share**2 <= 1.0 + 1e-6)
            assert np.all(fx <= CAR.max_drive_force_n + 1e-6)


def fine_lap_time(curvature: np.ndarray, ds_m: np.ndarray, step_m: float) -> float:
    """An independent fine-step integration of the same model: explicit Euler in ``v^2`` every
    ``step_m`` metres on linearly interpolated curvature, whole-car braking by axle, the cornering
    limit found by bisection."""
    s_points = np.concatenate([[0.0], np.cumsum(ds_m)])
    length = s_points[-1]
    s = np.arange(0.0, length, step_m)
    k = np.abs(np.interp(s, s_points, np.append(curvature, curvature[0])))
    mu_g = CAR.tyre_grip * GRAVITY_MPS2
    grip_front = CAR.tyre_grip * WEIGHT * CAR.rear_axle_m / CAR.wheelbase_m
    lo, hi = np.zeros_like(k), np.full_like(k, 200.0)
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        left = 1.0 - (mid * mid * k / mu_g) ** 2
        fits = (left > 0) & (np.sqrt(np.maximum(left, 0.0)) * GRIP_REAR >= resistance(mid)) & (
            np.minimum(CAR.max_drive_force_n, CAR.max_power_w / np.maximum(mid, 1.0)) >= resistance(mid))
        lo, hi = np.where(fits, mid, lo), np.where(fits, hi, mid)
    limit = lo.tolist()
    k = k.tolist()
    n = len(limit)
    first = int(np.argmin(limit))
    v = list(limit)
    brake_front = CAR.max_brake_force_n * CAR.brake_front_share
    brake_rear = CAR.max_brake_force_n - brake_front
    for j in range(n, 0, -1):
        i, nxt = (first + j - 1) % n, (first + j) % n
        left = math.sqrt(max(1.0 - (v[nxt] ** 2 * k[nxt] / mu_g) ** 2, 0.0))
        force = min(brake_front, grip_front * left) + min(brake_rear, GRIP_REAR * left) + resistance(v[nxt])
        v[i] = min(v[i], math.sqrt(v[nxt] ** 2 + 2.0 * step_m * force / CAR.mass_kg))
    for j in range(n):
        i, nxt = (first + j) % n, (first + j + 1) % n
        left = math.sqrt(max(1.0 - (v[i] ** 2 * k[i] / mu_g) ** 2, 0.0))
        force = min(CAR.max_drive_force_n, CAR.max_power_w / max(v[i], 1.0), GRIP_REAR * left) - resistance(v[i])
        v[nxt] = min(v[nxt], math.sqrt(max(v[i] ** 2 + 2.0 * step_m * force / CAR.mass_kg, 0.0)))
    v = np.array(v)
    return float(np.sum(2.0 * step_m / (v + np.roll(v, -1))))


@pytest.mark.parametrize("track", ["monza", "switchback"])
def test_reference_lap_matches_a_fine_step_integration(track):
    ref = reference_lap(resolve_track(track), CAR)
    assert ref.lap_s == pytest.approx(fine_lap_time(ref.curvature, ref.ds_m, 0.1), rel=0.01)
    assert ref.lap_s == pytest.approx(lap_time_s(ref.speed_mps, ref.ds_m))
    assert ref.standing_lap_s > ref.lap_s


def test_min_curvature_line_on_a_circle_runs_along_the_outer_edge(write_track):
    circle = load_track(write_track(circle_track_dict(radius_m=120.0, half_width_m=6.0)))
    offsets = min_curvature_offsets(circle, margin_m=0.95)
    assert offsets == pytest.approx(-(6.0 - 0.95), abs=1e-3)  # anticlockwise: the outside is on the right
    centre, line = reference_lap(circle, CAR), reference_lap(circle, CAR, "min-curvature")
    assert line.speed_mps.mean() == pytest.approx(centre.speed_mps.mean() * math.sqrt(125.05 / 120.0), rel=2e-3)


@pytest.mark.slow
def test_min_curvature_line_keeps_the_car_on_the_road_and_bends_less():
    track = resolve_track("switchback")
    offsets = min_curvature_offsets(track, margin_m=0.95)
    assert np.all(offsets <= track.width_left_m - 0.95 + 1e-9)
    assert np.all(offsets >= -(track.width_right_m - 0.95) - 1e-9)
    centre, line = reference_lap(track, CAR), reference_lap(track, CAR, "min-curvature")
    assert np.sum(line.curvature**2 * line.ds_m) < 0.8 * np.sum(centre.curvature**2 * centre.ds_m)
    assert line.lap_s < centre.lap_s
