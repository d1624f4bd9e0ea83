import math

from racing.sim.car import Car, CarParams


def drive(car, steer, throttle, brake, seconds, hz=20):
    for _ in range(int(seconds * hz)):
        car.advance(steer, throttle, brake, 5)


def test_top_speed_and_braking():
    car = Car(CarParams(), physics_hz=100)
    car.reset(0, 0, 0)
    drive(car, 0, 1, 0, 60)
    assert car.state.vx >= 50.0
    drive(car, 0, 0, 1, 10)
    assert car.state.vx == 0.0  # no reverse gear: brakes stop and hold


def test_corner_too_fast_slides_wide():
    """Steer onto a 40 m arc: within the grip limit the car holds it, at 35 m/s it slides wide off the road."""
    radius = 40.0
    params = CarParams()
    steer = math.atan(params.wheelbase_m / radius) / params.max_steer_rad
    distance_from_centre = {}
    for speed in (12.0, 35.0):
        car = Car(params, physics_hz=100)
        car.reset(0, 0, 0, speed)
        worst = 0.0
        for _ in range(int(0.5 * math.pi * radius / speed * 20)):  # a quarter of the arc
            car.advance(steer, 0.15, 0, 5)
            worst = max(worst, abs(math.hypot(car.state.x, car.state.y - radius) - radius))
        distance_from_centre[speed] = worst
    assert distance_from_centre[12.0] < 6.0
    assert distance_from_centre[35.0] > 3 * distance_from_centre[12.0]
