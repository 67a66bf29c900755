"""The calibrated car model on its own, off any track: its responses to held and random
commands, driven with the paper's PD speed controller.

They live beside the sim because they are the sim car's: ``bench fidelity`` compares them
with the real car's calibration (``sim/data/car_calibration.json``) and ``tests/test_car.py``
holds the car model to it.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np

from ..config import L2DSettings
from ..parts.speed_controller import PDSpeedController
from .car import CarModel, CarParams
from .tracks import Pose

#: driving steps after which the speed response counts as steady (the calibration's choice)
STEADY_FROM_STEP = 60
#: nose heading of the free-standing calibration car (any; the tests' choice)
ORIGIN = Pose(0.0, 0.0, math.pi / 2)


def calibrated_car(seed: int = 0, **overrides: Any) -> tuple[CarModel, np.random.Generator]:
    """The calibrated car at rest with zero per-episode trim: the calibration's numbers are
    per command, so a random trim would only blur them."""
    car = CarModel(CarParams.from_calibration(**overrides))
    rng = np.random.default_rng(seed)
    car.reset(ORIGIN, rng)
    car.trim = 0.0
    return car, rng


def drive_car(car: CarModel, rng: np.random.Generator, steering: float | Callable[[int], float],
              steps: int, setpoint: float = 0.5, pd: PDSpeedController | None = None,
              dt: float = 1.0 / L2DSettings.DRIVE_LOOP_HZ) -> np.ndarray:
    """Drive with the paper's PD at ``setpoint``; rows of (camera-point speed, heading,
    throttle, camera-point distance, measured speed the PD read): the calibration measures
    at the camera (T265)."""
    pd = pd or PDSpeedController()
    out, dist, last = [], 0.0, car.pose
    for i in range(steps):
        u = steering(i) if callable(steering) else steering
        measured = car.measured_speed(rng)
        th = pd.run(setpoint, measured)
        car.step(u, th, dt, rng)
        pose = car.pose
        dist += math.hypot(pose.x - last.x, pose.y - last.y)
        last = pose
        out.append((car.speed, pose.heading, th, dist, measured))
    return np.array(out)


def held_curvature(u: float, steps: int = 160, settle: int = 80) -> float:
    """Steady curvature (1/m) of a held command at 0.5 m/s, noise-free: the static map."""
    car, rng = calibrated_car(curvature_noise=0.0, accel_noise=0.0)
    tail = drive_car(car, rng, u, steps)[settle:]
    heading = np.unwrap(tail[:, 1])
    return float((heading[-1] - heading[0]) / (tail[-1, 3] - tail[0, 3]))


def _first_step(v: np.ndarray, level: float) -> float:
    hit = np.nonzero(v >= level)[0]
    return float(hit[0] + 1) if hit.size else math.nan


def _nanmedian(a: np.ndarray) -> np.ndarray:
    """Column medians over the seeds that reached the level (NaN: none did)."""
    return np.array([np.median(c[np.isfinite(c)]) if np.isfinite(c).any() else math.nan
                     for c in a.T])


def _or_none(x: float) -> float | None:
    """JSON has no NaN: a level no seed reached is None."""
    return None if not math.isfinite(x) else float(x)


def speed_step_response(seeds: int = 12, steps: int = 200, setpoint: float = 0.5) -> dict:
    """The calibration's speed numbers for a step to ``setpoint`` (medians over seeds of the
    steps to first motion 0.05 m/s, to 50 % and 90 %; mean, std and throttle pooled from
    STEADY_FROM_STEP on, of the measured speed as the T265 reports it)."""
    firsts, steady, throttle = [], [], []
    for seed in range(seeds):
        car, rng = calibrated_car(seed=seed)
        run = drive_car(car, rng, 0.114, steps, setpoint=setpoint)
        v = run[:, 0]
        firsts.append([_first_step(v, lvl) for lvl in (0.05, 0.5 * setpoint, 0.9 * setpoint)])
        steady.append(run[STEADY_FROM_STEP:, 4])
        throttle.append(run[STEADY_FROM_STEP:, 2])
    first, t50, t90 = (_or_none(x) for x in _nanmedian(np.array(firsts)))
    v = np.concatenate(steady)
    return {"steps_to_first_motion": first, "steps_to_50pct": t50,
            "steps_to_90pct": t90, "steady_mean_mps": round(float(v.mean()), 4),
            "steady_std_mps": round(float(v.std()), 4),
            "steady_throttle": round(float(np.median(np.concatenate(throttle))), 4)}


def steering_lag_xcorr(n: int = 3000, seed: int = 3, cmd_seed: int = 7, lags: int = 6
                       ) -> dict[int, float]:
    """Correlation of the heading change over (t, t+1] with the command ``lag`` steps
    earlier, for random held commands: the calibration's forward-difference measure."""
    car, rng = calibrated_car(seed=seed)
    cmds = np.random.default_rng(cmd_seed).uniform(-0.6, 0.8, n)
    run = drive_car(car, rng, lambda i: cmds[i], n)
    dh = np.diff(np.unwrap(run[:, 1]))  # heading after step t+1 minus after step t
    u = cmds[1:]  # dh[t] is the change over the period that applied cmds[t+1]
    return {lag: float(np.corrcoef(dh[lag:], u[: len(u) - lag])[0, 1]) for lag in range(lags)}
