"""The car model turns, lags and accelerates like the real L2D car (data/car_calibration.json)."""

import json
from dataclasses import replace
from importlib import resources

import numpy as np
import pytest

from donkey_l2d.parts.speed_controller import PDSpeedController
from donkey_l2d.sim.car import CarParams, ControlTiming
from donkey_l2d.sim.car_response import (
    ORIGIN,
    held_curvature,
    speed_step_response,
    steering_lag_xcorr,
)
from donkey_l2d.sim.car_response import calibrated_car as _car
from donkey_l2d.sim.car_response import drive_car as _drive
from donkey_l2d.sim.tracks import Pose

CAL = json.loads(resources.files("donkey_l2d.sim").joinpath("data", "car_calibration.json")
                 .read_text())


@pytest.mark.parametrize("knot", ["-1.00", "-0.50", "+0.00", "+0.25", "+0.50", "+1.00"])
def test_static_steering_map_matches_calibration(knot):
    """A held command gives the calibrated steady curvature at 0.5 m/s."""
    kappa = held_curvature(float(knot))
    expected = CAL["steering_curvature"]["nonlinearity"]["static_map"]["all"][
        "curvature_at_knots_1pm"][knot]
    assert kappa == pytest.approx(expected, abs=0.12), (knot, kappa, expected)


def test_full_lock_radius_and_trim():
    p = CarParams.from_calibration()
    assert 1.85 < p.static_curvature(-1.0) < 2.1  # full lock left ~2.0 1/m, R ~0.5 m
    assert -2.0 < p.static_curvature(1.0) < -1.8
    assert abs(p.static_curvature(0.114)) < 0.02  # u = +0.11 drives straight
    for k in (-1.5, -0.3, 0.0, 0.8, 1.7):
        assert p.static_curvature(p.command_for_curvature(k)) == pytest.approx(k, abs=1e-6)


def test_steering_lag_matches_calibration():
    """Heading change over (t, t+1] correlates most with the command 1-2 steps earlier, as
    the calibration's forward-difference cross-correlation (best lag 2, lag 1 a tie)."""
    xc = steering_lag_xcorr(n=3000, seed=3, cmd_seed=7, lags=6)
    best = min(xc, key=xc.get)  # most negative: positive steering turns right
    assert best in (1, 2), xc
    assert xc[1] < xc[0] and xc[2] < xc[0] and xc[2] < xc[4], xc


def test_understeer_at_speed():
    p = CarParams.from_calibration(curvature_noise=0.0, accel_noise=0.0)
    lock = {}
    for v in (0.5, 1.3):
        car, rng = _car(curvature_noise=0.0, accel_noise=0.0)
        run = _drive(car, rng, -1.0, 200, setpoint=v,
                     pd=PDSpeedController(kp=0.02, kd=0.05, max_throttle=0.8))
        tail = run[120:]
        lock[v] = (np.unwrap(tail[:, 1])[-1] - tail[0, 1]) / (tail[-1, 3] - tail[0, 3])
    drop = 1 - lock[1.3] / lock[0.5]
    assert 0.07 < drop < 0.2, (lock, drop)  # calibration: 10-17 % less at 1.0-1.6 m/s
    assert p.understeer_k > 0


def test_speed_response_with_paper_pd_matches_calibration():
    """Paper PD at 0.5 m/s: first motion ~5 steps, 50 % ~16, 90 % ~30, steady throttle ~0.19."""
    res = speed_step_response(seeds=12, steps=200, setpoint=0.5)
    first, t50, t90 = res["steps_to_first_motion"], res["steps_to_50pct"], res["steps_to_90pct"]
    mean, throttle = res["steady_mean_mps"], res["steady_throttle"]
    cal = CAL["speed_response_target_0p5"]
    assert abs(first - cal["steps_to_first_motion_0p05mps"]["median"]) <= 3, first
    assert abs(t50 - cal["steps_to_50pct"]["median"]) <= 5, t50
    assert abs(t90 - cal["steps_from_first_nonzero_target_to_90pct"]["median"]) <= 6, t90
    assert mean == pytest.approx(0.5, abs=0.03)
    assert throttle == pytest.approx(cal["throttle"]["steady_median"], abs=0.02)


def _steady_speed(car, rng, throttle, steps=200):
    for _ in range(steps):
        car.step(0.114, throttle, 0.05, rng)
    return car.speed


def test_fixed_throttle_speed_drifts_as_battery_drains():
    car, rng = _car(accel_noise=0.0)
    fresh = _steady_speed(car, rng, 0.2)
    car.battery_used_s = 0.8 * car.p.battery_capacity_s
    car.reset(ORIGIN, rng)
    car.trim, car.friction = 0.0, car.floor_friction * 1.0
    drained = _steady_speed(car, rng, 0.2)
    assert drained < 0.85 * fresh, (fresh, drained)
    assert car.battery_level < 0.25


def test_battery_drains_with_driving_and_persists_across_episodes():
    car, rng = _car()
    _drive(car, rng, 0.114, 400)
    level = car.battery_level
    assert level < 1.0
    car.reset(ORIGIN, rng)
    assert car.battery_level == level
    car.replace_battery()
    assert car.battery_level == 1.0


def test_floor_friction_varies_per_episode_and_pd_holds_speed_anyway():
    speeds, held = [], []
    for seed in range(6):
        car, rng = _car(seed=seed, accel_noise=0.0)
        speeds.append(_steady_speed(car, rng, 0.2))
        car.reset(ORIGIN, rng)
        car.trim = 0.0
        held.append(_drive(car, rng, 0.114, 200)[80:, 0].mean())
    assert max(speeds) - min(speeds) > 0.1, speeds
    assert np.allclose(held, 0.5, atol=0.04), held


def test_control_period_jitter_matches_real_loop():
    rng = np.random.default_rng(0)
    timing = ControlTiming()
    ms = np.array([timing.sample(rng) for _ in range(40000)]) * 1000
    cal = CAL["control_period"]["driving_steps"]
    assert np.median(ms) == pytest.approx(cal["median_ms"], abs=0.7)
    assert np.percentile(ms, 10) == pytest.approx(cal["p10_ms"], abs=1.5)
    assert np.percentile(ms, 90) == pytest.approx(cal["p90_ms"], abs=1.5)
    assert np.percentile(ms, 99) == pytest.approx(cal["p99_ms"], abs=5.0)


def test_reset_places_camera_point_and_stops():
    car, rng = _car()
    _drive(car, rng, 0.0, 50)
    pose = Pose(1.0, 2.0, 0.3)
    car.reset(pose, rng)
    assert (car.pose.x, car.pose.y, car.pose.heading) == pytest.approx((1.0, 2.0, 0.3))
    assert car.speed == 0.0 and car.state.odometer == 0.0
    assert car.state.v == 0.0


@pytest.mark.parametrize("bad", [(float("nan"), 0.2), (0.0, float("inf"))])
def test_non_finite_input_is_a_clear_error(bad):
    car, rng = _car()
    with pytest.raises(ValueError, match="non-finite car input"):
        car.step(*bad, 0.05, rng)


def test_params_override_is_checked_by_dataclass():
    p = CarParams.from_calibration(wheelbase=0.2)
    assert p.wheelbase == 0.2 and replace(p, width=0.3).width == 0.3
